"""`hil montecarlo`: one profile over N seeds on a Dask cluster, then the ensemble report.

The seeds run as Dask tasks: on an embedded LocalCluster of `jobs` single-threaded worker
processes on 127.0.0.1 by default, or on an existing cluster (`--scheduler tcp://HOST:PORT`). Each
task is its own `hil run` OS process (python -m harness.cli run ... --seed n --out DIR/seed_<n>),
so a crash stays in its run and, on CAN over udp_multicast, each run re-executes itself into a
private network namespace of its own on its worker. A task carries the profile text and brings
back the run's summary and attitude series, so workers need no shared file system. A campaign
resumes: a seed whose folder already holds a finished summary.json of the same campaign is not
run again. The devices of each seed are drawn from the profile's [dispersions] (harness.dispersions)
by the run itself. Writes DIR/ensemble.json, ensemble.html, junit.xml, profile.toml (the copy every
run read) and campaign.json (what resuming checks); exit 0 all runs passed, 1 some failed, 2 bad
input, 3 a run broke.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from distributed import as_completed
from tqdm import tqdm

from harness.campaign import check_campaign, cluster_client, finished, store
from harness.ensemble import Ensemble, RunOutcome, aggregate
from harness.ensemble_report import write_ensemble
from harness.profile import Profile, resolve_profile
from harness.report import SERIES_FILE

REPO = Path(__file__).resolve().parents[1]


@dataclass
class MonteCarloOptions:
    profile_path: Path
    out_dir: Path
    fsw: str = "build49"
    fsw_cmd: str | None = None
    seeds: int = 20
    first_seed: int = 1
    jobs: int = 2
    link: str = "serial"
    classic_can: bool = False
    clock: str = "virtual"
    duration: float | None = None
    progress: bool = True
    extra_args: list[str] = field(default_factory=list)
    scheduler: str | None = None       # a Dask scheduler address; None: an embedded LocalCluster
    figures: bool = True               # False: the seeds' report.html without plots (the ensemble's keeps its own)

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.first_seed, self.first_seed + self.seeds))


def run_command(o: MonteCarloOptions, seed: int, out: Path) -> list[str]:
    cmd = [sys.executable, "-m", "harness.cli", "run", str(Path(o.profile_path).resolve()), "--fsw", o.fsw,
           "--seed", str(seed), "--link", o.link, "--clock", o.clock, "--out", str(out), "--no-progress"]
    if o.fsw_cmd:
        cmd += ["--fsw-cmd", o.fsw_cmd]
    if o.classic_can:
        cmd.append("--classic-can")
    if o.duration is not None:
        cmd += ["--duration", repr(o.duration)]
    if not o.figures:
        cmd.append("--no-figures")
    return cmd + list(o.extra_args)


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    return env


def run_seed(o: MonteCarloOptions, seed: int, profile_text: str) -> RunOutcome:
    """One seed, wherever the task runs: its profile copy, its `hil run`, its results in memory."""
    out = Path(o.out_dir) / f"seed_{seed}"
    out.mkdir(parents=True, exist_ok=True)
    (out / "profile.toml").write_text(profile_text)
    start = time.monotonic()
    with open(out / "hil.log", "wb") as log:
        code = subprocess.run(run_command(replace(o, profile_path=out / "profile.toml"), seed, out), stdout=log,
                              stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=_environment(),
                              cwd=REPO).returncode
    summary, series = out / "summary.json", out / SERIES_FILE
    data = json.loads(summary.read_text()) if summary.exists() and code != 2 else None
    return RunOutcome(seed, code, str(out), time.monotonic() - start, data,
                      series.read_bytes() if series.exists() else None)


def run_all(o: MonteCarloOptions, profile_text: str) -> list[RunOutcome]:
    """Every seed not already done, on the cluster; each result stored as it arrives."""
    outcomes = [x for x in map(lambda s: finished(o, s), o.seed_list) if x is not None]
    todo = [s for s in o.seed_list if s not in {x.seed for x in outcomes}]
    bar = tqdm(total=o.seeds, initial=len(outcomes), unit="run", desc="Monte Carlo",
               disable=None if o.progress else True)
    try:
        if todo:
            with cluster_client(o) as client:
                futures = [client.submit(run_seed, o, seed, profile_text, key=f"hil-seed-{seed}-{time.time_ns()}",
                                         pure=False) for seed in todo]
                for future in as_completed(futures):
                    outcomes.append(store(future.result(), o))
                    bar.update(1)
                    bar.set_postfix(passed=sum(x.exit_code == 0 for x in outcomes),
                                    failed=sum(x.exit_code == 1 for x in outcomes),
                                    broken=sum(x.broken for x in outcomes))
    finally:
        bar.close()
    return outcomes


def montecarlo(profile: Profile, o: MonteCarloOptions) -> tuple[Ensemble, dict[str, Path]]:
    # a shipped profile's name as `hil run` takes it; absolute paths, since each seed's `hil run`
    # works in the repository (cwd=REPO), not in our folder
    o = replace(o, out_dir=Path(o.out_dir).resolve(), profile_path=resolve_profile(o.profile_path).resolve())
    out = o.out_dir
    out.mkdir(parents=True, exist_ok=True)
    snapshot = out / "profile.toml"      # every run reads this copy: editing the original mid-run is harmless
    snapshot.write_bytes(o.profile_path.read_bytes())
    check_campaign(o, out / "campaign.json", snapshot.read_text())
    outcomes = run_all(o, snapshot.read_text())
    ensemble = aggregate(profile.run.name, [c.label for c in profile.criteria], o.fsw_cmd or o.fsw, o.link,
                         outcomes)
    return ensemble, write_ensemble(ensemble, outcomes, out)

