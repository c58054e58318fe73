"""Four QA3000 accelerometers on the gyro pyramid: dV counters at given sample instants.

dV_i(t) = ((1 + sf_i) a_i.f + bias_i)(t - t_first) + velocity random walk (white acceleration
noise); counter = floor(counter_start + dV / LSB) mod 65536 of the exact accumulated dV.
f is the profile's constant specific force, or, in the closed loop, the truth's: a motion with
dv_imu(t) (the integral of the specific force at the IMU, body axes) gives
(1 + sf_i) a_i.(dv_imu(t) - dv_imu(t_first)) in place of the force term.
"""
from __future__ import annotations

import math

import numpy as np
from icd.geometry import ACCEL_AXES
from icd.messages import ACCEL_LSB_M_S

from devices.gyro_model import FEW_SAMPLES
from devices.normals import Normals

G0 = 9.80665
UG = 1e-6 * G0   # micro-g -> m/s^2


class AccelModel:
    def __init__(self, section, rng: np.random.Generator, truth=None) -> None:
        self.truth = truth if hasattr(truth, "dv_imu") else None
        self.scale = 1.0 + np.asarray(section.scale_factor_ppm, float) * 1e-6
        self.bias = np.asarray(section.bias_ug, float) * UG
        self._dv_first: np.ndarray | None = None
        force = ACCEL_AXES @ np.asarray(section.specific_force_m_s2, float)
        self.sensed = (1.0 + np.asarray(section.scale_factor_ppm, float) * 1e-6) * force \
            + np.asarray(section.bias_ug, float) * UG                       # m/s^2 per axis
        self.noise = section.noise_ug_rt_hz * UG                             # m/s^2/sqrt(Hz)
        self.counter_start = np.asarray(section.counter_start, float)
        self.rng = rng
        self._normals = Normals(rng)
        self._t_first: float | None = None
        self._t_prev: float | None = None
        self._walk = np.zeros(4)

    @property
    def started(self) -> bool:
        """Sampled once (the first instant and dV are set): sample_few() may be used."""
        return self._t_first is not None and (self.truth is None or self._dv_first is not None)

    def sample(self, t: np.ndarray) -> np.ndarray:
        """(n, 4) uint16 dV counters at sample instants t (increasing, continuing the last call)."""
        t = np.asarray(t, float)
        if 0 < len(t) <= FEW_SAMPLES and self.started:
            return np.array(self.sample_few(t), np.uint16)
        if self._t_first is None:
            self._t_first = self._t_prev = float(t[0])
        if len(t) <= FEW_SAMPLES:
            walk = np.array(self._walk_few(t.tolist()))
        else:
            dt = np.diff(np.concatenate([[self._t_prev], t]))[:, None]
            walk = np.asarray(self._walk, float) + np.cumsum(self.noise * np.sqrt(dt) * self._normals.take(4 * len(t))
                                                             .reshape(-1, 4), axis=0)
            self._walk, self._t_prev = walk[-1], float(t[-1])
        if self.truth is None:
            dv = self.sensed * (t - self._t_first)[:, None] + walk
        else:
            body = self.truth.dv_imu(t)
            if self._dv_first is None:
                self._dv_first = body[0].copy()
            dv = self.scale * ((body - self._dv_first) @ ACCEL_AXES.T) + self.bias * (t - self._t_first)[:, None] + walk
        return np.mod(np.floor(self.counter_start + dv / ACCEL_LSB_M_S), 65536).astype(np.uint16)

    def _walk_few(self, t: list[float]) -> list[list[float]]:
        """The velocity random walk at a few samples in plain floats (the closed loop's ~2 per
        cycle): the numpy branch's operations in the same order, bit-identical."""
        draws, noise = self._normals.take_list(4 * len(t)), float(self.noise)
        walk0, cum, rows, t_prev = np.asarray(self._walk, float).tolist(), [0.0] * 4, [], self._t_prev
        for i, ti in enumerate(t):
            root = math.sqrt(ti - t_prev)
            for a in range(4):
                x = noise * root * draws[4 * i + a]
                cum[a] = x if i == 0 else cum[a] + x
            rows.append([w + c for w, c in zip(walk0, cum)])
            t_prev = ti
        self._walk, self._t_prev = rows[-1], float(t[-1])
        return rows

    def sample_few(self, t: np.ndarray) -> list[list[int]]:
        """sample() of a few instants after the first call, in plain floats around the axis
        projection (numpy's matmul, as sample()): its operations in the same order, the same counts."""
        met = t.tolist()
        walk = self._walk_few(met)
        t_first = self._t_first
        if self.truth is None:
            sensed = self.sensed.tolist()
            dv = [[f * (x - t_first) + w for f, w in zip(sensed, row)] for x, row in zip(met, walk)]
        else:
            proj = ((self.truth.dv_imu(t) - self._dv_first) @ ACCEL_AXES.T).tolist()
            scale, bias = self.scale.tolist(), self.bias.tolist()
            dv = [[s * p + b * (x - t_first) + w for s, p, b, w in zip(scale, prow, bias, row)]
                  for x, prow, row in zip(met, proj, walk)]
        start = self.counter_start.tolist()
        return [[math.floor(c + v / ACCEL_LSB_M_S) % 65536 for c, v in zip(start, row)] for row in dv]
