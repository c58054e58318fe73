"""The control task's own 50 Hz IMU processing: two pulls per cycle in, a body rate and the dV
over the cycle out (AAS 06-086: "this task has only two IMU messages in any given software
cycle"). The only part of the control task that differs between builds.

Build 4.7 (Build47CycleImu): as its Tables 1 and 2 - MET-at-pull tags, a stale message tagged 0,
the dt limit check rejecting the stale sample and the one after it, no retention of the last good
angles, dTheta over an assumed 10 ms: a skip doubles the rate, and the rejected samples' dV is lost.
Build 4.9 and ours (CountCycleImu): dt from the IMU time tags, stale pulls ignored, no gaps.
Plain floats: a cycle is two messages, far below numpy's per-call cost.
"""
from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from icd.geometry import ACCEL_AXES, GYRO_AXES
from icd.messages import ACCEL_LSB_M_S, GYRO_LSB_RAD, GYRO_VALID_BITS, IMU_COUNTS_PER_S

_PULL = struct.Struct("<Id24sH")
_IMU = struct.Struct("<BBBxH4H4HH")
NOMINAL_DT_S = 0.01


@dataclass(slots=True)
class Reading:
    """One pull as the control task reads it."""
    met: float
    imu: bytes                 # the S-SIRU message (stale: the same bytes as the pull before)
    tag: int
    gyro: tuple
    accel: tuple
    gyro_mask: int             # bit i: gyro i valid


def read_pull(data: bytes) -> Reading | None:
    """None when the embedded S-SIRU message fails its CRC (the link already checked the pull's)."""
    _, met, imu, _ = _PULL.unpack(data)
    if binascii.crc_hqx(imu[:-2], 0xFFFF) != int.from_bytes(imu[-2:], "little"):
        return None
    _, status, _, tag, g0, g1, g2, g3, a0, a1, a2, a3, _ = _IMU.unpack(imu)
    mask = sum(1 << i for i, bit in enumerate(GYRO_VALID_BITS) if status & bit)
    return Reading(met, imu, tag, (g0, g1, g2, g3), (a0, a1, a2, a3), mask)


def _wrap(a: tuple, b: tuple) -> list[int]:
    """Counter differences a - b of 16-bit wrapping counters."""
    return [((x - y + 32768) & 0xFFFF) - 32768 for x, y in zip(a, b)]


@lru_cache(maxsize=32)
def _solver(mask: int, accel: bool) -> tuple | None:
    """Rows of the least-squares map from the valid sensors' increments to body axes (None below 3)."""
    use = [i for i in range(4) if mask >> i & 1]
    if len(use) < 3:
        return None
    pinv = np.linalg.pinv((ACCEL_AXES if accel else GYRO_AXES)[use])
    full = np.zeros((3, 4))
    full[:, use] = pinv
    return tuple(tuple(row) for row in full.tolist())


def _body(solver: tuple, d: list[int], lsb: float) -> tuple[float, float, float]:
    return tuple(lsb * (r[0] * d[0] + r[1] * d[1] + r[2] * d[2] + r[3] * d[3]) for r in solver)


@dataclass(slots=True)
class CycleImu:
    rate: tuple[float, float, float] | None   # body rate over the cycle (None: none computed)
    dv: tuple[float, float, float]             # body dV counted this cycle


class CountCycleImu:
    """Build 4.9 and ours: each new message against the last new one, dt from the IMU counts."""

    def __init__(self) -> None:
        self.last: Reading | None = None

    def cycle(self, pulls: list[Reading]) -> CycleImu:
        angle, dv, dt = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.0
        for r in pulls:
            last = self.last
            if last is not None and r.imu == last.imu:
                continue                                    # stale: ignored, never rejected
            self.last = r
            if last is None:
                continue
            gyros = _solver(r.gyro_mask & last.gyro_mask, False)
            if gyros is None:
                continue
            d_angle = _body(gyros, _wrap(r.gyro, last.gyro), GYRO_LSB_RAD)
            d_v = _body(_solver(15, True), _wrap(r.accel, last.accel), ACCEL_LSB_M_S)
            dt += ((r.tag - last.tag) & 0xFFFF) / IMU_COUNTS_PER_S
            angle = [a + b for a, b in zip(angle, d_angle)]
            dv = [a + b for a, b in zip(dv, d_v)]
        return CycleImu(tuple(a / dt for a in angle) if dt > 0 else None, tuple(dv))


class Build47CycleImu:
    """Build 4.7: MET tags, 0 for a stale message; the dt check; no retention of the last good angles."""

    def __init__(self, tolerance_s: float) -> None:
        self.tolerance = tolerance_s
        self.prev: tuple[float, bool, Reading] | None = None    # tag, accepted, reading

    def cycle(self, pulls: list[Reading]) -> CycleImu:
        rates, dv = [], [0.0, 0.0, 0.0]
        for r in pulls:
            prev = self.prev
            stale = prev is not None and r.imu == prev[2].imu
            tag = 0.0 if stale else r.met
            accepted = prev is None or abs(tag - prev[0] - NOMINAL_DT_S) <= self.tolerance
            self.prev = (tag, accepted, r)
            if prev is None or not (accepted and prev[1]):
                continue
            gyros = _solver(r.gyro_mask & prev[2].gyro_mask, False)
            if gyros is None:
                continue
            d_angle = _body(gyros, _wrap(r.gyro, prev[2].gyro), GYRO_LSB_RAD)
            rates.append(tuple(a / NOMINAL_DT_S for a in d_angle))
            d_v = _body(_solver(15, True), _wrap(r.accel, prev[2].accel), ACCEL_LSB_M_S)
            dv = [a + b for a, b in zip(dv, d_v)]
        if not rates:
            return CycleImu(None, tuple(dv))
        return CycleImu(tuple(sum(c) / len(rates) for c in zip(*rates)), tuple(dv))
