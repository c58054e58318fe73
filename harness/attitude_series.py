"""The FSW's 1 Hz attitude outputs joined, second by second, to the emulator's truth.

Attitude error: the rotation from truth to estimate in body axes, rotvec(conj(q_true) q_est)
(= -dtheta of the MEKF convention q_true = q_est exp(dtheta)), with q_true slerped from the
10 Hz truth at the estimate's epoch. Bias error: FSW bias - bias_body_deg_h truth of the same
second. Misalignment error: FSW AST2 estimate - ast2_rel_misalignment_arcsec truth.
NEES per second: sum(e_i^2 / P_ii) over the covariance diagonal the FSW publishes (attitude rad^2,
bias (deg/h)^2): 6-dof with the bias, 3-dof attitude-only. Off-diagonal terms are not published,
so its distribution is not exactly chi2, but its mean is still the dof for a consistent filter.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from harness.dispersions import relative_misalignment_arcsec
from harness.profile import ProfileError, parse_profile
from harness.run_data import RunData
from icd.messages import QUATERNION_LSB

ARCSEC = np.pi / 648_000.0
QUATERNION_NORM_TOLERANCE = 1e-3


@dataclass
class AttitudeSeries:
    second: np.ndarray
    epoch: np.ndarray           # MET of the estimate
    status: np.ndarray
    flags: np.ndarray
    accepted: np.ndarray
    rejected: np.ndarray
    bias: np.ndarray            # (n, 3) deg/h, FSW
    cov: np.ndarray             # (n, 6) attitude rad^2, bias (deg/h)^2; NaN without FSW_ATT_COV
    innovation: np.ndarray      # (n, 3) rad
    chi2: np.ndarray
    misalignment: np.ndarray    # (n, 3) arcsec, AST2 axes, FSW
    att_error: np.ndarray       # (n, 3) rad, body axes; NaN without a valid estimate or truth
    bias_truth: np.ndarray      # (n, 3) deg/h
    mis_truth: np.ndarray       # (n, 3) arcsec

    def __len__(self) -> int:
        return len(self.second)

    @property
    def bias_error(self) -> np.ndarray:
        return self.bias - self.bias_truth

    @property
    def mis_error(self) -> np.ndarray:
        return self.misalignment - self.mis_truth

    @property
    def nees_attitude(self) -> np.ndarray:
        return _nees(self.att_error, self.cov[:, :3])

    @property
    def nees(self) -> np.ndarray:
        return _nees(np.hstack([self.att_error, self.bias_error]), self.cov)

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _nees(err: np.ndarray, var: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = np.all(np.isfinite(err) & np.isfinite(var) & (var > 0), axis=1)
        return np.where(ok, np.sum(err ** 2 / np.where(var > 0, var, 1.0), axis=1), np.nan)


def _rows_by_second(table, seconds: np.ndarray) -> np.ndarray:
    """Row of each second in table (first occurrence), -1 where absent."""
    if len(table) == 0:
        return np.full(len(seconds), -1)
    keys, first = np.unique(table["second"], return_index=True)
    pos = np.clip(np.searchsorted(keys, seconds), 0, len(keys) - 1)
    return np.where(keys[pos] == seconds, first[pos], -1)


def _column(table, name: str, rows: np.ndarray, width: int) -> np.ndarray:
    out = np.full((len(rows), width), np.nan)
    if name in table and (rows >= 0).any():
        out[rows >= 0] = np.asarray(table[name], float).reshape(len(table), width)[rows[rows >= 0]]
    return out


def truth_attitude_at(run: RunData, met: np.ndarray) -> tuple[Rotation | None, np.ndarray]:
    """(truth q_BI slerped at met, mask of the met inside the truth span)."""
    truth = run.table("/truth/attitude")
    if len(truth) < 2:
        return None, np.zeros(len(met), bool)
    t, first = np.unique(truth["met"], return_index=True)
    rot = Rotation.from_quat(np.asarray(truth["q"], float).reshape(-1, 4)[first])
    inside = (met >= t[0]) & (met <= t[-1])
    return Slerp(t, rot)(np.clip(met, t[0], t[-1])), inside


def _estimates(att) -> tuple[np.ndarray, np.ndarray]:
    q = np.asarray(att["q"], float).reshape(-1, 4) * QUATERNION_LSB
    norm = np.linalg.norm(q, axis=1)
    valid = np.abs(norm - 1.0) < QUATERNION_NORM_TOLERANCE
    q[valid] /= norm[valid, None]
    q[~valid] = (0.0, 0.0, 0.0, 1.0)
    return q, valid


def attitude_errors(run: RunData, epoch: np.ndarray, q_est: np.ndarray, valid: np.ndarray) -> np.ndarray:
    truth, inside = truth_attitude_at(run, epoch)
    err = np.full((len(epoch), 3), np.nan)
    use = valid & inside
    if truth is not None and use.any():
        err[use] = (truth[use].inv() * Rotation.from_quat(q_est[use])).as_rotvec()
    return err


def _profile_misalignment(run: RunData) -> np.ndarray:
    """Fallback truth for recordings without the truth column: the (nominal) profile's."""
    try:
        p = parse_profile(run.metadata.get("profile_text", ""), "recording")
    except ProfileError:
        return np.full(3, np.nan)
    return relative_misalignment_arcsec(p.trackers.ast1.misalignment_arcsec, p.trackers.ast2.misalignment_arcsec)


def load_attitude_series(run: RunData) -> AttitudeSeries | None:
    """None when the FSW published no FSW_ATTITUDE."""
    att = run.table("/fsw/attitude")
    if len(att) == 0:
        return None
    second = np.asarray(att["second"], np.int64)
    epoch = np.asarray(att["epoch"], float)
    q_est, valid = _estimates(att)
    cov_rows = _rows_by_second(run.table("/fsw/attitude_cov"), second)
    cov_t = run.table("/fsw/attitude_cov")
    truth_rows = _rows_by_second(run.table("/truth/second"), second)
    truth = run.table("/truth/second")
    mis_truth = _column(truth, "ast2_rel_misalignment_arcsec", truth_rows, 3)
    if np.isnan(mis_truth).all():
        mis_truth[:] = _profile_misalignment(run)
    return AttitudeSeries(
        second=second, epoch=epoch, status=np.asarray(att["status"], int), flags=np.asarray(att["flags"], int),
        accepted=np.asarray(att["accepted"], int), rejected=np.asarray(att["rejected"], int),
        bias=np.asarray(att["bias"], float).reshape(-1, 3), cov=_column(cov_t, "cov", cov_rows, 6),
        innovation=_column(cov_t, "innovation", cov_rows, 3), chi2=_column(cov_t, "chi2", cov_rows, 1)[:, 0],
        misalignment=_column(cov_t, "misalignment", cov_rows, 3),
        att_error=attitude_errors(run, epoch, q_est, valid),
        bias_truth=_column(truth, "bias_body_deg_h", truth_rows, 3), mis_truth=mis_truth)
