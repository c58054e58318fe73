"""Real-time factor of each link: MET seconds run per wall second in virtual (lockstep) mode.

Runs `hil run` (a real FSW process over a real link) for each link and measures the loop from
the recording itself: MET span / wall span of the frames that crossed, so FSW start-up and
scoring are left out. CAN runs use udp_multicast in a private network namespace (skipped where
`unshare -rn` is not permitted). Usage: python bench/realtime_factor.py [--duration S] [--fsw NAME]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harness import netns                      # noqa: E402
from harness.run_data import load_run          # noqa: E402

LINKS = {"serial (pty)": ["--link", "serial"],
         "CAN FD (udp_multicast)": ["--link", "can"],
         "classic CAN (udp_multicast)": ["--link", "can", "--classic-can"]}


def measure(profile: Path, fsw: str, duration: float, link_args: list[str], out: Path) -> tuple[float, float, int]:
    """(real-time factor of the loop, whole command wall time, frames) for one link."""
    cmd = [sys.executable, "-m", "harness.cli", "run", str(profile), "--fsw", fsw, "--duration",
           str(duration), "--out", str(out), "--no-progress", *link_args]
    start = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode not in (0, 1):
        raise RuntimeError(f"{' '.join(cmd)} exited {done.returncode}: {done.stdout}{done.stderr}")
    frames = load_run(out / "run.mcap").table("/bus/frames")
    met, when = frames["met"], frames["wall"]
    return (met.max() - met.min()) / (when.max() - when.min()), wall, len(met)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", type=Path, default=ROOT / "profiles" / "paper_burst.toml")
    parser.add_argument("--fsw", default="build49")
    parser.add_argument("--duration", type=float, default=60.0)
    args = parser.parse_args()
    can_ok = netns.unshare_available()
    print(f"real-time factor, virtual clock, {args.fsw}, {args.duration:g} s of {args.profile.name}")
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, link_args) in enumerate(LINKS.items()):
            if "--link" in link_args and "can" in link_args and not can_ok:
                print(f"  {name:30s} skipped: no private network namespace (unshare -rn)")
                continue
            rtf, wall, frames = measure(args.profile, args.fsw, args.duration, link_args, Path(tmp) / str(i))
            print(f"  {name:30s} {rtf:7.1f} x real time  ({frames} frames, {frames * rtf / args.duration:,.0f} "
                  f"frames/s, command {wall:.1f} s)")


if __name__ == "__main__":
    main()
