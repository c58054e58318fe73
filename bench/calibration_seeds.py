"""The calibration's consistency over seeds: runs a calibration profile for each seed (build49,
serial, virtual clock), calibrates it (`hil calibrate`) with each tag source asked for, and prints
per parameter how many seeds put the estimate within 3 sigma of the emulator's truth, and the
ensemble NEES (sum over seeds of the squared errors / sigma^2, chi-square with 24 x seeds dof)
against its 95 % interval. Asserts nothing.

    python bench/calibration_seeds.py [--profile profiles/calibration_2005.toml] [--seeds 20] [--tags imu fsw]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

HERE = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", default=str(HERE / "profiles/calibration_2005.toml"))
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--fsw", default="build49")
    ap.add_argument("--tags", nargs="+", default=["imu"], choices=("imu", "fsw", "pull"))
    args = ap.parse_args()
    z: dict[str, list[np.ndarray]] = {t: [] for t in args.tags}
    names: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            run = Path(tmp) / f"s{seed}"
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "harness.cli", "run", args.profile, "--fsw", args.fsw, "--seed",
                            str(seed), "--out", str(run), "--no-progress"], check=False, capture_output=True)
            t1 = time.perf_counter()
            for tags in args.tags:
                out = run / f"cal-{tags}"
                subprocess.run([sys.executable, "-m", "harness.cli", "calibrate", str(run / "run.mcap"), "--out",
                                str(out), "--tags", tags], check=True, capture_output=True)
                rows = json.loads((out / "calibration.json").read_text())["parameters"]
                names = [r["name"] for r in rows]
                z[tags].append(np.array([(r["estimate"] - r["truth"]) / r["sigma"] for r in rows]))
            print(f"seed {seed}: run {t1 - t0:.0f} s, calibrations {time.perf_counter() - t1:.0f} s, max |z| "
                  + ", ".join(f"{t} {np.abs(z[t][-1]).max():.2f}" for t in args.tags), flush=True)
            (run / "run.mcap").unlink(missing_ok=True)
    for tags, rows in z.items():
        Z = np.array(rows)
        dof = Z.size
        lo, hi = chi2.ppf([0.025, 0.975], dof)
        print(f"\ntags {tags}: {len(rows)} seeds; ensemble NEES {np.sum(Z ** 2):.1f} (95 % interval {lo:.1f}-{hi:.1f}, "
              f"{dof} dof)")
        for k, name in enumerate(names):
            print(f"  {name:15s} within 3 sigma in {int(np.sum(np.abs(Z[:, k]) < 3))}/{len(rows)} seeds, "
                  f"mean z {Z[:, k].mean():+.2f}, rms z {np.sqrt(np.mean(Z[:, k] ** 2)):.2f}")


if __name__ == "__main__":
    main()
