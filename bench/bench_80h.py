"""The 80-hour run: profiles/ea_80h.toml (290,000 s) against its first hour, side by side.

For each FSW: `hil run` of 4,000 s (just past the warm-up) and of the whole profile (serial, virtual clock), then
`hil report` of each recording. Prints wall time, real-time factor, peak RSS of the harness, the
FSW and `hil report`, their ratio 80 h / 1 h (flat memory: within 1.2), MCAP bytes per simulated
second, and the verdict. Prints figures; asserts nothing.

    python bench/bench_80h.py [--fsw build49 ...] [--out DIR] [--duration S] [--parallel]

--parallel runs the FSWs at once, one pair of runs each: a virtual-time run is its two processes
taking turns (about one core), so on 2 cores two FSWs take about the time of one.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.hil_process import ROOT, mcap_bytes_per_second, run_hil, summary  # noqa: E402

PROFILE = ROOT / "profiles" / "ea_80h.toml"
SHORT_S = 4000.0     # the first hour and a little: a run within the profile's 3,600 s warm-up is refused


def one(fsw: str, duration: float | None, out: Path, profile: Path = PROFILE) -> dict:
    args = ["run", str(profile), "--fsw", fsw, "--out", str(out / "run"), "--no-progress"]
    if duration is not None:
        args += ["--duration", str(duration)]
    run = run_hil(*args)
    report = run_hil("report", str(out / "run" / "run.mcap"), "--out", str(out / "report"))
    data = summary(out / "run")
    m = data["metrics"]
    failed = [c["name"] for c in data["criteria"] if not c["passed"]]
    return {"sim_s": data["sim_seconds"], "wall_s": run.wall_s, "rtf": m["realtime_factor"], "harness_mb": run.peak_rss_mb,
            "fsw_mb": m.get("fsw_peak_rss_mb"), "report_mb": report.peak_rss_mb, "report_s": report.wall_s,
            "mcap_b_s": mcap_bytes_per_second(out / "run"), "code": run.code, "report_code": report.code,
            "verdict": "PASS" if data["passed"] else f"FAIL {failed}" + (f" broken: {data['broken']}" if data["broken"] else "")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fsw", nargs="+", default=["build49"])
    parser.add_argument("--profile", type=Path, default=PROFILE, help="default: profiles/ea_80h.toml (open loop)")
    parser.add_argument("--duration", type=float, default=None, help="the long run's MET (default: the profile's)")
    parser.add_argument("--out", type=Path, help="keep the recordings here (default: a temporary folder)")
    parser.add_argument("--parallel", action="store_true", help="the FSWs at once (one core each)")
    args = parser.parse_args()
    printing = threading.Lock()
    with tempfile.TemporaryDirectory() as tmp:
        base = args.out or Path(tmp)

        def measure(fsw: str) -> None:
            """One FSW's pair, printed when done; a failure is printed and does not lose the others'."""
            try:
                short = one(fsw, SHORT_S, base / f"{fsw}-1h", args.profile)
                long = one(fsw, args.duration, base / f"{fsw}-80h", args.profile)
            except Exception as exc:          # noqa: BLE001  a dead run leaves no summary.json, say
                with printing:
                    print(f"{fsw}: failed: {exc!r}", flush=True)
                return
            with printing:
                _print(fsw, args.profile, short, long)

        if args.parallel:
            with ThreadPoolExecutor(len(args.fsw)) as pool:      # each pair waits on its own child processes
                list(pool.map(measure, args.fsw))
        else:
            for fsw in args.fsw:
                measure(fsw)


def _print(fsw: str, profile: Path, short: dict, long: dict) -> None:
    print(f"{fsw}: {profile.name}, serial, virtual clock")
    print(f"  {'':10s} {'sim s':>8s} {'wall s':>8s} {'x real':>7s} {'harness MB':>10s} {'FSW MB':>7s} "
          f"{'report MB':>9s} {'report s':>8s} {'MCAP B/s':>9s}  verdict")
    for name, r in (("1 h", short), ("whole", long)):
        print(f"  {name:10s} {r['sim_s']:8.0f} {r['wall_s']:8.1f} {r['rtf']:7.0f} {r['harness_mb']:10.0f} "
              f"{r['fsw_mb'] or float('nan'):7.0f} {r['report_mb']:9.0f} {r['report_s']:8.1f} "
              f"{r['mcap_b_s']:9.0f}  {r['verdict']} (exit {r['code']}, report exit {r['report_code']})")
    ratios = {k: long[k] / short[k] for k in ("harness_mb", "fsw_mb", "report_mb") if short[k] and long[k]}
    print("  peak RSS whole / 1 h: " + ", ".join(f"{k[:-3]} {v:.2f}" for k, v in ratios.items()), flush=True)

if __name__ == "__main__":
    main()
