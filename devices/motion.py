"""Truth motion: piecewise-constant body rates from start_met, attitude by exact integration.

Convention (icd/geometry.py): q_BI maps body to inertial, q(t + dt) = q(t) * exp(omega_B dt).
Before start_met the first segment's rate is extended backwards; after the last segment the
body is at rest.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


class Motion:
    def __init__(self, start_met: float, initial_attitude, durations, rates_rad_s) -> None:
        self.start_met = float(start_met)
        rates = np.asarray(rates_rad_s, float).reshape(-1, 3)
        durations = np.asarray(durations, float)
        # segment s spans [starts[s], starts[s+1]); the last extra segment is "at rest" forever
        self._starts = self.start_met + np.concatenate([[0.0], np.cumsum(durations)])
        self._rates = np.vstack([rates, np.zeros(3)])
        seg_angles = rates * durations[:, None]
        self._angle0 = np.vstack([np.zeros(3), np.cumsum(seg_angles, axis=0)])   # body angle at starts
        att = [Rotation.from_quat(initial_attitude)]
        for angle in seg_angles:
            att.append(att[-1] * Rotation.from_rotvec(angle))
        self._att0 = Rotation.concatenate(att)

    @classmethod
    def from_profile(cls, motion_section, start_met: float) -> "Motion":
        segs = motion_section.segments
        return cls(start_met, motion_section.initial_attitude,
                   [s.duration_s for s in segs], np.radians([s.rate_deg_s for s in segs]))

    def _segment(self, t: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self._starts, t, side="right") - 1, 0, len(self._starts) - 1)

    def body_rate(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, float))
        return self._rates[self._segment(t)]

    def body_angle(self, t) -> np.ndarray:
        """(n, 3) rad: integral of the body rate (body components) from start_met to t."""
        t = np.atleast_1d(np.asarray(t, float))
        s = self._segment(t)
        return self._angle0[s] + self._rates[s] * (t - self._starts[s])[:, None]

    def axis_angle(self, t, axes: np.ndarray, absolute: bool = False) -> np.ndarray:
        """(n, m): integral of axes . omega (or of |axes . omega|) from start_met to t, exact."""
        t = np.atleast_1d(np.asarray(t, float))
        proj = self._rates @ np.asarray(axes, float).T          # (segments, m)
        if absolute:
            proj = np.abs(proj)
        seg_len = np.diff(self._starts)[:, None]
        cum = np.vstack([np.zeros(proj.shape[1]), np.cumsum(proj[:-1] * seg_len, axis=0)])
        s = self._segment(t)
        # before start_met the first segment runs backwards: its |.| integral is negative too
        return cum[s] + proj[s] * (t - self._starts[s])[:, None]

    def attitude(self, t) -> Rotation:
        t = np.atleast_1d(np.asarray(t, float))
        s = self._segment(t)
        return self._att0[s] * Rotation.from_rotvec(self._rates[s] * (t - self._starts[s])[:, None])
