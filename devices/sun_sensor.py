"""Digital Sun sensor head: the Sun's two angles in the head's axes, from the truth attitude.

Head frame S: boresight +Z_S, mounted by the rotation R_BS (head to body). The Sun in head axes
is s_S = R_BS^T R(q_BI)^T s_I (q_BI as in icd/geometry.py). A digital sensor measures two slit
angles, alpha = atan2(s_x, s_z) and beta = atan2(s_y, s_z); each is reported as the integer count
round((angle + noise) / lsb), noise N(0, sigma) per angle and sample. Valid when the Sun is in
front of the head (s_z > 0) and both true angles are within +/- fov (a square field of view);
otherwise the valid flag is false and the counts are 0. The body Sun vector the FSW would form,
R_BS (tan a, tan b, 1) / norm, is given too (NaN when invalid).
Numbers: representative of an Adcole digital Sun sensor head (the paper names Adcole Sun sensors
as MESSENGER's Sun-relative backup and EA mode's reference, without numbers): +/-64 deg, 14-bit
angles (128 deg / 2^14 = 0.0078 deg), 0.02 deg noise. Boresight -Y (the sunshade) by default.
Reads truth only: attitude and an inertial Sun direction, given by the caller.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from icd.geometry import SUN_SENSOR_ALIGNMENT

from devices.normals import Normals

SUNSHADE_MOUNT = tuple(SUN_SENSOR_ALIGNMENT.as_quat())   # +Z_S -> -Y_B (icd.geometry)


@dataclass(frozen=True)
class SunSensorParams:
    mounting_q: tuple[float, float, float, float] = SUNSHADE_MOUNT   # R_BS, scalar last
    fov_deg: float = 64.0            # half-width of the square field, per angle
    noise_deg: float = 0.02          # 1 sigma per angle
    lsb_deg: float = 128.0 / 2**14


@dataclass
class SunSample:
    alpha_count: np.ndarray     # (n,) int32, 0 when invalid
    beta_count: np.ndarray
    valid: np.ndarray           # (n,) bool
    sun_b: np.ndarray           # (n, 3) unit Sun vector in body axes from the counts, NaN when invalid


class SunSensor:
    def __init__(self, params: SunSensorParams, rng: np.random.Generator) -> None:
        self.p, self.rng = params, rng
        self._normals = Normals(rng)        # measure_one() is called per 50 Hz cycle: draws taken ahead
        self.mount = Rotation.from_quat(params.mounting_q)
        self._head_rows = tuple(tuple(r) for r in self.mount.inv().as_matrix().tolist())

    def true_angles(self, q_bi: np.ndarray, sun_i: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """alpha, beta (rad) and s_z of the Sun in head axes."""
        q = np.atleast_2d(np.asarray(q_bi, float))
        sun = np.array(np.broadcast_to(np.asarray(sun_i, float), (len(q), 3)))   # scipy wants it writable
        s = (Rotation.from_quat(q) * self.mount).inv().apply(sun)
        s = s / np.linalg.norm(s, axis=1, keepdims=True)
        return np.arctan2(s[:, 0], s[:, 2]), np.arctan2(s[:, 1], s[:, 2]), s[:, 2]

    def measure_one(self, q_bi, sun_i) -> tuple[int, int, bool]:
        """measure() of one attitude in plain floats (the closed loop reads the head every cycle):
        the same draws and counts, (alpha count, beta count, valid)."""
        x, y, z, w = (float(v) for v in q_bi)
        sx, sy, sz = (float(v) for v in sun_i)
        # body = R(q)^T sun, then head = R_BS^T body
        tx, ty, tz = 2.0 * (y * sz - z * sy), 2.0 * (z * sx - x * sz), 2.0 * (x * sy - y * sx)
        bx = sx - w * tx + (y * tz - z * ty)
        by = sy - w * ty + (z * tx - x * tz)
        bz = sz - w * tz + (x * ty - y * tx)
        (r0, r1, r2) = self._head_rows
        hx, hy, hz = (r[0] * bx + r[1] * by + r[2] * bz for r in (r0, r1, r2))
        norm = math.sqrt(hx * hx + hy * hy + hz * hz)
        hx, hy, hz = hx / norm, hy / norm, hz / norm
        alpha, beta = math.atan2(hx, hz), math.atan2(hy, hz)
        sigma = math.radians(self.p.noise_deg)
        na, nb = (d * sigma for d in self._normals.take_list(2))
        fov, lsb = math.radians(self.p.fov_deg), math.radians(self.p.lsb_deg)
        valid = hz > 0 and abs(alpha) <= fov and abs(beta) <= fov
        if not valid:
            return 0, 0, False
        return round((alpha + na) / lsb), round((beta + nb) / lsb), True      # half to even, as np.round

    def measure(self, q_bi: np.ndarray, sun_i: np.ndarray) -> SunSample:
        """One sample per attitude row; sun_i is (3,) or one inertial direction per row."""
        alpha, beta, front = self.true_angles(q_bi, sun_i)
        noise = self._normals.take(2 * len(alpha)).reshape(-1, 2) * np.radians(self.p.noise_deg)   # one draw per row
        fov = np.radians(self.p.fov_deg)
        valid = (front > 0) & (np.abs(alpha) <= fov) & (np.abs(beta) <= fov)
        lsb = np.radians(self.p.lsb_deg)
        counts = np.round((np.column_stack([alpha, beta]) + noise) / lsb)
        counts = np.where(valid[:, None], counts, 0).astype(np.int32)
        tan = np.tan(counts * lsb)
        head = np.column_stack([tan, np.ones(len(tan))])
        sun_b = self.mount.apply(head / np.linalg.norm(head, axis=1, keepdims=True))
        sun_b[~valid] = np.nan
        return SunSample(counts[:, 0], counts[:, 1], valid, sun_b)
