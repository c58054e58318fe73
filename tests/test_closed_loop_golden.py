"""Golden outputs of the closed-loop harness: every cycle's downlink and every MajorFrame's truth,
for fixed profiles, seeds and command sequences, against a capture of the code before its
performance work (tests/data/closed_loop_golden.npz). Wire bytes must be identical; truth floats
are compared bit for bit too (ULP_ALLOWED lists any field allowed a few ulp, with the reason).

Regenerate (only when an output change is intended, and say why in the commit):

    PYTHONPATH=. python3 tests/test_closed_loop_golden.py --write
Show which fields differ without pytest:

    PYTHONPATH=. python3 tests/test_closed_loop_golden.py
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from harness.closed_loop import ClosedLoopScenario
from harness.profile import parse_profile

GOLDEN = Path(__file__).parent / "data" / "closed_loop_golden.npz"

# Gyro failures of every mode (with ends, so the counters jump back), both trackers, ground
# commands, a slow IMU clock (99-message seconds).
PROFILE_A = """
[run]
name = "golden-a"
duration_s = 30
seed = 11
[closed_loop]
[imu_clock]
rate_error_ppm = -50.0
[trackers.ast2]
enabled = true
misalignment_arcsec = [1333.4, -640.9, -428.3]
[[gyros.failures]]
gyro = "B"
at_s = 3.0
mode = "noisy"
until_s = 6.5
[[gyros.failures]]
gyro = "C"
at_s = 8.013
mode = "dead"
until_s = 11.2
[[gyros.failures]]
gyro = "D"
at_s = 20.5
mode = "stuck"
[[commands]]
at_s = 4.0
mode = "inertial"
[[commands]]
at_s = 6.0
bias_estimation = true
[[commands]]
at_s = 15.0
tcm_dv_m_s = 0.5
"""

# A fast IMU clock (a 101-message second every ~11 s: skipped messages), another seed, a tracker
# outage, inertial from the start.
PROFILE_B = """
[run]
name = "golden-b"
duration_s = 12
seed = 3
start_met = 20000
[closed_loop]
initial_mode = "inertial"
[imu_clock]
rate_error_ppm = 900.0
initial_phase_s = 0.0012
[trackers.ast1]
outages = [[2.0, 4.5]]
"""

# A slow IMU clock (99-message seconds: stale pulls), yet another seed.
PROFILE_C = """
[run]
name = "golden-c"
duration_s = 15
seed = 5
[closed_loop]
[imu_clock]
rate_error_ppm = -900.0
initial_phase_s = 0.0088
"""

RUNS = {"a": (PROFILE_A, 30), "b": (PROFILE_B, 12), "c": (PROFILE_C, 15)}
ULP_ALLOWED: dict[str, int] = {}      # field -> max ulp difference allowed (none so far)


def _commands(seconds: int, seed: int):
    """Per cycle: (wheel torques, thruster on-times) or None (no answer came: the last one is held)."""
    rng = np.random.default_rng(seed)
    torques = rng.normal(0.0, 2e-3, (seconds, 50, 4))
    skip = rng.random((seconds, 50)) < 0.05
    out = []
    for i in range(seconds):
        row = []
        for j in range(50):
            if skip[i, j]:
                row.append(None)
            elif 10 <= i < 13:                      # a burn: all four thrusters every cycle
                row.append((tuple(torques[i, j]), (0.02,) * 4))
            elif i == 16 and j % 7 == 0:            # short, uneven pulses
                row.append((tuple(torques[i, j]), (0.004, 0.0, 0.013, 0.009)))
            else:
                row.append((tuple(torques[i, j]), ()))
        out.append(row)
    return out


def _flat(prefix: str, value, out: dict[str, list]) -> None:
    if isinstance(value, np.ndarray) and value.dtype.names:
        for name in value.dtype.names:
            _flat(f"{prefix}.{name}", value[name], out)
        return
    out.setdefault(prefix, []).append(np.atleast_1d(np.asarray(value)))


def capture(profile_text: str, seconds: int) -> dict[str, np.ndarray]:
    """Every output of the run as flat arrays (one key per field, rows of all cycles/frames joined)."""
    s = ClosedLoopScenario(parse_profile(profile_text))
    rows: dict[str, list] = {}
    for i, per_cycle in zip(range(seconds), _commands(seconds, s.seed)):
        s.begin(s.start + i)
        for j, cmd in enumerate(per_cycle):
            d = s.cycle(j)
            _flat("cycle.n", len(d.ids), rows)
            _flat("cycle.ids", np.array(d.ids, np.int64), rows)
            _flat("cycle.bytes", np.frombuffer(b"".join(d.messages), np.uint8), rows)
            _flat("cycle.lengths", np.array([len(m) for m in d.messages], np.int64), rows)
            _flat("cycle.mets", np.array(d.mets, float), rows)
            _flat("cycle.data_messages", d.data_messages, rows)
            _flat("cycle.command_met", np.array([m for m, _ in d.commands], float), rows)
            _flat("cycle.command_bytes", np.frombuffer(b"".join(c.encode() for _, c in d.commands), np.uint8), rows)
            if cmd is not None:
                s.apply(*cmd)
        f = s.end()
        for name in ("pulls", "trackers", "sun", "tach"):
            _flat(f"frame.{name}.bytes", np.frombuffer(getattr(f, name).tobytes(), np.uint8), rows)
        for name in ("pull_met", "tracker_ids", "tracker_after"):
            _flat(f"frame.{name}", getattr(f, name), rows)
        _flat("frame.trackers.n", len(f.trackers), rows)
        for field in dataclasses.fields(f.truth):
            value = getattr(f.truth, field.name)
            _flat(f"truth.{field.name}", np.array(value, dtype=str) if field.name == "trk_name" else value, rows)
    return {k: np.concatenate(v) for k, v in rows.items()}


def _ulps(a: np.ndarray, b: np.ndarray) -> int:
    """Max distance in ulp between two float arrays of the same shape (NaN equal to NaN)."""
    ia, ib = a.astype(np.float64).view(np.int64), b.astype(np.float64).view(np.int64)
    ia = np.where(ia < 0, np.int64(-2**63) - ia, ia)     # monotonic integer order of the floats
    ib = np.where(ib < 0, np.int64(-2**63) - ib, ib)
    both_nan = np.isnan(a) & np.isnan(b)
    d = np.where(both_nan, 0, np.abs(ia - ib))
    return int(d.max()) if d.size else 0


def differences(expected: dict[str, np.ndarray], got: dict[str, np.ndarray]) -> list[str]:
    """One line per field that differs beyond what ULP_ALLOWED allows (ulp counts reported)."""
    out = []
    for key in sorted(set(expected) | set(got)):
        if key not in got or key not in expected:
            out.append(f"{key}: {'missing' if key not in got else 'not in the capture'}")
            continue
        a, b = expected[key], got[key]
        if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
            out.append(f"{key}: shape/dtype {a.shape} {a.dtype} -> {b.shape} {b.dtype}")
        elif a.dtype.kind == "f":
            ulps = _ulps(a, b)
            if ulps > ULP_ALLOWED.get(key.split("/", 1)[1], 0):
                first = np.flatnonzero((a != b) & ~(np.isnan(a) & np.isnan(b)))[0]
                out.append(f"{key}: {ulps} ulp (first at flat index {first}: {a.flat[first]!r} -> {b.flat[first]!r})")
        elif not np.array_equal(a, b):
            first = np.flatnonzero(a.ravel() != b.ravel())[0]
            out.append(f"{key}: differs (first at flat index {first}: {a.flat[first]!r} -> {b.flat[first]!r})")
    return out


def capture_all() -> dict[str, np.ndarray]:
    return {f"{run}/{k}": v for run, (text, seconds) in RUNS.items() for k, v in capture(text, seconds).items()}


@pytest.mark.skipif(not GOLDEN.exists(), reason="no golden capture")
def test_closed_loop_outputs_unchanged():
    with np.load(GOLDEN) as z:
        expected = {k: z[k] for k in z.files}
    assert differences(expected, capture_all()) == []


def test_plain_float_rotations_are_scipys():
    """devices.star_tracker's plain-float quaternion product and rotation vector are scipy's Rotation
    bit for bit (the closed loop's tracker fast path relies on it; a scipy upgrade could change it)."""
    from scipy.spatial.transform import Rotation

    from devices.star_tracker import compose_quat, rotvec_quat
    rng = np.random.default_rng(7)
    for k in range(3000):
        p, q = Rotation.from_quat(rng.normal(size=(2, 4)))
        v = rng.normal(size=3) * (2e-4 if k % 2 else 3e-2)         # both sides of from_rotvec's series
        pq = (p * q).as_quat().tolist()
        assert tuple(pq) == compose_quat(tuple(p.as_quat().tolist()), tuple(q.as_quat().tolist()))
        assert tuple(Rotation.from_rotvec(v).as_quat().tolist()) == rotvec_quat(tuple(v.tolist()))


if __name__ == "__main__":
    if "--write" in sys.argv:
        GOLDEN.parent.mkdir(exist_ok=True)
        np.savez_compressed(GOLDEN, **capture_all())
        print(f"wrote {GOLDEN}")
    else:
        with np.load(GOLDEN) as z:
            diff = differences({k: z[k] for k in z.files}, capture_all())
        print("\n".join(diff) or "identical")
        sys.exit(1 if diff else 0)
