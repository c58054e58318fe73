"""Time-tag accuracy of our window-bracket corrector against Build 4.9, on every bench profile.

Feeds the scenario's pulls (in process, no link) to both FSWs and scores each published tag
flagged SAMPLE_TAG_VALID against the emulator's true sampling MET, after the profile's warm-up,
as the scorer does; `valid` is the share of new-message samples so flagged after the warm-up.
noisy_bus loses 1 % of the pulls (its dropped + corrupted frames). Also prints ours' CPU cost
per message and its published drift. `--sweep N` runs profiles/clock_sweep.toml over N seeds
(from its own), each seed's clock drawn by harness.dispersions.disperse, and prints the drawn
rate, put jitter, first-pull delay and phase with ours' RMS, max and valid fraction, and the RMS of
every tag after the warm-up, flagged or not (what a flag could hide); a seed passes as the
profile's criteria do: both RMS within 10 us and at least half of the tags flagged.
Usage: python bench/corrector_accuracy.py [--seeds N] [profile names...]
       python bench/corrector_accuracy.py --sweep 20
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fsw_under_test.build49 import Build49     # noqa: E402
from fsw_under_test.ours import Ours           # noqa: E402
from harness.dispersions import disperse      # noqa: E402
from harness.profile import Profile, load_profile   # noqa: E402
from harness.scenario import Scenario          # noqa: E402
from icd.messages import SAMPLE_NEW, SAMPLE_TAG_VALID   # noqa: E402

LOST = {"noisy_bus": 0.01}


def score(profile: Profile, lost: float) -> dict:
    """RMS / max of the valid tags' error after warm-up and the valid fraction for both FSWs,
    ours' seconds of CPU and last drift."""
    fsws, cpu = {"ours": Ours(), "build4.9": Build49()}, {"ours": 0.0, "build4.9": 0.0}
    errors = {name: [] for name in fsws}
    every = {name: [] for name in fsws}          # every new message's tag, flagged or not
    new, valid = {name: 0 for name in fsws}, {name: 0 for name in fsws}
    rng, drift, messages = np.random.default_rng(7), float("nan"), 0
    warm_end = profile.run.start_met + profile.scoring.warmup_s
    for frame in Scenario(profile).major_frames():
        t = frame.truth
        truth = dict(zip(t.msg_index.tolist(), t.msg_sample_met))
        index_of = dict(zip(t.pull_seq.tolist(), t.pull_index.tolist()))
        pulls = frame.pulls[rng.random(len(frame.pulls)) >= lost]
        messages += t.messages_in_second
        for name, fsw in fsws.items():
            start = time.process_time()
            report = fsw.on_second(frame.second, pulls, frame.trackers[:0], [])
            cpu[name] += time.process_time() - start
            if name == "ours":
                drift = report.drift_ppm
            if frame.second >= warm_end:
                s = report.samples
                for seq, tag, flags in zip(s["pull_seq"].tolist(), s["time_tag"].tolist(), s["flags"].tolist()):
                    if flags & SAMPLE_NEW:
                        new[name] += 1
                        valid[name] += bool(flags & SAMPLE_TAG_VALID)
                        if index_of[seq] in truth:
                            every[name].append(tag - truth[index_of[seq]])
                    if flags & SAMPLE_TAG_VALID and index_of[seq] in truth:
                        errors[name].append(tag - truth[index_of[seq]])
    out = {name: (float(np.sqrt(np.mean(np.square(e)))), float(np.max(np.abs(e)))) if e else (math.nan, math.nan)
           for name, e in errors.items()}
    out["every"] = {name: float(np.sqrt(np.mean(np.square(e)))) if e else math.nan for name, e in every.items()}
    return {**out, "us_per_msg": {n: 1e6 * c / messages for n, c in cpu.items()}, "drift": drift,
            "valid": {n: valid[n] / new[n] if new[n] else math.nan for n in fsws}}


def sweep(seeds: int, limit_s: float = 10e-6, min_valid: float = 0.5) -> None:
    """clock_sweep over seeds: each seed's draws (disperse), ours' RMS, max and valid fraction."""
    base = load_profile(ROOT / "profiles" / "clock_sweep.toml")
    print(f"{'seed':>4s} {'rate ppm':>9s} {'jitter ms':>9s} {'fpd ms':>7s} {'phase ms':>8s} {'ours RMS':>10s}"
          f" {'ours max':>10s} {'valid':>6s} {'all tags':>10s} {'4.9 RMS':>10s}")
    worst, worst_every, passed = 0.0, 0.0, 0
    for k in range(seeds):
        seed = base.run.seed + k
        dispersed, drawn = disperse(base, seed)
        # the draws applied here; the scenario must not draw again (dispersions off), same seed
        profile = dispersed.model_copy(update={"dispersions": None,
                                               "run": dispersed.run.model_copy(update={"seed": seed})})
        r = score(profile, 0.0)
        (o_rms, o_max), (b_rms, _) = r["ours"], r["build4.9"]
        c, bus = profile.imu_clock, profile.bus
        print(f"{seed:4d} {c.rate_error_ppm:9.2f} {c.put_jitter_s * 1e3:9.3f} {bus.first_pull_delay_s * 1e3:7.3f}"
              f" {c.initial_phase_s * 1e3:8.3f} {o_rms * 1e6:8.2f}us {o_max * 1e6:8.1f}us {r['valid']['ours']:6.3f}"
              f" {r['every']['ours'] * 1e6:8.2f}us {b_rms * 1e6:8.1f}us", flush=True)
        worst = max(worst, o_rms if o_rms == o_rms else math.inf)
        worst_every = max(worst_every, r["every"]["ours"])
        passed += bool(o_rms <= limit_s and r["every"]["ours"] <= limit_s and r["valid"]["ours"] >= min_valid)
    print(f"worst ours RMS {worst * 1e6:.2f} us (all tags, flagged or not: {worst_every * 1e6:.2f} us); {passed}/{seeds} seeds"
          f" within {limit_s * 1e6:.0f} us RMS, flagged and every tag, with >= {min_valid:.0%} of the tags valid")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("profiles", nargs="*", help="names in profiles/ (default: all)")
    parser.add_argument("--seeds", type=int, default=1, help="seeds per profile (the profile's, then +1...)")
    parser.add_argument("--sweep", type=int, metavar="N", help="clock_sweep over N dispersed seeds instead")
    args = parser.parse_args()
    if args.sweep:
        sweep(args.sweep)
        return
    names = args.profiles or sorted(p.stem for p in (ROOT / "profiles").glob("*.toml"))
    print(f"{'profile':16s} {'seed':>4s} {'ours RMS':>10s} {'ours max':>10s} {'4.9 RMS':>10s} {'4.9 max':>10s}"
          f" {'ratio':>7s} {'valid':>6s} {'ours us/msg':>11s} {'4.9 us/msg':>10s} {'drift ppm':>10s}")
    for name in names:
        base = load_profile(ROOT / "profiles" / f"{name}.toml")
        for k in range(args.seeds):
            profile = base.model_copy(update={"run": base.run.model_copy(update={"seed": base.run.seed + k})})
            r = score(profile, LOST.get(name, 0.0))
            (o_rms, o_max), (b_rms, b_max) = r["ours"], r["build4.9"]
            print(f"{name:16s} {profile.run.seed:4d} {o_rms * 1e6:8.2f}us {o_max * 1e6:8.1f}us {b_rms * 1e6:8.1f}us"
                  f" {b_max * 1e6:8.1f}us {b_rms / o_rms:6.0f}x {r['valid']['ours']:6.3f} {r['us_per_msg']['ours']:11.1f}"
                  f" {r['us_per_msg']['build4.9']:10.1f} {r['drift']:10.4f}")


if __name__ == "__main__":
    main()
