"""CPU cost of the truth dynamics per simulated second, as the 50 Hz closed loop will call it.

Runs the MESSENGER-like spacecraft (dynamics.messenger_like) in EA spin for --seconds: one
step() per control cycle with wheel torques that change every cycle (a fixed pseudo-random
sequence: the cost, not a controller, is measured), a tachometer read per cycle, and one
sample() per second at 100 IMU-like instants; then the same with all four thrusters firing
(a TCM). Times with the process CPU clock (the machine is shared: wall time would count other
people's work) and prints ms of CPU per simulated second, the ceiling on the real-time factor
it implies and the projection for the paper's 290,000 s. Prints figures; asserts nothing.

    python bench/dynamics_cost.py [--seconds 200]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dynamics import CycleCommand, Dynamics, InitialState, messenger_like  # noqa: E402

EA_RATE = 2.0 * math.pi / (3.5 * 3600.0)
RUN_80H_S = 290_000


def commands(cycles: int, thrust: bool) -> list[CycleCommand]:
    rng = np.random.default_rng(1)
    torque = rng.normal(0.0, 2e-3, (cycles, 4)).tolist()
    on = (0.02,) * 4 if thrust else ()
    return [CycleCommand(tuple(u), on) for u in torque]


def measure(seconds: int, thrust: bool) -> dict[str, float]:
    dyn = Dynamics(messenger_like(), InitialState(met=10_000.0, omega_b=(0.0, EA_RATE, 0.0),
                                                  wheel_speed_rad_s=(60.0, -40.0, 25.0, 10.0)))
    cmds = commands(50 * seconds, thrust)
    offsets = np.arange(1, 101) * 0.01 - 0.0037          # 100 sample instants in each second
    t_step = t_tach = t_sample = 0.0
    for s in range(seconds):
        a = time.process_time()
        for c in cmds[50 * s:50 * (s + 1)]:
            dyn.step(c)
        b = time.process_time()
        for _ in range(50):                               # what 50 reads cost (state unchanged)
            dyn.read_tachometers()
        c_ = time.process_time()
        dyn.sample(dyn.met - 1.0 + offsets)
        t_step, t_tach, t_sample = t_step + b - a, t_tach + c_ - b, t_sample + time.process_time() - c_
    per = 1e3 / seconds
    return {"step": t_step * per, "tach": t_tach * per, "sample": t_sample * per}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=int, default=200)
    args = parser.parse_args()
    print(f"dynamics cost, {args.seconds} simulated s per case, load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores (ms of CPU per simulated second)")
    print(f"{'case':<10} {'step x50':>9} {'tach x50':>9} {'sample':>8} {'total':>8} {'us/cycle':>9} "
          f"{'RTF ceiling':>12} {'290,000 s':>10}")
    for name, thrust in (("EA coast", False), ("TCM burn", True)):
        m = measure(args.seconds, thrust)
        total = sum(m.values())
        print(f"{name:<10} {m['step']:9.2f} {m['tach']:9.2f} {m['sample']:8.2f} {total:8.2f} "
              f"{m['step'] * 1e3 / 50:9.1f} {1e3 / total:11.0f}x {total * RUN_80H_S / 6e4:8.1f} min")


if __name__ == "__main__":
    main()
