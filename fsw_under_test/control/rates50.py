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

import numpy as np

from fsw_under_test.attitude.gyro_rates import GyroCalibration
from icd.geometry import ACCEL_AXES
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
    return Reading(met, imu, tag, (g0, g1, g2, g3), (a0, a1, a2, a3), _GYRO_MASK[status])


_GYRO_MASK = tuple(sum(1 << i for i, bit in enumerate(GYRO_VALID_BITS) if status & bit) for status in range(256))


def _wrap(a: tuple, b: tuple) -> tuple[int, int, int, int]:
    """Counter differences a - b of 16-bit wrapping counters (written out: this runs 100 times a second)."""
    return (((a[0] - b[0] + 32768) & 0xFFFF) - 32768, ((a[1] - b[1] + 32768) & 0xFFFF) - 32768,
            ((a[2] - b[2] + 32768) & 0xFFFF) - 32768, ((a[3] - b[3] + 32768) & 0xFFFF) - 32768)


def _rows(axes: np.ndarray, mask: int) -> tuple | None:
    """Rows of the least-squares map from the valid sensors' increments to body axes (None below 3)."""
    use = [i for i in range(4) if mask >> i & 1]
    if len(use) < 3:
        return None
    full = np.zeros((3, 4))
    full[:, use] = np.linalg.pinv(axes[use])
    return tuple(tuple(row) for row in full.tolist())


ACCEL_ROWS = _rows(ACCEL_AXES, 15)


class GyroSolver:
    """Gyro counter increments -> body angle, with the ground calibration the FSW was loaded with
    (the attitude task's: axes, symmetric and asymmetric scale factors), over the valid gyros."""

    def __init__(self, cal: GyroCalibration = GyroCalibration()) -> None:
        self.axes = np.asarray(cal.axes, float)
        self.sf = tuple(float(x) for x in cal.scale_factor)
        self.asf = tuple(float(x) for x in cal.asym_scale_factor)
        self._rows: dict[int, tuple | None] = {}

    def body(self, mask: int, d: list[int]) -> tuple[float, float, float] | None:
        rows = self._rows.get(mask, 0)
        if rows == 0:
            rows = self._rows[mask] = _rows(self.axes, mask)
        if rows is None:
            return None
        (s0, s1, s2, s3), (f0, f1, f2, f3), (d0, d1, d2, d3) = self.sf, self.asf, d
        a0 = GYRO_LSB_RAD * d0 / (1.0 + s0 + (f0 if d0 > 0 else -f0 if d0 < 0 else 0.0))
        a1 = GYRO_LSB_RAD * d1 / (1.0 + s1 + (f1 if d1 > 0 else -f1 if d1 < 0 else 0.0))
        a2 = GYRO_LSB_RAD * d2 / (1.0 + s2 + (f2 if d2 > 0 else -f2 if d2 < 0 else 0.0))
        a3 = GYRO_LSB_RAD * d3 / (1.0 + s3 + (f3 if d3 > 0 else -f3 if d3 < 0 else 0.0))
        r, q, t = rows
        return (r[0] * a0 + r[1] * a1 + r[2] * a2 + r[3] * a3, q[0] * a0 + q[1] * a1 + q[2] * a2 + q[3] * a3,
                t[0] * a0 + t[1] * a1 + t[2] * a2 + t[3] * a3)


def _accel_body(d: tuple) -> tuple[float, float, float]:
    (r, q, t), (d0, d1, d2, d3) = ACCEL_ROWS, d
    return (ACCEL_LSB_M_S * (r[0] * d0 + r[1] * d1 + r[2] * d2 + r[3] * d3),
            ACCEL_LSB_M_S * (q[0] * d0 + q[1] * d1 + q[2] * d2 + q[3] * d3),
            ACCEL_LSB_M_S * (t[0] * d0 + t[1] * d1 + t[2] * d2 + t[3] * d3))


@dataclass(slots=True)
class CycleImu:
    rate: tuple[float, float, float] | None   # body rate over the cycle (None: none computed)
    dv: tuple[float, float, float]             # body dV counted this cycle


class CountCycleImu:
    """Build 4.9 and ours: each new message against the last new one, dt from the IMU counts."""

    def __init__(self, gyros: GyroSolver = GyroSolver()) -> None:
        self.gyros = gyros
        self.last: Reading | None = None

    def cycle(self, pulls: list[Reading]) -> CycleImu:
        ax = ay = az = vx = vy = vz = dt = 0.0
        for r in pulls:
            last = self.last
            if last is not None and r.imu == last.imu:
                continue                                    # stale: ignored, never rejected
            self.last = r
            if last is None:
                continue
            d_angle = self.gyros.body(r.gyro_mask & last.gyro_mask, _wrap(r.gyro, last.gyro))
            if d_angle is None:
                continue
            d_v = _accel_body(_wrap(r.accel, last.accel))
            dt += ((r.tag - last.tag) & 0xFFFF) / IMU_COUNTS_PER_S
            ax, ay, az = ax + d_angle[0], ay + d_angle[1], az + d_angle[2]
            vx, vy, vz = vx + d_v[0], vy + d_v[1], vz + d_v[2]
        return CycleImu((ax / dt, ay / dt, az / dt) if dt > 0 else None, (vx, vy, vz))


class Build47CycleImu:
    """Build 4.7: MET tags, 0 for a stale message; the dt check; no retention of the last good angles."""

    def __init__(self, tolerance_s: float, gyros: GyroSolver = GyroSolver()) -> None:
        self.tolerance, self.gyros = tolerance_s, gyros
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
            d_angle = self.gyros.body(r.gyro_mask & prev[2].gyro_mask, _wrap(r.gyro, prev[2].gyro))
            if d_angle is None:
                continue
            rates.append(tuple(a / NOMINAL_DT_S for a in d_angle))
            d_v = _accel_body(_wrap(r.accel, prev[2].accel))
            dv = [a + b for a, b in zip(dv, d_v)]
        if not rates:
            return CycleImu(None, tuple(dv))
        return CycleImu(tuple(sum(c) / len(rates) for c in zip(*rates)), tuple(dv))
