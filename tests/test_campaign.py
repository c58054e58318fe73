"""Monte Carlo campaigns on Dask: an embedded LocalCluster, a separately started scheduler with two
workers (loopback only), resuming, and results carried back from a worker's own disk."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harness import campaign
from harness.campaign import finished, store
from harness.cli import main
from harness.ensemble import RunOutcome
from harness.montecarlo import MonteCarloOptions

ROOT = Path(__file__).resolve().parent.parent
PROFILE = """[run]
name = "campaign"
duration_s = 10.0
[dispersions]
gyro_bias_deg_h = 0.05
[[criteria]]
name = "no valid IMU sample rejected"
metric = "rejected_samples"
max = 0
"""


def _campaign(tmp: Path, out: str, *args: str) -> int:
    profile = tmp / "campaign.toml"
    profile.write_text(PROFILE)
    return main(["montecarlo", str(profile), "--fsw", "build49", "--out", str(tmp / out), "--no-progress",
                 "--no-figures", *args])


def _figures(folder: Path) -> dict:
    """ensemble.json without what depends on where and how fast the runs went."""
    data = json.loads((folder / "ensemble.json").read_text())
    for run in data["runs"]:
        run.pop("wall_s"), run.pop("out_dir")
    return data


@pytest.fixture(scope="module")
def two_seeds(tmp_path_factory) -> Path:
    """One 2-seed campaign on the embedded cluster, read by every test that needs one: tests that
    go on in a campaign folder take a copy of it."""
    tmp = tmp_path_factory.mktemp("two-seeds")
    assert _campaign(tmp, "mc", "--seeds", "2") in (0, 1)
    return tmp / "mc"


def test_a_campaign_resumes_without_running_finished_seeds_again(two_seeds, tmp_path):
    shutil.copytree(two_seeds, tmp_path / "mc")
    first = {s: (tmp_path / "mc" / f"seed_{s}" / "run.mcap").stat().st_mtime_ns for s in (1, 2)}
    assert _campaign(tmp_path, "mc", "--seeds", "3") in (0, 1)
    assert {s: (tmp_path / "mc" / f"seed_{s}" / "run.mcap").stat().st_mtime_ns for s in (1, 2)} == first
    assert [r["seed"] for r in _figures(tmp_path / "mc")["runs"]] == [1, 2, 3]
    assert json.loads((tmp_path / "mc" / "seed_3" / "summary.json").read_text())["seed"] == 3


def test_another_campaign_in_the_same_folder_is_refused(two_seeds, tmp_path, capsys):
    shutil.copytree(two_seeds, tmp_path / "mc")
    assert _campaign(tmp_path, "mc", "--seeds", "1", "--duration", "5") == 2
    assert "holds another campaign (duration differ)" in capsys.readouterr().err


def test_interrupted_or_unscored_seeds_are_run_again(tmp_path):
    options = MonteCarloOptions(Path("p.toml"), tmp_path)
    for seed, summary in ((1, {"broken": "interrupted: SIGINT", "passed": False}), (2, None),
                          (3, {"broken": "fsw_crash: exit 1", "passed": False}), (4, {"broken": None, "passed": True})):
        (tmp_path / f"seed_{seed}").mkdir()
        if summary is not None:
            (tmp_path / f"seed_{seed}" / "summary.json").write_text(json.dumps(summary))
    assert [finished(options, s) is None for s in (1, 2, 3, 4)] == [True, True, False, False]
    assert (finished(options, 3).exit_code, finished(options, 4).exit_code) == (3, 0)


def test_a_remote_worker_s_results_come_home(tmp_path):
    """A worker on another machine wrote into its own disk: the outcome carries summary and series."""
    summary, series = {"seed": 9, "passed": True, "broken": None}, b"\x93NUMPY fake series"
    outcome = RunOutcome(9, 0, "/elsewhere/seed_9", 1.5, summary, series)
    stored = store(outcome, MonteCarloOptions(Path("p.toml"), tmp_path / "mc"))
    assert stored.out_dir == str(tmp_path / "mc" / "seed_9") and stored.series_bytes is None
    assert json.loads((tmp_path / "mc" / "seed_9" / "summary.json").read_text()) == summary
    assert (tmp_path / "mc" / "seed_9" / "attitude_series.npy").read_bytes() == series


def _start(cmd: list[str], log: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(cmd, stdout=open(log, "wb"), stderr=subprocess.STDOUT, env=env, cwd=ROOT)


def test_a_separately_started_cluster_gives_the_embedded_cluster_s_figures(two_seeds, tmp_path):
    """`dask scheduler` and two `dask worker`s on 127.0.0.1, against the default LocalCluster."""
    file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [_start(dask + ["--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(file)],
                    tmp_path / "scheduler.log")]
    try:
        deadline = time.monotonic() + 60
        while not file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                  "--host", "127.0.0.1", "--no-dashboard"]
        procs += [_start(worker, tmp_path / f"worker{k}.log") for k in (1, 2)]
        assert _campaign(tmp_path, "remote", "--seeds", "2", "--scheduler", address) in (0, 1)
    finally:
        for proc in reversed(procs):             # ours, by pid
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    remote, local = _figures(tmp_path / "remote"), _figures(two_seeds)
    assert remote == local and len(local["runs"]) == 2
    assert local["consistency"]["nees"]["runs"] == 2          # the attitude ensemble was formed


def test_an_unreachable_scheduler_is_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(campaign, "CONNECT_TIMEOUT_S", 2)     # Dask retries a refused connection until then
    assert _campaign(tmp_path, "mc", "--seeds", "1", "--scheduler", "tcp://127.0.0.1:9") == 2
    assert "cannot reach the Dask scheduler tcp://127.0.0.1:9" in capsys.readouterr().err
