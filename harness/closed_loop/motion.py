"""The dynamics seen through devices.motion.Motion's interface, so that the S-SIRU, the trackers
and the Sun sensor read the closed loop's truth exactly as they read scripted motion.

Before start_met (the S-SIRU's pre-roll) the initial rate is extended backwards, as Motion does.
A few microseconds past the last integrated cycle (a pull's jitter past the cycle's end) the
truth is extrapolated with the last rate: the next cycle's command changes it by w' t^2 / 2,
~1e-15 rad there. |a.w| is integrated per cycle with the sign of a.dtheta over the cycle (exact
unless a.w changes sign within 20 ms).
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from dynamics import Dynamics, SampledTruth
from dynamics.rigid_body import TH, W

EXTRAPOLATE_S = 0.005
FEW_INSTANTS = 12       # up to this many instants (the S-SIRU's ~2 per cycle, the 10 Hz truth points), plain floats


@dataclass
class _Kinematics:
    """What the S-SIRU reads (no attitude): SampledTruth's omega_b, body_angle_b, dv_imu_b."""
    omega_b: np.ndarray
    body_angle_b: np.ndarray
    dv_imu_b: np.ndarray
    projections: dict = field(default_factory=dict)     # axes bytes -> body_angle_b @ axes.T


class DynamicsMotion:
    def __init__(self, dyn: Dynamics, start_met: float) -> None:
        self.dyn, self.start = dyn, float(start_met)
        first = dyn.sample([self.start]) if dyn.k else None
        self.q0 = np.array(dyn.y[:4], float) if first is None else first.q_bi[0]
        self.w0 = np.array(dyn.y[W:W + 3], float)
        self._cache: tuple[bytes, SampledTruth | _Kinematics] | None = None   # the last instants asked
        self._abs: dict[bytes, list] = {}       # axes -> [cycles folded, |a.theta| at that cycle end]

    # --- the truth at instants t -------------------------------------------------------------
    def _sample(self, t: np.ndarray) -> SampledTruth:
        key = t.tobytes()
        if self._cache is not None and self._cache[0] == key and isinstance(self._cache[1], SampledTruth):
            return self._cache[1]
        end = self.dyn.met
        if len(t) and t.max() > end + EXTRAPOLATE_S:
            raise ValueError(f"truth asked at MET {t.max():.6f}, beyond the dynamics' {end:.6f}")
        inside = np.clip(t, self.start, end)
        s = self.dyn.sample(inside) if self.dyn.k else self._initial(inside)
        dt = (t - inside)[:, None]               # < 0 in the pre-roll, > 0 just past the end
        if np.any(dt):
            s = SampledTruth(t, s.q_bi, s.omega_b, s.body_angle_b + s.omega_b * dt, s.accel_imu_b,
                             s.dv_imu_b + s.accel_imu_b * dt, s.dv_inertial)
            off = dt[:, 0] != 0
            s.q_bi[off] = (Rotation.from_quat(s.q_bi[off]) * Rotation.from_rotvec(s.omega_b[off] * dt[off])).as_quat()
        self._cache = (key, s)
        return s

    def _kinematics(self, t: np.ndarray) -> SampledTruth | _Kinematics:
        """_sample()'s omega, body angle and dv. For the S-SIRU's ~2 instants per control cycle
        in plain floats (TruthHistory.kinematics: the same operations, bit-identical), for more
        instants or before the first cycle _sample() itself."""
        key = t.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        if len(t) > FEW_INSTANTS or not self.dyn.k or not len(t):
            return self._sample(t)
        met, end, start = t.tolist(), self.dyn.met, self.start
        if max(met) > end + EXTRAPOLATE_S:
            raise ValueError(f"truth asked at MET {max(met):.6f}, beyond the dynamics' {end:.6f}")
        inside = [min(max(x, start), end) for x in met]
        dt = [x - y for x, y in zip(met, inside)]      # < 0 in the pre-roll, > 0 just past the end
        off = any(dt)
        rows = self.dyn.history.kinematics(inside, accel=off)
        omega, theta, dv = [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows]
        if off:                     # as _sample(): every row, dt = 0 ones too
            theta = [tuple(a + w * d for a, w in zip(th, om)) for th, om, d in zip(theta, omega, dt)]
            dv = [tuple(v + a * d for v, a in zip(x, r[3])) for x, r, d in zip(dv, rows, dt)]
        out = _Kinematics(np.array(omega), np.array(theta), np.array(dv))
        self._cache = (key, out)
        return out

    def _initial(self, t: np.ndarray) -> SampledTruth:
        """Before the first cycle: the initial state at every instant (t is clipped to the start)."""
        n, zeros = len(t), np.zeros((len(t), 3))
        return SampledTruth(t, np.tile(self.q0, (n, 1)), np.tile(self.w0, (n, 1)), zeros, zeros.copy(), zeros.copy(),
                            zeros.copy())

    def body_rate(self, t) -> np.ndarray:
        return self._kinematics(np.atleast_1d(np.asarray(t, float))).omega_b

    def body_angle(self, t) -> np.ndarray:
        return self._kinematics(np.atleast_1d(np.asarray(t, float))).body_angle_b

    def attitude(self, t) -> Rotation:
        t = np.atleast_1d(np.asarray(t, float))
        if 0 < len(t) <= FEW_INSTANTS and self.dyn.k and self.start <= t.min() and t.max() <= self.dyn.met:
            # a tracker epoch (10 Hz): the plain-float q of _sample() (bit-identical), no extrapolation
            self._cache = None          # as _sample() would have replaced it
            return Rotation.from_quat(np.array(self.dyn.history.attitudes(t.tolist())))
        return Rotation.from_quat(self._sample(t).q_bi)

    def dv_imu(self, t) -> np.ndarray:
        return self._kinematics(np.atleast_1d(np.asarray(t, float))).dv_imu_b

    def axis_angle(self, t, axes: np.ndarray, absolute: bool = False) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, float))
        axes = np.asarray(axes, float)
        truth = self._kinematics(t)
        key = axes.tobytes()
        signed = truth.projections.get(key) if isinstance(truth, _Kinematics) else None
        if signed is None:
            signed = truth.body_angle_b @ axes.T
            if isinstance(truth, _Kinematics):      # the S-SIRU asks twice (signed, then |.|): once per cycle
                truth.projections[key] = signed
        return self._absolute(t, axes, signed) if absolute else signed

    # The S-SIRU asks for ~2 instants per control cycle: _absolute and _fold work in plain floats,
    # except the projections on the axes, which stay numpy matmuls of the same shapes as before
    # (BLAS rounds a one-row product and a several-row one differently: same calls, same bits).
    def _absolute(self, t: np.ndarray, axes: np.ndarray, signed: np.ndarray) -> np.ndarray:
        """The integral of |a.w| at t: folded up to the cycle end before t, plus the signed angle
        since then with the sign of a.dtheta over that cycle (of a.w past the last cycle)."""
        met, at = t.tolist(), axes.T
        ends, theta, folded = self._fold(axes, min(met))
        last = len(ends) - 1
        k = [min(max(bisect.bisect_right(ends, x) - 1, 0), last) for x in met]      # the cycle t is in
        nxt = [min(i + 1, last) for i in k]
        step = (np.array([[b - a for a, b in zip(theta[i], theta[j])] for i, j in zip(k, nxt)]) @ at).tolist()
        if any(i == j for i, j in zip(k, nxt)):
            rate = (self.body_rate(t) @ at).tolist()
            step = [r if i == j else d for d, r, i, j in zip(step, rate, k, nxt)]
        base = (np.array([theta[i] for i in k]) @ at).tolist()
        out = np.array([[f + _sign(d) * (x - b) for f, d, x, b in zip(folded[i], di, xi, bi)]
                        for i, di, xi, bi in zip(k, step, signed.tolist(), base)])
        if min(met) < self.start:
            pre = t < self.start
            out[pre] = np.abs(self.w0 @ axes.T) * (t[pre] - self.start)[:, None]
        return out

    def _fold(self, axes: np.ndarray, t_min: float) -> tuple[list[float], list[tuple], list[list[float]]]:
        """The recent cycle ends (from the one before t_min and the last one folded), the body angles
        there, and the integral of |a.w| up to each (carried from call to call)."""
        h = self.dyn.history
        key = axes.tobytes()
        state = self._abs.setdefault(key, [h.t[0], [0.0] * axes.shape[0]])   # the run's start
        t_done, value = state
        lo = max(0, min(bisect.bisect_right(h.t, t_min) - 1, bisect.bisect_left(h.t, t_done)))
        ends = h.t[lo:]
        theta = [row[TH:TH + 3] for row in h.rows[lo:]]
        diffs = np.array([[b - a for a, b in zip(p, q)] for p, q in zip(theta, theta[1:])]).reshape(-1, 3)
        cum = [[0.0] * axes.shape[0]]
        for row in (diffs @ axes.T).tolist():
            cum.append([c + abs(x) for c, x in zip(cum[-1], row)] if len(cum) > 1 else [abs(x) for x in row])
        cj = cum[bisect.bisect_left(ends, t_done)]
        folded = [[v + c - d for v, c, d in zip(value, row, cj)] for row in cum]
        state[0], state[1] = ends[-1], folded[-1]
        return ends, theta, folded


def _sign(x: float) -> float:
    """np.sign of a float (+0.0 for either zero, NaN for NaN)."""
    return 1.0 if x > 0 else (-1.0 if x < 0 else (0.0 if x == 0 else x))
