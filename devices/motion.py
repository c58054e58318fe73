"""Truth motion: scripted body rates from start_met, attitude by exact integration.

Convention (icd/geometry.py): q_BI maps body to inertial, q(t + dt) = q(t) * exp(omega_B dt).
Segments hold constant rates. Without an acceleration limit the rate steps at each segment
boundary; with one (max_accel_rad_s2) it ramps linearly over a window centred on the boundary,
so every turn keeps its angle. The motion is then a chain of pieces, each with a rate
omega0 + alpha tau about a fixed axis (a ramp joins collinear rates; one through zero is split
there), so attitude and the integrals of a.omega and |a.omega| stay closed form. Before
start_met the first segment's rate is extended backwards; after the last segment the body is at
rest. An optional structural mode (devices.structural_mode) rides on the rigid motion: attitude
q_rigid * exp(eta), rate omega_rigid + eta', body angle theta_rigid + eta, first order in eta
(tens of arcsec: the neglected eta x omega terms stay below 0.5 arcsec and do not grow).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from devices.structural_mode import StructuralMode


def ramp_pieces(start: float, durations: np.ndarray, rates: np.ndarray, max_accel: float | None):
    """(piece starts (P,), rate at each start (P, 3), acceleration (P, 3), lengths (P - 1,)); the
    last piece is at rest. Unramped, the pieces are the segments, their lengths the durations as given."""
    bounds = start + np.concatenate([[0.0], np.cumsum(durations)])
    rates = np.vstack([rates, np.zeros(3)])
    if max_accel is None:
        return bounds, rates, np.zeros_like(rates), durations
    steps = np.diff(rates, axis=0)
    ramp = np.concatenate([[0.0], np.linalg.norm(steps, axis=1) / max_accel])   # ramp k ends segment k-1
    for k in range(len(durations)):
        if (ramp[k] + ramp[k + 1]) / 2 > durations[k]:
            raise ValueError(f"motion.segments[{k}]: {durations[k]:g} s is too short for its ramps at "
                             f"max_accel_deg_s2 (needs {(ramp[k] + ramp[k + 1]) / 2:g} s)")
        if np.linalg.norm(np.cross(rates[k], rates[k + 1])) > 1e-9 * np.linalg.norm(rates[k]) * np.linalg.norm(rates[k + 1]):
            raise ValueError(f"motion.segments[{k + 1}]: a ramp joins rates about one axis; add a hold "
                             f"(zero rate) between turns about different axes")
    starts, omega, alpha = [bounds[0]], [rates[0]], [np.zeros(3)]
    for k in range(1, len(rates)):
        if ramp[k] == 0.0:
            continue
        t0, t1, a = bounds[k] - ramp[k] / 2, bounds[k] + ramp[k] / 2, steps[k - 1] / ramp[k]
        cuts = [t0]
        if np.dot(rates[k - 1], rates[k]) < 0:                       # through zero: split there
            cuts.append(t0 + np.linalg.norm(rates[k - 1]) / max_accel)
        for c in cuts:
            starts.append(c), omega.append(rates[k - 1] + a * (c - t0)), alpha.append(a)
        starts.append(t1), omega.append(rates[k]), alpha.append(np.zeros(3))
    starts = np.array(starts)
    return starts, np.array(omega), np.array(alpha), np.diff(starts)


class Motion:
    def __init__(self, start_met: float, initial_attitude, durations, rates_rad_s,
                 mode: StructuralMode | None = None, max_accel_rad_s2: float | None = None) -> None:
        self.start_met = float(start_met)
        self.mode = mode
        rates = np.asarray(rates_rad_s, float).reshape(-1, 3)
        self._starts, self._rates, self._accel, lengths = ramp_pieces(self.start_met, np.asarray(durations, float), rates,
                                                         max_accel_rad_s2)
        self._ramped = max_accel_rad_s2 is not None
        lengths = lengths[:, None]
        self._turn = self._rates[:-1] * lengths + self._accel[:-1] * lengths ** 2 / 2   # body angle per piece
        self._angle0 = np.vstack([np.zeros(3), np.cumsum(self._turn, axis=0)])        # body angle at starts
        att = [Rotation.from_quat(initial_attitude)]
        for angle in self._turn:
            att.append(att[-1] * Rotation.from_rotvec(angle))
        self._att0 = Rotation.concatenate(att)
        # the mode's inputs: acceleration steps at piece starts, or rate steps at segment boundaries
        steps = np.diff(self._accel if self._ramped else self._rates, axis=0)
        self._mode_times, self._mode_steps = self._starts[1:], steps
        if mode is not None:                                  # eta at each piece start, for |a.omega|
            self._eta_starts = np.vstack([np.zeros((1, 3)), self._mode(self._starts[1:])])

    @classmethod
    def from_profile(cls, motion_section, start_met: float) -> "Motion":
        segs, m, accel = motion_section.segments, motion_section.structural_mode, motion_section.max_accel_deg_s2
        mode = None if m is None else StructuralMode(m.frequency_hz, m.damping_ratio, tuple(m.gain))
        return cls(start_met, motion_section.initial_attitude, [s.duration_s for s in segs],
                   np.radians([s.rate_deg_s for s in segs]), mode, None if accel is None else np.radians(accel))

    def _mode(self, t: np.ndarray, derivative: bool = False) -> np.ndarray:
        return self.mode.response(t, self._mode_times, self._mode_steps, not self._ramped, derivative)

    def _piece(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.clip(np.searchsorted(self._starts, t, side="right") - 1, 0, len(self._starts) - 1)
        return s, (t - self._starts[s])[:, None]

    def _angle_in(self, s: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Rigid body angle turned since the start of piece s."""
        angle = self._rates[s] * tau
        return angle + self._accel[s] * tau ** 2 / 2 if self._ramped else angle

    def body_rate(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, float))
        s, tau = self._piece(t)
        rate = self._rates[s] + self._accel[s] * tau if self._ramped else self._rates[s]
        return rate if self.mode is None else rate + self._mode(t, derivative=True)

    def body_angle(self, t) -> np.ndarray:
        """(n, 3) rad: integral of the body rate (body components) from start_met to t."""
        t = np.atleast_1d(np.asarray(t, float))
        s, tau = self._piece(t)
        angle = self._angle0[s] + self._angle_in(s, tau)
        return angle if self.mode is None else angle + self._mode(t)

    def axis_angle(self, t, axes: np.ndarray, absolute: bool = False) -> np.ndarray:
        """(n, m): integral of axes . omega (or of |axes . omega|) from start_met to t. Each piece
        turns about one axis without reversing, so |a.omega| keeps one sign over it."""
        t = np.atleast_1d(np.asarray(t, float))
        axes = np.asarray(axes, float)
        sign = np.sign((self._rates[:-1] + self._accel[:-1] * np.diff(self._starts)[:, None] / 2) @ axes.T)
        sign = np.vstack([sign, np.sign(self._rates[-1] @ axes.T)])   # (pieces, m); the last at rest
        turn = self._turn @ axes.T
        cum = np.vstack([np.zeros(len(axes)), np.cumsum(np.abs(turn) if absolute else turn, axis=0)])
        s, tau = self._piece(t)
        # before start_met the first piece runs backwards: its |.| integral is negative too
        inside = self._angle_in(s, tau) @ axes.T
        angle = cum[s] + (sign[s] * inside if absolute else inside)
        if self.mode is None:
            return angle
        eta = self._mode(t) @ axes.T
        if not absolute:
            return angle + eta
        # the mode's share of |a.omega| takes the rigid sign of each piece: exact while turning (the
        # mode's rate is a few % of the turn's); at rest (sign 0) the gyro's asymmetric scale factor
        # (ppm) would see |a.eta'| integrated, ~0.01 arcsec per hold, left out
        eta_at = self._eta_starts @ axes.T
        done = np.vstack([np.zeros((1, len(axes))), np.cumsum(sign[:-1] * np.diff(eta_at, axis=0), axis=0)])
        return angle + done[s] + sign[s] * (eta - eta_at[s])

    def attitude(self, t) -> Rotation:
        t = np.atleast_1d(np.asarray(t, float))
        s, tau = self._piece(t)
        rigid = self._att0[s] * Rotation.from_rotvec(self._angle_in(s, tau))
        return rigid if self.mode is None else rigid * Rotation.from_rotvec(self._mode(t))
