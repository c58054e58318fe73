"""hil replay: a recorded run's downlink played into an FSW again.

Truth: the original recording (its frames, read with the recording reader) and direct runs of the
same profile and seed through the scenario; never the replay's own bookkeeping.
"""
from __future__ import annotations

import json
import math
from dataclasses import replace
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harness import netns
from harness.cli import main
from harness.profile import parse_profile
from harness.recording import Frames, RunReader
from harness.options import RunOptions
from harness.replay import replay
from harness.runner import run
from icd.errors import HilError
from icd.messages import FswAttitude, FswAttitudeCov, FswSecond
from run_pool import RunPool, param, selected
from run_tables import load

ROOT = Path(__file__).resolve().parent.parent
PROFILE = """
[run]
name = "replay-test"
duration_s = 4.0
start_met = 9000
seed = 21

[imu_clock]
rate_error_ppm = -500.0

[faults]
corrupt_probability = 0.05
drop_probability = 0.05
duplicate_probability = 0.05
garbage_probability = 0.05

[[criteria]]
name = "no valid IMU sample rejected"
metric = "rejected_samples"
max = 0

[[criteria]]
name = "time tags within 3 ms"
metric = "time_tag_error_max_ms"
max = 3.0
"""
# wall-clock, CPU and memory figures: the only metrics a replay may change
WALL_METRICS = {"realtime_factor", "fsw_latency_ms_p50", "fsw_latency_ms_p99", "fsw_peak_rss_mb",
                "harness_cpu_ms_per_s", "fsw_cpu_ms_per_s", "pacing_jitter_ms", "pacing_lag_max_ms"}
needs_unshare = pytest.mark.skipif(not netns.unshare_available(), reason="unshare -rn not permitted here")


def _metrics(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())["metrics"]


def _differences(a: dict, b: dict) -> list[str]:
    """Metric names whose values differ beyond floating-point noise (wall-clock ones left out)."""
    assert a.keys() == b.keys()
    out = []
    for name in sorted(a.keys() - WALL_METRICS):
        x, y = a[name], b[name]
        if isinstance(x, float) and isinstance(y, float):
            same = math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12)
        else:
            same = x == y
        if not same:
            out.append(name)
    return out


def _frames(mcap: Path, direction: str) -> Frames:
    return Frames.concat([getattr(r, direction) for r in RunReader(mcap).records()])


def _direct(out: Path, fsw: str) -> Path:
    result = run(parse_profile(PROFILE, "replay.toml"), RunOptions(fsw=fsw, out_dir=out, progress=False, figures=False))
    assert result.exit_code in (0, 1), result.broken_detail
    return out


@pytest.fixture(scope="module")
def original(tmp_path_factory) -> Path:
    """build49 over a pty, every kind of downlink fault injected."""
    out = _direct(tmp_path_factory.mktemp("b49"), "build49")
    faults = set(_frames(out / "run.mcap", "down").fault.tolist())
    assert faults == {0, 1, 2, 3, 4}, faults
    return out


def test_replay_into_build49_reproduces_its_metrics_and_bytes(original, tmp_path, capsys):
    mcap = str(original / "run.mcap")
    assert main(["replay", mcap, "--fsw", "build49", "--out", str(tmp_path), "--no-progress", "--no-figures"]) == 0
    assert "PASSED every criterion" in capsys.readouterr().out
    for name in ("run.mcap", "summary.json", "junit.xml", "report.html"):
        assert (tmp_path / name).is_file(), name
    assert _differences(_metrics(original), _metrics(tmp_path)) == []
    # the wire: the same frames, faults included (a dropped frame recorded as dropped again)
    before, after = _frames(original / "run.mcap", "down"), _frames(tmp_path / "run.mcap", "down")
    assert after.data == before.data
    for column in ("can_id", "met", "fault"):
        assert np.array_equal(getattr(after, column), getattr(before, column)), column
    # the FSW's answers: the same bytes, but for FSW_SECOND's per-second frames_corrupted, which counts
    # what the FSW has read so far, seconds still in flight included (a rerun of the original varies too)
    old, new = load(original / "run.mcap"), load(tmp_path / "run.mcap")
    assert new.batch.samples.tobytes() == old.batch.samples.tobytes()
    for cls in (FswAttitude, FswAttitudeCov):
        assert new.messages(cls) == old.messages(cls), cls.NAME
    assert [replace(m, frames_corrupted=0) for m in new.messages(FswSecond)] == \
        [replace(m, frames_corrupted=0) for m in old.messages(FswSecond)]
    assert new.messages(FswSecond)[-1].frames_corrupted == old.messages(FswSecond)[-1].frames_corrupted
    assert RunReader(tmp_path / "run.mcap").read_metadata()["replay_of"] == str(original / "run.mcap")


def test_replay_into_build47_shows_its_defects(original, tmp_path, capsys):
    """build47 fed build49's recording scores as build47 run on the profile itself, and fails."""
    mcap = str(original / "run.mcap")
    code = main(["replay", mcap, "--fsw", "build47", "--out", str(tmp_path / "r"), "--no-progress", "--no-figures"])
    said = capsys.readouterr().out
    assert code == 1 and "FAILED" in said
    direct = _direct(tmp_path / "d", "build47")
    assert _differences(_metrics(direct), _metrics(tmp_path / "r")) == []
    assert _differences(_metrics(original), _metrics(tmp_path / "r"))          # not build49's figures
    replayed = _metrics(tmp_path / "r")
    assert replayed["rejected_samples"] > 0 and replayed["time_tag_error_max_ms"] > 3.0


def _cli(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "harness.cli", *args, "--no-progress", "--no-figures"]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180)


def _can_run_and_replay(tmp_path: Path, fd: bool) -> list[subprocess.CompletedProcess]:
    """A run over CAN (FD or classic), then its recording replayed into Build 4.9."""
    (tmp_path / "p.toml").write_text(PROFILE.replace("duration_s = 4.0", "duration_s = 3.0"))
    link = ["--link", "can"] + ([] if fd else ["--classic-can"])
    done = [_cli("run", str(tmp_path / "p.toml"), "--out", str(tmp_path / "orig"), *link)]
    if done[0].returncode == 0:
        done.append(_cli("replay", str(tmp_path / "orig" / "run.mcap"), "--fsw", "build49",
                         "--out", str(tmp_path / "again")))
    return done


@pytest.fixture(scope="module")
def can_pool(request, tmp_path_factory):
    """Both links' run-and-replay started together, one per core at a time (tests/run_pool.py)."""
    runs = RunPool()
    if netns.unshare_available():
        for fd in dict.fromkeys(param(item, "fd") for item in selected(request)
                                if "can_replayed" in item.fixturenames):
            runs.submit(fd, _can_run_and_replay, tmp_path_factory.mktemp("canfd" if fd else "can"), fd)
    yield runs
    runs.close()


@pytest.fixture
def can_replayed(can_pool, fd) -> Path:
    done = can_pool.get(fd)
    for step in done:
        assert step.returncode == 0, step.stdout + step.stderr
    assert len(done) == 2
    return Path(done[0].args[done[0].args.index("--out") + 1]).parent


@needs_unshare
@pytest.mark.parametrize("fd", [True, False], ids=["canfd", "classic"])
def test_can_replay_reproduces_its_metrics(can_replayed, fd):
    orig, again = can_replayed / "orig", can_replayed / "again"
    assert _differences(_metrics(orig), _metrics(again)) == []
    before, after = _frames(orig / "run.mcap", "down"), _frames(again / "run.mcap", "down")
    assert after.data == before.data and np.array_equal(after.fault, before.fault)
    assert (before.fault == 2).any()


def test_bad_input_exits_2_naming_the_file(tmp_path, capsys, original):
    missing = tmp_path / "none.mcap"
    assert main(["replay", str(missing), "--out", str(tmp_path / "o")]) == 2
    assert str(missing) in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n nothing else")
    assert main(["replay", str(junk), "--out", str(tmp_path / "o")]) == 2
    assert str(junk) in capsys.readouterr().err
    assert main(["replay", str(original / "run.mcap"), "--fsw", "build48", "--out", str(tmp_path / "o")]) == 2
    assert "build48" in capsys.readouterr().err
    with pytest.raises(HilError, match="junk.mcap"):                 # the API's one root exception
        replay(junk, "build49", tmp_path / "o")


def test_fsw_that_crashes_breaks_the_replay(original, tmp_path, capsys):
    crash = f"{shlex.quote(sys.executable)} -c 'import sys; sys.exit(4)'"
    mcap = str(original / "run.mcap")
    assert main(["replay", mcap, "--fsw-cmd", crash, "--out", str(tmp_path), "--no-progress", "--no-figures"]) == 3
    assert "run broke" in capsys.readouterr().out
