"""The FSW's 1 Hz attitude outputs joined, second by second, to the emulator's truth (a batch at a time).

Attitude error: the rotation from truth to estimate in body axes, rotvec(conj(q_true) q_est)
(= -dtheta of the MEKF convention q_true = q_est exp(dtheta)), with q_true slerped from the
10 Hz truth at the estimate's epoch (within the batch's truth and the last second before it).
Bias error: FSW bias - bias_body_deg_h truth of the same second. Misalignment error: FSW AST2
estimate - ast2_rel_misalignment_arcsec truth (truths of the published second; NaN for a second
the batch has no truth of). NEES per second: sum(e_i^2 / P_ii) over the covariance diagonal the
FSW publishes (attitude rad^2, bias (deg/h)^2): 6-dof with the bias, 3-dof attitude-only.
Off-diagonal terms are not published, so its distribution is not exactly chi2, but its mean is
still the dof for a consistent filter.
"""
from __future__ import annotations

import numpy as np

from harness.recording.batch import RecordBatch
from icd.messages import QUATERNION_LSB, FswAttitude, FswAttitudeCov

ARCSEC = np.pi / 648_000.0
QUATERNION_NORM_TOLERANCE = 1e-3
ROW = np.dtype([("second", "<i8"), ("epoch", "<f8"), ("status", "<i4"), ("flags", "<i4"), ("accepted", "<i4"),
                ("rejected", "<i4"), ("bias", "<f8", (3,)), ("cov", "<f8", (6,)), ("innovation", "<f8", (3,)),
                ("chi2", "<f8"), ("misalignment", "<f8", (3,)), ("att_error", "<f8", (3,)), ("bias_truth", "<f8", (3,)),
                ("mis_truth", "<f8", (3,))])


def bias_error(rows: np.ndarray) -> np.ndarray:
    return rows["bias"] - rows["bias_truth"]


def nees(err: np.ndarray, var: np.ndarray) -> np.ndarray:
    """Per row sum(e^2 / var); NaN where anything is missing or a variance is not positive."""
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = np.all(np.isfinite(err) & np.isfinite(var) & (var > 0), axis=1)
        return np.where(ok, np.sum(err ** 2 / np.where(var > 0, var, 1.0), axis=1), np.nan)


def nees6(rows: np.ndarray) -> np.ndarray:
    return nees(np.hstack([rows["att_error"], bias_error(rows)]), rows["cov"])


def nees3(rows: np.ndarray) -> np.ndarray:
    return nees(rows["att_error"], rows["cov"][:, :3])


# --- quaternions, scalar last, (n, 4) -------------------------------------------------------
def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product (scipy's Rotation(a) * Rotation(b))."""
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.column_stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors of unit quaternions (the shorter way round)."""
    q = np.where(q[:, 3:] < 0, -q, q)
    s = np.linalg.norm(q[:, :3], axis=1)
    angle = 2.0 * np.arctan2(s, q[:, 3])
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(s > 1e-12, angle / np.where(s > 0, s, 1.0), 2.0 / q[:, 3])
    return q[:, :3] * k[:, None]


def exp_quat(v: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(v, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(angle > 1e-12, np.sin(angle / 2) / np.where(angle > 0, angle, 1.0), 0.5 - angle ** 2 / 48)
    return np.column_stack([v * k[:, None], np.cos(angle / 2)])


def slerp(times: np.ndarray, quats: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(q at t between the 10 Hz truth points as scipy's Slerp, mask of t inside their span)."""
    inside = (t >= times[0]) & (t <= times[-1]) if len(times) >= 2 else np.zeros(len(t), bool)
    out = np.full((len(t), 4), np.nan)
    if inside.any():
        tt = t[inside]
        i = np.clip(np.searchsorted(times, tt, side="right") - 1, 0, len(times) - 2)
        a, b = quats[i], quats[i + 1]
        f = (tt - times[i]) / (times[i + 1] - times[i])
        out[inside] = quat_mul(a, exp_quat(f[:, None] * rotvec(quat_mul(conj(a), b))))
    return out, inside


class AttitudeJoiner:
    """FSW_ATTITUDE rows (with their FSW_ATT_COV) of each batch, joined to the truth."""

    def __init__(self) -> None:
        self._last_att: tuple[np.ndarray, np.ndarray] | None = None     # truth points of the last second seen

    def add(self, b: RecordBatch) -> np.ndarray:
        atts = b.of_type(FswAttitude)
        times, quats = b.att_met, b.att_q
        if self._last_att is not None:
            times, quats = np.concatenate([self._last_att[0], times]), np.vstack([self._last_att[1], quats])
        if b.truths:
            t = b.truths[-1]
            self._last_att = (np.asarray(t.att_met, float), np.asarray(t.att_q, float).reshape(-1, 4))
        if not atts:
            return np.zeros(0, ROW)
        times, first = np.unique(times, return_index=True)
        quats = quats[first]
        covs: dict[int, FswAttitudeCov] = {}
        for c in b.of_type(FswAttitudeCov):
            covs.setdefault(c.second, c)
        truth = {t.second: t for t in b.truths}
        rows = np.zeros(len(atts), ROW)
        rows["second"] = [a.second for a in atts]
        rows["epoch"] = [a.epoch for a in atts]
        for name in ("status", "flags", "accepted", "rejected", "bias"):
            rows[name] = [getattr(a, name) for a in atts]
        nan3, nan6 = (np.nan,) * 3, (np.nan,) * 6
        found = [covs.get(a.second) for a in atts]
        rows["cov"] = [c.cov if c else nan6 for c in found]
        rows["innovation"] = [c.innovation if c else nan3 for c in found]
        rows["chi2"] = [c.chi2 if c else np.nan for c in found]
        rows["misalignment"] = [c.misalignment if c else nan3 for c in found]
        known = [truth.get(a.second) for a in atts]
        rows["bias_truth"] = [np.asarray(t.bias_body_deg_h, float).reshape(3) if t else nan3 for t in known]
        rows["mis_truth"] = [np.asarray(t.ast2_rel_misalignment_arcsec, float).reshape(3) if t else nan3 for t in known]
        rows["att_error"] = _errors(np.array([a.q for a in atts], float) * QUATERNION_LSB, rows["epoch"], times, quats)
        return rows


def _errors(q: np.ndarray, epoch: np.ndarray, times: np.ndarray, quats: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(q, axis=1)
    truth, inside = slerp(times, quats, epoch)
    use = (np.abs(norm - 1.0) < QUATERNION_NORM_TOLERANCE) & inside
    err = np.full((len(q), 3), np.nan)
    if use.any():
        err[use] = rotvec(quat_mul(conj(truth[use]), q[use] / norm[use, None]))
    return err
