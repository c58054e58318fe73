"""CPU cost of the closed loop's harness side per simulated second (no FSW, no link).

Runs harness.closed_loop.ClosedLoopScenario as harness.link_session drives it: begin(n), then per
control cycle cycle(j) and apply() of a command (a fixed wheel torque, as the FSW would answer),
then end(). Times with the process CPU clock (the machine is shared) and prints ms of CPU per
simulated second, the real-time factor it allows, and where the time goes (wall time of the
scenario's parts, measured by wrapping them; the wrappers add ~1 us per call).

With --tree, the same measurement runs (in a child process) on another checkout of the project,
e.g. an export of main, so before/after figures come from one run on one machine:

    python bench/closed_loop_cost.py [--seconds 40] [--tree /tmp/before]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
PROFILE = '[run]\nname="x"\nduration_s=10\n[closed_loop]\n[imu_clock]\nrate_error_ppm=-50.0\n'
COMMAND = (0.001, -0.001, 0.0005, 0.0)
PARTS = (("dynamics step", "dyn", "step"), ("S-SIRU values", "gen", "fill_values"),
         ("trackers", "gen", "cycle_trackers"), ("control truth, Sun, tach", None, "_record_truth"),
         ("downlink bytes", None, "_downlink"), ("begin (pull timing)", None, "begin"),
         ("end (MajorFrame)", None, "end"))


def _wrap(obj, name: str, spent: dict, label: str) -> None:
    inner = getattr(obj, name)

    def timed(*args, **kw):
        t = time.perf_counter()
        try:
            return inner(*args, **kw)
        finally:
            spent[label] += time.perf_counter() - t
    setattr(obj, name, timed)


def _run(s, seconds: int, first: int) -> None:
    for n in range(first, first + seconds):
        s.begin(n)
        for j in range(50):
            s.cycle(j)
            s.apply(COMMAND)
        s.end()


def measure(seconds: int, repeats: int) -> dict:
    sys.path.insert(0, os.getcwd())
    from harness.closed_loop import ClosedLoopScenario
    from harness.profile import parse_profile
    profile = parse_profile(PROFILE)
    best = float("inf")
    for _ in range(repeats):                      # the best of a few: the machine is shared
        s = ClosedLoopScenario(profile)
        _run(s, 2, s.start)                       # warm-up (first-call costs, caches)
        t = time.process_time()
        _run(s, seconds, s.start + 2)
        best = min(best, (time.process_time() - t) / seconds * 1e3)
    s = ClosedLoopScenario(profile)
    spent: dict[str, float] = defaultdict(float)
    for label, owner, name in PARTS:
        obj = s if owner is None else getattr(s, owner)
        if hasattr(obj, name):
            _wrap(obj, name, spent, label)
    _run(s, 2, s.start)
    spent.clear()
    t = time.perf_counter()
    _run(s, seconds, s.start + 2)
    total = time.perf_counter() - t
    parts = {k: v / seconds * 1e3 for k, v in spent.items()}
    return {"ms_per_s": best, "parts": parts, "wrapped_total": total / seconds * 1e3}


def _report(title: str, r: dict) -> None:
    ms = r["ms_per_s"]
    print(f"{title}: {ms:.2f} ms CPU per simulated second ({1e3 / ms:.0f}x real time, harness side only)")
    inner = sum(v for k, v in r["parts"].items() if not k.startswith(("begin", "end")))
    for label, v in sorted(r["parts"].items(), key=lambda kv: -kv[1]):
        print(f"    {label:28s} {v:7.3f} ms")
    rest = r["wrapped_total"] - sum(r["parts"].values())
    print(f"    {'rest of cycle() and loop':28s} {rest:7.3f} ms   (cycle parts sum {inner:.3f} ms)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tree", help="also measure this checkout of the project (before/after)")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)   # child mode
    args = ap.parse_args()
    if args.json:
        print(json.dumps(measure(args.seconds, args.repeats)))
        return
    runs = [("this tree", HERE)] + ([("--tree " + args.tree, Path(args.tree).resolve())] if args.tree else [])
    for title, tree in runs:
        out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--json", "--seconds", str(args.seconds),
                              "--repeats", str(args.repeats)], cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)},
                             capture_output=True, text=True, check=True)
        _report(f"{title} ({tree})", json.loads(out.stdout))


if __name__ == "__main__":
    main()
