"""Four HRG error models: what the S-SIRU's angle counters read at given sample instants.

Sensed angle of gyro i (rad), with a'_i its true (misaligned) input axis:
  (1 + sf_i) int a'_i.w dt + asf_i int |a'_i.w| dt + int b_i dt + ARW walk,
b_i = bias + bias random walk. The counter is floor(counter_start + angle / LSB) of the exact
accumulated angle, so the quantisation error never accumulates.

Failures apply for met in [met, end_met) (end_met = inf: permanent). "dead": the counter freezes
at its last pre-failure value and the valid bit is false; "stuck": frozen too but reported valid;
"noisy": the ARW is multiplied by noise_factor. When a dead/stuck failure ends, the HRG has kept
integrating all along (a readout dropout), so the counter jumps back to the true accumulated angle
and the valid bit is true again; noise added while "noisy" stays in the accumulated angle.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from icd.geometry import GYRO_AXES, GYRO_NAMES, gyro_error_axes
from icd.messages import GYRO_LSB_RAD

from devices.motion import Motion
from devices.normals import Normals

ARCSEC = np.pi / (180.0 * 3600.0)
DEG_H = np.pi / 180.0 / 3600.0          # deg/h -> rad/s
FEW_SAMPLES = 8                         # up to this many samples per call, the noise in plain floats


def misaligned_axes(misalignment_arcsec, axes: np.ndarray = GYRO_AXES) -> np.ndarray:
    """True input axes: nominal axes tilted by du along u and dv along v (rigid tilt, unit length)."""
    u, v = gyro_error_axes(axes)
    duv = np.asarray(misalignment_arcsec, float).reshape(len(axes), 2) * ARCSEC
    tilted = axes + duv[:, :1] * u + duv[:, 1:] * v
    return tilted / np.linalg.norm(tilted, axis=1, keepdims=True)


@dataclass(frozen=True)
class GyroFailureSpec:
    gyro: int          # 0..3
    met: float         # failure instant
    mode: str          # "dead" | "stuck" | "noisy"
    noise_factor: float = 100.0
    end_met: float = math.inf   # the failure ends here (applies for met <= t < end_met)

    def active(self, t: np.ndarray) -> np.ndarray:
        return (t >= self.met) & (t < self.end_met)


@dataclass
class GyroSamples:
    counts: np.ndarray      # (n, 4) uint16 counter values
    valid: np.ndarray       # (n, 4) bool: the valid bit the S-SIRU reports
    bias_deg_h: np.ndarray  # (n, 4) true bias (constant + random walk) at the samples


class GyroModel:
    def __init__(self, section, motion: Motion, rngs: list[np.random.Generator], start_met: float) -> None:
        self.motion = motion
        self.axes = misaligned_axes(section.misalignment_arcsec)
        self.sf = np.asarray(section.scale_factor_ppm, float) * 1e-6
        self.asf = np.asarray(section.asym_scale_factor_ppm, float) * 1e-6
        self.arw = np.radians(section.arw_deg_rt_h) / 60.0                 # rad/sqrt(s)
        self.brw = section.brw_deg_h_rt_h * DEG_H / 60.0                   # rad/s/sqrt(s)
        self.counter_start = np.asarray(section.counter_start, float)
        self.failures = [GyroFailureSpec(GYRO_NAMES.index(f.gyro), start_met + f.at_s, f.mode, f.noise_factor,
                                         math.inf if f.until_s is None else start_met + f.until_s)
                         for f in section.failures]
        self.rngs = rngs
        self._normals = [Normals(g) for g in rngs]
        self._bias = np.asarray(section.bias_deg_h, float) * DEG_H       # rad/s, walks
        self._t_prev: float | None = None
        self._noise_angle = np.zeros(4)     # integral of bias + ARW walk since the first sample
        self._ref: np.ndarray | None = None  # deterministic angle at the first sample
        # per failure: the last count before it (what a dead/stuck gyro reads while failed)
        self._frozen = [float(self.counter_start[f.gyro]) for f in self.failures]

    def output_scale(self, body_rate: np.ndarray) -> np.ndarray:
        """(4,) each gyro's scale at a body rate, 1 + sf + asf sign(a'.w): what the sensed angle
        (bias included, once calibrated) is divided by."""
        return 1.0 + self.sf + self.asf * np.sign(self.axes @ np.asarray(body_rate, float))

    def _deterministic(self, t: np.ndarray) -> np.ndarray:
        signed = self.motion.axis_angle(t, self.axes)
        absolute = self.motion.axis_angle(t, self.axes, absolute=True)
        return (1.0 + self.sf) * signed + self.asf * absolute

    def _arw_factor(self, t: np.ndarray) -> np.ndarray:
        factor = np.ones((len(t), 4))
        for f in self.failures:
            if f.mode == "noisy":
                factor[f.active(t), f.gyro] *= f.noise_factor
        return factor

    def _noise(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bias (n,4) rad/s and accumulated bias + ARW angle (n,4) rad at the samples."""
        if len(t) <= FEW_SAMPLES:
            bias, angle = self._noise_few(t.tolist())
            return np.array(bias), np.array(angle)
        t_prev = t[0] if self._t_prev is None else self._t_prev
        dt = np.diff(np.concatenate([[t_prev], t]))[:, None]
        draws = np.column_stack([g.take(2 * len(t)).reshape(-1, 2) for g in self._normals]).reshape(len(t), 4, 2)
        bias0 = np.asarray(self._bias, float)
        bias = bias0 + np.cumsum(self.brw * np.sqrt(dt) * draws[:, :, 1], axis=0)
        prev_bias = np.vstack([bias0, bias[:-1]])
        step = 0.5 * (bias + prev_bias) * dt + self.arw * self._arw_factor(t) * np.sqrt(dt) * draws[:, :, 0]
        angle = np.asarray(self._noise_angle, float) + np.cumsum(step, axis=0)
        self._bias, self._noise_angle, self._t_prev = bias[-1], angle[-1], float(t[-1])
        return bias, angle

    def _noise_few(self, t: list[float]) -> tuple[list[list[float]], list[list[float]]]:
        """_noise() of a few samples in plain floats: its operations in the same order (cumulative
        sums from the first step, then added to the carried state), so bit-identical."""
        n = len(t)
        draws = [g.take_list(2 * n) for g in self._normals]          # per gyro: (ARW, bias walk) per sample
        factor = self._arw_factor_list(t)
        bias0, angle0 = np.asarray(self._bias, float).tolist(), np.asarray(self._noise_angle, float).tolist()
        brw, arw = float(self.brw), float(self.arw)
        t_prev = t[0] if self._t_prev is None else self._t_prev
        bias_rows, angle_rows = [], []
        walk, turned, prev = [0.0] * 4, [0.0] * 4, bias0
        for i, ti in enumerate(t):
            dt = ti - t_prev
            root = math.sqrt(dt)
            bias, angle = [], []
            for g in range(4):
                x = brw * root * draws[g][2 * i + 1]
                walk[g] = x if i == 0 else walk[g] + x
                b = bias0[g] + walk[g]
                step = 0.5 * (b + prev[g]) * dt + arw * factor[i][g] * root * draws[g][2 * i]
                turned[g] = step if i == 0 else turned[g] + step
                bias.append(b)
                angle.append(angle0[g] + turned[g])
            bias_rows.append(bias)
            angle_rows.append(angle)
            t_prev, prev = ti, bias
        self._bias, self._noise_angle, self._t_prev = bias_rows[-1], angle_rows[-1], float(t[-1])
        return bias_rows, angle_rows

    def _arw_factor_list(self, t: list[float]) -> list[list[float]]:
        factor = [[1.0] * 4 for _ in t]
        for f in self.failures:
            if f.mode == "noisy":
                for i, ti in enumerate(t):
                    if f.met <= ti < f.end_met:
                        factor[i][f.gyro] *= f.noise_factor
        return factor

    @property
    def started(self) -> bool:
        """Sampled once (the reference angle is set): sample_few() may be used."""
        return self._ref is not None

    def sample(self, t: np.ndarray) -> GyroSamples:
        """Counters at sample instants t (increasing, continuing the previous call's)."""
        t = np.asarray(t, float)
        if 0 < len(t) <= FEW_SAMPLES and self.started:
            counts, valid, bias = self.sample_few(t)
            return GyroSamples(np.array(counts, np.uint16), np.array(valid, bool), np.array(bias))
        det = self._deterministic(t)
        if self._ref is None:
            self._ref = det[0].copy()
        bias, noise = self._noise(t)
        counts = np.floor(self.counter_start + (det - self._ref + noise) / GYRO_LSB_RAD)
        valid = np.ones((len(t), 4), bool)
        for k in sorted(range(len(self.failures)), key=lambda k: self.failures[k].met):
            f = self.failures[k]
            if f.mode == "noisy":
                continue
            before = np.flatnonzero(t < f.met)
            if before.size:
                self._frozen[k] = counts[before[-1], f.gyro]
            failed = f.active(t)
            counts[failed, f.gyro] = self._frozen[k]
            if f.mode == "dead":
                valid[failed, f.gyro] = False
        return GyroSamples(np.mod(counts, 65536).astype(np.uint16), valid, bias / DEG_H)

    def sample_few(self, t: np.ndarray) -> tuple[list[list[int]], list[list[bool]], list[list[float]]]:
        """sample() of a few instants (the closed loop's ~2 per 50 Hz cycle, after the first call)
        in plain floats around the motion's axis projections: its operations in the same order,
        so the same counts, valid bits and biases (deg/h), as lists."""
        signed = self.motion.axis_angle(t, self.axes).tolist()
        absolute = self.motion.axis_angle(t, self.axes, absolute=True).tolist()
        bias, noise = self._noise_few(t.tolist())
        ref, scale, asym = self._ref.tolist(), (1.0 + self.sf).tolist(), self.asf.tolist()
        start = self.counter_start.tolist()
        counts = [[float(math.floor(c + (a * x + b * y - r + z) / GYRO_LSB_RAD))
                   for c, a, x, b, y, r, z in zip(start, scale, sx, asym, ax, ref, nz)]
                  for sx, ax, nz in zip(signed, absolute, noise)]
        met = t.tolist()
        valid = [[True] * 4 for _ in met]
        for k in sorted(range(len(self.failures)), key=lambda k: self.failures[k].met):
            f = self.failures[k]
            if f.mode == "noisy":
                continue
            before = [i for i, x in enumerate(met) if x < f.met]
            if before:
                self._frozen[k] = counts[before[-1]][f.gyro]
            for i, x in enumerate(met):
                if f.met <= x < f.end_met:
                    counts[i][f.gyro] = self._frozen[k]
                    if f.mode == "dead":
                        valid[i][f.gyro] = False
        return ([[int(c) % 65536 for c in row] for row in counts], valid,
                [[b / DEG_H for b in row] for row in bias])
