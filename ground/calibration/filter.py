"""The alignment Kalman filter (after the paper's ref. 6, Pittelkau 2005): attitude error and the
calibration parameters, propagated on the gyros and updated on the star trackers and the gyros'
parity, iterated about a fixed reference.

Each iteration linearises about one reference: the parameters p_ref of the iteration before and the
attitude they give by integrating the gyro data from the first tracker measurement. The error state
x = (dtheta, dp), q_true = q_ref * exp(dtheta) (body axes), p_true = p_ref + dp, then obeys a linear
model with every Jacobian taken at that same reference: an EKF that re-linearised at each running
estimate would lend the combinations no maneuver observes information they do not have (its
well-known inconsistency) and diverge along them. Over a block the reference turns by phi(p_ref),
the truth by phi + G dp: dtheta' = R(phi)^T dtheta + G dp, the gyros' angle random walk (and bias
random walk on the bias states) as process noise. A tracker reports q_TI conj(q_BT), q_TI =
q_BI(epoch) q_BT exp(m) exp(noise), m its misalignment (AST1: 0, the fiducial), epoch = tag - offset:
log((q_ref q_BT exp(m_ref))^-1 q_rep q_BT) = C^T (dtheta - w doffset) + dm + noise. Once a second
the parity of the second's gyro data updates the parameters the attitude alone cannot see.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from icd.geometry import TRACKER_ALIGNMENTS
from icd.messages import GYRO_LSB_RAD
from scipy.spatial.transform import Rotation

from ground.calibration import model
from ground.calibration.model import ARCSEC, AST2, BIAS, DEG_H, N_PARAMS, OFFSET
from ground.telemetry import CalibrationData

N = 3 + N_PARAMS
TH = slice(0, 3)
RESIDUAL_SETTLE_S = 60.0     # residual statistics start this long after the first measurement
MAX_IMU_GAP_S = 0.05        # an IMU interval longer than this (5 messages) is a gap: no epoch inside


@dataclass(frozen=True)
class FilterSettings:
    """What the ground assumes of its sensors (the S-SIRU and A-STR specifications)."""
    arw_deg_rt_h: float = 0.0003
    brw_deg_h_rt_h: float = 0.0005
    tracker_cross_arcsec: float = 4.5
    tracker_about_arcsec: float = 41.0
    attitude_sigma0_arcsec: float = 300.0
    parity_period_s: float = 1.0
    estimate_offset: bool = True      # False: the tracker tags taken as the epochs (latency uncorrected)
    max_iterations: int = 6
    converged_sigma: float = 0.01      # stop when no parameter moved more than this many sigma


@dataclass
class FilterResult:
    p: np.ndarray            # (N_PARAMS,) estimate, filter units
    cov: np.ndarray          # (N_PARAMS, N_PARAMS) posterior covariance, filter units
    prior_cov: np.ndarray
    residual_rms_arcsec: dict[str, np.ndarray]    # per tracker, per tracker axis (last iteration)
    measurements: dict[str, int]
    parity_updates: int
    iterations: int


@dataclass
class _Epochs:
    """The tracker measurements grouped by time tag (the trackers are synchronised)."""
    tag: np.ndarray                          # (E,)
    rows: list[list[tuple[str, np.ndarray]]]


class _Cumulative:
    """Per-gyro running sums of the increments and time steps split by sign, at any time on the
    tag axis (linear within a sample interval): a block's sums are two look-ups."""

    def __init__(self, t: np.ndarray, angle: np.ndarray) -> None:
        m, dt = np.diff(angle, axis=0), np.diff(t)[:, None]
        pos = m > 0
        parts = np.stack([np.where(pos, m, 0.0), np.where(pos, 0.0, m), np.where(pos, dt, 0.0), np.where(pos, 0.0, dt)])
        self.t = t
        self.sums = np.concatenate([np.zeros((4, 1, 4)), np.cumsum(parts, axis=1)], axis=1)   # (4, k, 4)

    def at(self, time: np.ndarray) -> np.ndarray:
        """(len(time), 4, 4) sums at each time."""
        i = np.clip(np.searchsorted(self.t, time, side="right") - 1, 0, len(self.t) - 2)
        f = ((time - self.t[i]) / (self.t[i + 1] - self.t[i]))[:, None, None]
        lo, hi = np.moveaxis(self.sums[:, i], 1, 0), np.moveaxis(self.sums[:, i + 1], 1, 0)
        return lo + f * (hi - lo)


@dataclass
class _Reference:
    phi: np.ndarray          # (E, 3) block rotation ending at each epoch
    d_phi: np.ndarray        # (E, 3, N_PARAMS)
    dt: np.ndarray           # (E,) block length
    q: Rotation              # (E,) reference attitude at each epoch
    parity_at: np.ndarray    # (E,) bool: a parity update follows this epoch's
    parity: np.ndarray       # (E,) parity of the second ending here (0 elsewhere)
    d_parity: np.ndarray     # (E, N_PARAMS)
    parity_r: np.ndarray     # (E,) its noise variance, rad^2
    y: list[np.ndarray]      # per epoch: the trackers' residuals at the reference, arcsec (3 per tracker)
    H: list[np.ndarray]      # per epoch: their Jacobian (3 per tracker, N)


class AlignmentFilter:
    def __init__(self, settings: FilterSettings = FilterSettings()) -> None:
        self.s = settings
        self.arw = np.radians(settings.arw_deg_rt_h) / 60.0          # rad / sqrt(s)
        self.brw = settings.brw_deg_h_rt_h * DEG_H / 60.0            # rad/s / sqrt(s)
        self.r_tracker = np.diag(np.array([settings.tracker_cross_arcsec] * 2 + [settings.tracker_about_arcsec]) ** 2)
        self._pinv = np.linalg.pinv(model.gyro_axes(np.zeros(N_PARAMS)))   # the noise's path to the body
        # the state is kept in arcsec (attitude) and in units of each parameter's prior sigma: in
        # radians and seconds the covariance's terms span 1e-16 to 1e-1, and even in arcsec, ppm,
        # deg/h and s its condition (1e15 once the offset is known to 40 us) let the Kalman updates
        # lose positive definiteness on smooth (acceleration-limited) turns
        self.unit = np.concatenate([[ARCSEC] * 3, [i.scale for i in model.param_info()] * model.PRIOR_SIGMA])

    def run(self, data: CalibrationData) -> FilterResult:
        epochs = _epochs(data)
        cum = _Cumulative(data.imu_tag, data.gyro_angle)
        sigma0 = model.PRIOR_SIGMA.copy()
        if not self.s.estimate_offset:
            sigma0[OFFSET] = 1e-9
        prior = np.diag((sigma0 / model.PRIOR_SIGMA) ** 2)
        p_ref = np.zeros(N_PARAMS)
        for iteration in range(1, self.s.max_iterations + 1):
            ref = self._reference(epochs, cum, p_ref)
            dx, P, rms, counts = self._pass(epochs, ref, p_ref, prior)
            p_ref = p_ref + dx * self.unit[3:]
            moved = np.abs(dx) / np.sqrt(np.diag(P)[3:])
            if moved.max() < self.s.converged_sigma:
                break
        unit = self.unit[3:]
        return FilterResult(p_ref, P[3:, 3:] * np.outer(unit, unit), prior * np.outer(unit, unit), rms, *counts,
                            iteration)

    def _reference(self, epochs: _Epochs, cum: _Cumulative, p: np.ndarray) -> _Reference:
        """The reference at p: each block's rotation and Jacobians, the attitude, the parities."""
        sums = cum.at(epochs.tag - p[OFFSET])
        blocks = np.diff(sums, axis=0, prepend=sums[:1])               # block e ends at epoch e
        geo = model.geometry(p)
        phi, d_phi, _, _ = model.increment_many(p, geo, blocks)
        dt = (blocks[:, 2] + blocks[:, 3]).mean(axis=1)                  # every gyro sees the same time
        q = _integrate(Rotation.from_quat(epochs.rows[0][0][1]), phi)
        second = np.floor((epochs.tag - epochs.tag[0]) / self.s.parity_period_s)
        parity_at = np.concatenate([second[1:] != second[:-1], [False]])
        ends = np.flatnonzero(parity_at)
        starts = np.concatenate([[0], ends[:-1]])
        parity, d_parity, r = np.zeros(len(phi)), np.zeros((len(phi), N_PARAMS)), np.ones(len(phi))
        window = sums[ends] - sums[starts]
        _, _, parity[ends], d_parity[ends] = model.increment_many(p, geo, window)
        t_window = window[:, 2] + window[:, 3]
        r[ends] = np.sum(geo.parity ** 2 * (self.arw ** 2 * t_window + GYRO_LSB_RAD ** 2 / 6.0), axis=1)
        rate = phi / np.where(dt > 0, dt, np.inf)[:, None]
        y, H = self._tracker_rows(epochs, q, p, rate)
        return _Reference(phi, d_phi, dt, q, parity_at, parity, d_parity, r, y, H)

    def _pass(self, epochs: _Epochs, ref: _Reference, p_ref: np.ndarray, prior: np.ndarray):
        """The linear Kalman filter about the reference; returns dp (scaled units) and P."""
        unit = self.unit
        x = np.concatenate([np.zeros(3), (0.0 - p_ref) / unit[3:]])      # the prior mean, about the reference
        P = np.zeros((N, N))
        P[TH, TH] = np.eye(3) * self.s.attitude_sigma0_arcsec ** 2
        P[3:, 3:] = prior
        residuals: dict[str, list] = {}
        turns = Rotation.from_rotvec(ref.phi).as_matrix()
        G_all = ref.d_phi * unit[3:] / ARCSEC
        settle = epochs.tag[0] + RESIDUAL_SETTLE_S
        Q_att = self._pinv @ self._pinv.T * self.arw ** 2 / ARCSEC ** 2
        for e, rows in enumerate(epochs.rows):
            if e:
                x, P = _propagate(x, P, turns[e].T, G_all[e])
                P[TH, TH] += Q_att * ref.dt[e]
                P[3 + BIAS.start:3 + BIAS.stop, 3 + BIAS.start:3 + BIAS.stop] += np.eye(4) * (
                    self.brw ** 2 * ref.dt[e] / DEG_H ** 2 / model.PRIOR_SIGMA[BIAS] ** 2)
            innovation = ref.y[e] - ref.H[e] @ x
            x, P = _update(x, P, ref.H[e], innovation, np.kron(np.eye(len(rows)), self.r_tracker))
            if epochs.tag[e] >= settle:                  # the first minute holds the prior's large errors
                for (name, _), row in zip(rows, innovation.reshape(-1, 3)):
                    residuals.setdefault(name, []).append(row)
            if ref.parity_at[e]:
                h = np.concatenate([np.zeros(3), ref.d_parity[e] * unit[3:]]) / ARCSEC
                innovation = np.array([(0.0 - ref.parity[e]) / ARCSEC - h @ x])
                x, P = _update(x, P, h[None, :], innovation, np.array([[ref.parity_r[e] / ARCSEC ** 2]]))
        rms = {k: np.sqrt(np.mean(np.square(v), axis=0)) for k, v in residuals.items()}
        return x[3:], P, rms, ({k: len(v) for k, v in residuals.items()}, int(ref.parity_at.sum()))

    def _tracker_rows(self, epochs: _Epochs, q: Rotation, p: np.ndarray, rate: np.ndarray):
        """Residuals (arcsec, tracker axes) of every epoch's trackers at the reference, and their H."""
        y = [np.zeros(3 * len(rows)) for rows in epochs.rows]
        H = [np.zeros((3 * len(rows), N)) for rows in epochs.rows]
        for name in ("ast1", "ast2"):
            hits = [(e, k, q_meas) for e, rows in enumerate(epochs.rows) for k, (n, q_meas) in enumerate(rows) if n == name]
            if not hits:
                continue
            e, k = np.array([h[0] for h in hits]), np.array([h[1] for h in hits])
            nominal = TRACKER_ALIGNMENTS[name]
            frame = nominal * Rotation.from_rotvec(p[AST2]) if name == "ast2" else nominal
            measured = Rotation.from_quat(np.array([h[2] for h in hits]))
            res = ((q[e] * frame).inv() * measured * nominal).as_rotvec() / ARCSEC
            C_T = frame.as_matrix().T                               # body -> tracker axes
            offset = -(rate[e] @ C_T.T) / ARCSEC
            for i, (ei, ki) in enumerate(zip(e.tolist(), k.tolist())):
                r = slice(3 * ki, 3 * ki + 3)
                y[ei][r] = res[i]
                H[ei][r, TH] = C_T
                H[ei][r, 3 + OFFSET] = offset[i] * self.unit[3 + OFFSET]
                if name == "ast2":
                    H[ei][r, 3 + AST2.start:3 + AST2.stop] = np.eye(3) * self.unit[3 + AST2.start:3 + AST2.stop] / ARCSEC
        return y, H


def _propagate(x, P, R, G):
    """x, P through Phi = [[R, G], [0, I]] (attitude turned, parameters constant), in blocks."""
    A, B, C = P[TH, TH], P[TH, 3:], P[3:, 3:]
    GC = G @ C
    RB = R @ B
    A2 = R @ A @ R.T + RB @ G.T + G @ RB.T + GC @ G.T
    out = P.copy()
    out[TH, TH], out[TH, 3:] = A2, RB + GC
    out[3:, TH] = out[TH, 3:].T
    x2 = x.copy()
    x2[TH] = R @ x[TH] + G @ x[3:]
    return x2, out


def _update(x, P, H, innovation, R):
    K = np.linalg.solve(H @ P @ H.T + R, H @ P).T
    I_KH = np.eye(len(x)) - K @ H
    P = I_KH @ P @ I_KH.T + K @ R @ K.T
    # kept exactly symmetric: the propagation reads only the upper cross block, and the rounding
    # asymmetry of a sharp (parity) update, carried there, is enough to break positive definiteness
    return x + K @ innovation, 0.5 * (P + P.T)


def _integrate(q0: Rotation, phi: np.ndarray) -> Rotation:
    """q0 * exp(phi_0) * exp(phi_1) * ...: the attitude at the end of each block (block 0 is empty)."""
    out = np.empty((len(phi), 4))
    q = q0
    turns = Rotation.from_rotvec(phi)
    for e in range(len(phi)):
        q = q * turns[e]
        out[e] = q.as_quat()
    return Rotation.from_quat(out)


def _epochs(data: CalibrationData) -> _Epochs:
    """Tracker epochs inside the IMU data and not in a gap of it (IMU samples without a tag: the
    angle across a gap is exact at its ends, not in between)."""
    by_tag: dict[float, list] = {}
    lo, hi = data.imu_tag[0] + 0.5, data.imu_tag[-1] - 0.5
    for name, trk in sorted(data.trackers.items()):
        after = np.clip(np.searchsorted(data.imu_tag, trk.tag_met), 1, len(data.imu_tag) - 1)
        covered = data.imu_tag[after] - data.imu_tag[after - 1] <= MAX_IMU_GAP_S
        for tag, q, ok in zip(trk.tag_met.tolist(), trk.q, covered.tolist()):
            if ok and lo <= tag <= hi:
                by_tag.setdefault(round(tag, 6), []).append((name, q))
    if not by_tag:
        raise ValueError(f"{data.path}: no tracker measurement inside the IMU data")
    tags = sorted(by_tag)
    return _Epochs(np.array(tags), [by_tag[t] for t in tags])
