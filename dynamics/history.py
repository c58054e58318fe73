"""Truth at arbitrary instants of the recent past: what the IMU emulator samples, as numpy arrays.

Kept per cycle end: q, w, th, v (rigid_body's layout) and c = integral of w x (w x r_imu). Between two cycle ends the body rate is
linear (the torques are held over a cycle, so w' is constant to first order), th and c are cubic
Hermite in their values and derivatives at both ends (continuous, exact at the ends), and
q(t) = q_k exp(th(t) - th_k) (coning within one cycle neglected: |w x w'| dt^3 / 12). The CoM's
specific force is piecewise constant in body axes between valve transitions, so its integral is
exact; the IMU at r adds w' x r + w x (w x r), whose integral is (w(t) - w(t0)) x r + c(t).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from dynamics.rigid_body import TH, V, W

C = 13         # a history row: the state's q, w, th, v, then c


@dataclass
class SampledTruth:
    met: np.ndarray
    q_bi: np.ndarray           # (n, 4) scalar last, w >= 0
    omega_b: np.ndarray        # (n, 3) rad/s
    body_angle_b: np.ndarray   # (n, 3) rad, integral of omega_b since the start
    accel_imu_b: np.ndarray    # (n, 3) m/s^2, non-gravitational specific force at the IMU
    dv_imu_b: np.ndarray       # (n, 3) m/s, its integral in body axes since the start (what a
                               #   strapdown accelerometer accumulates)
    dv_inertial: np.ndarray    # (n, 3) m/s, the CoM's velocity change from thrust (linear between cycle ends)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a x b (np.cross costs ten times more on these small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0], out[..., 1], out[..., 2] = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return out


def _times_exp(q: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """q (x) exp(rotvec / 2), scalar last, row-wise (scipy's Rotation costs more than the arithmetic)."""
    angle = np.sqrt(np.sum(rotvec * rotvec, axis=1))
    small = angle < 1e-6
    k = np.where(small, 0.5 - angle * angle / 48.0, np.sin(0.5 * angle) / np.where(small, 1.0, angle))
    e, es = rotvec * k[:, None], np.cos(0.5 * angle)
    qv, qs = q[:, :3], q[:, 3]
    vec = qs[:, None] * e + es[:, None] * qv + _cross(qv, e)
    return np.column_stack([vec, qs * es - np.sum(qv * e, axis=1)])


def _hermite(s: np.ndarray, dt: np.ndarray, y0, y1, d0, d1) -> np.ndarray:
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1)[:, None] * y0 + ((s3 - 2 * s2 + s) * dt)[:, None] * d0
            + (3 * s2 - 2 * s3)[:, None] * y1 + ((s3 - s2) * dt)[:, None] * d1)


class TruthHistory:
    def __init__(self, t0: float, row0: tuple, imu_position_m, history_s: float, cycle_s: float) -> None:
        self.r = np.array(imu_position_m, float)
        self._r3 = tuple(self.r.tolist())
        self.omega0 = np.array(row0[W:W + 3], float)
        self.keep = max(2, int(round(history_s / cycle_s)) + 1)
        self.t: list[float] = [t0]
        self.rows: list[tuple] = [row0]
        self.forces: list[tuple[float, tuple, tuple]] = [(t0, (0.0,) * 3, (0.0,) * 3)]  # t, a_B, its integral at t
        self._force_arrays: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None   # _cm's, until forces change

    def add(self, t: float, row: tuple) -> None:
        self.t.append(t)
        self.rows.append(row)
        if len(self.t) > 2 * self.keep:                  # amortised pruning
            del self.t[:-self.keep], self.rows[:-self.keep]

    def force_change(self, t: float, accel_b: tuple) -> None:
        t_prev, a_prev, v_prev = self.forces[-1]
        if accel_b == a_prev:
            return
        self.forces.append((t, accel_b, tuple(v + a * (t - t_prev) for v, a in zip(v_prev, a_prev))))
        while len(self.forces) > 2 and self.forces[1][0] <= self.t[0]:
            del self.forces[0]               # governs only times before the kept history
        self._force_arrays = None

    def state(self) -> tuple:
        return self.omega0.copy(), list(self.t), list(self.rows), list(self.forces)

    def restore(self, saved: tuple) -> None:
        omega0, t, rows, forces = saved
        self.omega0, self.t, self.rows, self.forces = omega0.copy(), list(t), list(rows), list(forces)
        self._force_arrays = None

    def _window(self, t_min: float, t_max: float) -> tuple[int, int]:
        """The rows [lo, hi) the samples in [t_min, t_max] interpolate between."""
        if t_min < self.t[0] or t_max > self.t[-1]:
            raise ValueError(f"sample times must lie in [{self.t[0]}, {self.t[-1]}] (history and integrated span)")
        if len(self.t) < 2:
            raise ValueError("no cycle integrated yet")
        lo = min(max(0, bisect.bisect_right(self.t, t_min) - 1), len(self.t) - 2)
        return lo, max(lo + 2, bisect.bisect_left(self.t, t_max) + 1)

    def sample(self, met) -> SampledTruth:
        t = np.atleast_1d(np.asarray(met, float))
        if len(t):
            lo, hi = self._window(float(t.min()), float(t.max()))
        else:
            lo, hi = self._window(self.t[0], self.t[0]) if len(self.t) < 2 else (0, 2)
        times, rows = np.array(self.t[lo:hi]), np.array(self.rows[lo:hi])
        k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
        dt = times[k + 1] - times[k]
        s = (t - times[k]) / dt
        r0, r1 = rows[k], rows[k + 1]
        w0, w1 = r0[:, W:W + 3], r1[:, W:W + 3]
        omega = w0 + s[:, None] * (w1 - w0)
        th = _hermite(s, dt, r0[:, TH:TH + 3], r1[:, TH:TH + 3], w0, w1)
        g0, g1 = _cross(w0, _cross(w0, self.r)), _cross(w1, _cross(w1, self.r))
        c = _hermite(s, dt, r0[:, C:C + 3], r1[:, C:C + 3], g0, g1)
        q = _times_exp(r0[:, :4], th - r0[:, TH:TH + 3])
        wdot = (w1 - w0) / dt[:, None]
        a_cm, v_cm = self._cm(t)
        accel = a_cm + _cross(wdot, self.r) + _cross(omega, _cross(omega, self.r))
        dv = v_cm + _cross(omega - self.omega0, self.r) + c
        dv_i = r0[:, V:V + 3] + s[:, None] * (r1[:, V:V + 3] - r0[:, V:V + 3])
        return SampledTruth(t, np.where(q[:, 3:] < 0, -q, q), omega, th, accel, dv, dv_i)

    def _cm(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """CoM specific force (body) and its exact integral at t: piecewise constant / linear."""
        if self._force_arrays is None:
            self._force_arrays = (np.array([f[0] for f in self.forces]),
                                  np.array([f[1] for f in self.forces], float).reshape(-1, 3),
                                  np.array([f[2] for f in self.forces], float).reshape(-1, 3))
        tb, a, v = self._force_arrays
        j = np.clip(np.searchsorted(tb, t, side="right") - 1, 0, len(tb) - 1)
        return a[j], v[j] + a[j] * (t - tb[j])[:, None]

    # --- the few instants of one control cycle, in plain floats -----------------------------------
    # The closed loop samples ~2 instants per 50 Hz cycle for the S-SIRU; sample()'s ~40 numpy calls
    # on 2-row arrays cost ~100x the arithmetic. kinematics() does sample()'s operations for omega,
    # body angle, dv (and accel) one instant at a time in the same order on the same IEEE doubles,
    # so its results are bit-identical (tests/test_closed_loop_golden.py); q is left to sample().
    def kinematics(self, met: list[float], accel: bool = False) -> list[tuple]:
        """Per instant: (omega_b, body_angle_b, dv_imu_b, accel_imu_b or None) as float tuples."""
        if not met:
            return []
        lo, hi = self._window(min(met), max(met))
        r, omega0 = self._r3, tuple(self.omega0.tolist())
        return [self._kinematics_at(t, min(max(bisect.bisect_right(self.t, t) - 1, lo), hi - 2), r, omega0, accel)
                for t in met]

    def _kinematics_at(self, t: float, k: int, r: tuple, omega0: tuple, with_accel: bool) -> tuple:
        t0, r0, r1 = self.t[k], self.rows[k], self.rows[k + 1]
        dt = self.t[k + 1] - t0
        s = (t - t0) / dt
        s2, s3 = s * s, s * s * s
        h = (2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * dt, 3 * s2 - 2 * s3, (s3 - s2) * dt)
        w0, w1 = r0[W:W + 3], r1[W:W + 3]
        omega = (w0[0] + s * (w1[0] - w0[0]), w0[1] + s * (w1[1] - w0[1]), w0[2] + s * (w1[2] - w0[2]))
        th = _hermite3(h, r0[TH:TH + 3], r1[TH:TH + 3], w0, w1)
        c = _hermite3(h, r0[C:C + 3], r1[C:C + 3], _cross3(w0, _cross3(w0, r)), _cross3(w1, _cross3(w1, r)))
        a_cm, v_cm = self._cm_at(t)
        rel = _cross3((omega[0] - omega0[0], omega[1] - omega0[1], omega[2] - omega0[2]), r)
        dv = (v_cm[0] + rel[0] + c[0], v_cm[1] + rel[1] + c[1], v_cm[2] + rel[2] + c[2])
        acc = None
        if with_accel:
            wdot = ((w1[0] - w0[0]) / dt, (w1[1] - w0[1]) / dt, (w1[2] - w0[2]) / dt)
            acc = tuple(a + x + y for a, x, y in zip(a_cm, _cross3(wdot, r), _cross3(omega, _cross3(omega, r))))
        return omega, th, dv, acc

    def attitudes(self, met: list[float]) -> list[tuple[float, float, float, float]]:
        """sample()'s q_bi at a few instants in plain floats (its operations in the same order;
        math.sin/cos/sqrt are numpy's here, checked by tests/test_closed_loop_golden.py)."""
        if not met:
            return []
        lo, hi = self._window(min(met), max(met))
        return [self._attitude_at(t, min(max(bisect.bisect_right(self.t, t) - 1, lo), hi - 2)) for t in met]

    def _attitude_at(self, t: float, k: int) -> tuple[float, float, float, float]:
        t0, t1, r0, r1 = self.t[k], self.t[k + 1], self.rows[k], self.rows[k + 1]
        dt = t1 - t0
        s = (t - t0) / dt
        s2, s3 = s * s, s * s * s
        h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * dt, 3 * s2 - 2 * s3, (s3 - s2) * dt
        th = [h00 * y0 + h10 * d0 + h01 * y1 + h11 * d1
              for y0, y1, d0, d1 in zip(r0[TH:TH + 3], r1[TH:TH + 3], r0[W:W + 3], r1[W:W + 3])]
        x, y, z = (a - b for a, b in zip(th, r0[TH:TH + 3]))        # _times_exp, one row
        angle = math.sqrt(x * x + y * y + z * z)
        k_ = 0.5 - angle * angle / 48.0 if angle < 1e-6 else math.sin(0.5 * angle) / angle
        e, es = (x * k_, y * k_, z * k_), math.cos(0.5 * angle)
        qv, qs = r0[:3], r0[3]
        cr = _cross3(qv, e)
        scalar = qs * es - (qv[0] * e[0] + qv[1] * e[1] + qv[2] * e[2])
        q = (*(qs * a + es * b + c for a, b, c in zip(e, qv, cr)), scalar)
        return tuple(-v for v in q) if q[3] < 0 else q

    def _cm_at(self, t: float) -> tuple[tuple, tuple]:
        tb = [f[0] for f in self.forces] if len(self.forces) > 1 else None
        j = 0 if tb is None else min(max(bisect.bisect_right(tb, t) - 1, 0), len(tb) - 1)
        t_b, a, v = self.forces[j]           # float tuples (Dynamics gives floats)
        d = t - t_b
        return a, (v[0] + a[0] * d, v[1] + a[1] * d, v[2] + a[2] * d)



def _hermite3(h: tuple, y0, y1, d0, d1) -> tuple[float, float, float]:
    """_hermite of one instant (h: its four basis weights, dt in the derivative ones), 3 components."""
    h00, h10, h01, h11 = h
    return (h00 * y0[0] + h10 * d0[0] + h01 * y1[0] + h11 * d1[0],
            h00 * y0[1] + h10 * d0[1] + h01 * y1[1] + h11 * d1[1],
            h00 * y0[2] + h10 * d0[2] + h01 * y1[2] + h11 * d1[2])


def _cross3(a, b) -> tuple[float, float, float]:
    """a x b of two 3-sequences of floats, as _cross does it."""
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]
