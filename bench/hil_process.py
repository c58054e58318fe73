"""Run a `hil` command as a child process and measure it: wall time and peak RSS (wait4)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Measured:
    code: int
    wall_s: float
    peak_rss_mb: float
    output: str


def run_hil(*args: str) -> Measured:
    """`python -m harness.cli ARGS` from the repository root, its exit code, wall and peak RSS."""
    start = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-m", "harness.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT)
    output = child.stdout.read().decode("utf-8", "replace")
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    return Measured(child.returncode, time.perf_counter() - start, usage.ru_maxrss / 1024, output)


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def mcap_bytes_per_second(out: Path) -> float:
    data = summary(out)
    return (out / "run.mcap").stat().st_size / max(data["sim_seconds"], 1.0)
