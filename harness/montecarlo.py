"""`hil montecarlo`: one profile over N seeds, `jobs` runs at a time, then the ensemble report.

Each seed is its own `hil run` OS process (python -m harness.cli run ... --seed n --out
DIR/seed_<n>), so a crash stays in its run and, on CAN over udp_multicast, each run re-executes
itself into a private network namespace of its own. The devices of each seed are drawn from the
profile's [dispersions] (harness.dispersions) by the run itself. Writes DIR/ensemble.json,
ensemble.html, junit.xml and profile.toml (the copy every run read); exit 0 all runs passed, 1 some failed, 2 bad input, 3 a run broke.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path

from tqdm import tqdm

from harness.ensemble import Ensemble, RunOutcome, aggregate
from harness.ensemble_report import write_ensemble
from harness.profile import Profile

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
    return cmd + list(o.extra_args)


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    return env


def run_seed(o: MonteCarloOptions, seed: int) -> RunOutcome:
    out = Path(o.out_dir) / f"seed_{seed}"
    out.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    with open(out / "hil.log", "wb") as log:
        code = subprocess.run(run_command(o, seed, out), stdout=log, stderr=subprocess.STDOUT,
                              stdin=subprocess.DEVNULL, env=_environment(), cwd=REPO).returncode
    summary = out / "summary.json"
    data = json.loads(summary.read_text()) if summary.exists() and code != 2 else None
    return RunOutcome(seed, code, str(out), time.monotonic() - start, data)


def run_all(o: MonteCarloOptions) -> list[RunOutcome]:
    outcomes: list[RunOutcome] = []
    bar = tqdm(total=o.seeds, unit="run", desc="Monte Carlo", disable=None if o.progress else True)
    pool = ThreadPoolExecutor(max_workers=o.jobs)
    try:
        futures = {pool.submit(run_seed, o, seed): seed for seed in o.seed_list}
        for future in as_completed(futures):
            outcomes.append(future.result())
            bar.update(1)
            bar.set_postfix(passed=sum(x.exit_code == 0 for x in outcomes),
                            failed=sum(x.exit_code == 1 for x in outcomes),
                            broken=sum(x.broken for x in outcomes))
    except KeyboardInterrupt:          # the runs got the SIGINT too: they stop and record it
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        pool.shutdown(wait=True)
        bar.close()
    return outcomes


def montecarlo(profile: Profile, o: MonteCarloOptions) -> tuple[Ensemble, dict[str, Path]]:
    out = Path(o.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    snapshot = out / "profile.toml"      # every run reads this copy: editing the original mid-run is harmless
    snapshot.write_bytes(Path(o.profile_path).read_bytes())
    outcomes = run_all(replace(o, profile_path=snapshot))
    ensemble = aggregate(profile.run.name, [c.label for c in profile.criteria], o.fsw_cmd or o.fsw, o.link,
                         outcomes)
    return ensemble, write_ensemble(ensemble, outcomes, out)

