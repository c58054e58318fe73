"""Real-time factor and peak memory per link and FSW: `hil run` of a profile in virtual time.

The real-time factor is the run's own `realtime_factor` metric: MET seconds per wall second from
the first to the last frame across the bus (FSW start-up and the reports are left out). Peak RSS
of the harness is measured from outside (wait4 of the `hil run` process, reports included), of
the FSW by the harness (its VmHWM, sampled about once a second); CPU per simulated second of
both, up to STOP (start-up included, reports not). CAN runs use udp_multicast in a private network
namespace (skipped where `unshare -rn` is not permitted). Prints figures; asserts nothing.

    python bench/realtime_factor.py [--duration 3600] [--fsw build47 build49 ours] [--link serial canfd can]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.hil_process import ROOT, mcap_bytes_per_second, run_hil, summary  # noqa: E402
from harness import netns  # noqa: E402

LINKS = {"serial": ["--link", "serial"], "canfd": ["--link", "can"], "can": ["--link", "can", "--classic-can"]}
NAMES = {"serial": "serial (pty)", "canfd": "CAN FD (udp_multicast)", "can": "classic CAN (udp_multicast)"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", type=Path, default=ROOT / "profiles" / "paper_burst.toml")
    parser.add_argument("--fsw", nargs="+", default=["build47", "build49", "ours"],
                        help="built-in names, or paths of FSW programs (e.g. examples/c_fsw/minimal_fsw)")
    parser.add_argument("--link", nargs="+", default=list(LINKS), choices=list(LINKS))
    parser.add_argument("--duration", type=float, default=3600.0)
    args = parser.parse_args()
    can_ok = netns.unshare_available()
    print(f"virtual clock, {args.duration:g} s of {args.profile.name}")
    print(f"{'link':28s} {'fsw':8s} {'x real time':>11s} {'harness MB':>10s} {'FSW MB':>7s} {'MCAP B/s':>9s} "
          f"{'wall s':>7s} {'CPU ms/s: harness':>17s} {'FSW':>5s}")
    with tempfile.TemporaryDirectory() as tmp:
        for link in args.link:
            if link != "serial" and not can_ok:
                print(f"{NAMES[link]:28s} skipped: no private network namespace (unshare -rn)")
                continue
            for fsw in args.fsw:
                out = Path(tmp) / f"{link}-{fsw}"
                choice = ["--fsw-cmd", fsw] if "/" in fsw else ["--fsw", fsw]
                m = run_hil("run", str(args.profile), *choice, "--duration", str(args.duration), "--out", str(out),
                            "--no-progress", *LINKS[link])
                if m.code not in (0, 1):
                    print(f"{NAMES[link]:28s} {fsw:8s} broke (exit {m.code}): {m.output.strip().splitlines()[-1:]}")
                    continue
                metrics = summary(out)["metrics"]
                print(f"{NAMES[link]:28s} {Path(fsw).name:8s} {metrics['realtime_factor']:11.0f} {m.peak_rss_mb:10.0f} "
                      f"{metrics.get('fsw_peak_rss_mb') or float('nan'):7.0f} {mcap_bytes_per_second(out):9.0f} "
                      f"{m.wall_s:7.1f} {metrics.get('harness_cpu_ms_per_s') or float('nan'):17.2f} "
                      f"{metrics.get('fsw_cpu_ms_per_s') or float('nan'):5.2f}")


if __name__ == "__main__":
    main()
