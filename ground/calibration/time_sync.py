"""Tracker-to-IMU time sync the way the paper's ground did it: "calculate the rates from the IMU
data and the rates from each of the ASTR measurements, and shift the IMU rates in time until they
are aligned" (AAS 06-086, Fig 16).

Rates over disjoint pairs of successive measurements of one tracker (independent noise):
w_trk = log(q_k^-1 q_k+1) / dt in body axes, against the IMU's mean body rate over the same
interval shifted by the offset d, w_imu(d) = (Theta(t_k+1 - d) - Theta(t_k - d)) / dt, Theta the
gyro angle mapped to the body with the nominal axes. At each d the gyro errors the fit does not
know (misalignment, scale factor: a 3x3 matrix M; bias b) are solved for linearly,
w_trk = (I + M) w_imu(d) + b, so they show neither as offset nor as misfit; chi2(d) is the
tracker-noise-weighted misfit left. d is its minimum (a grid, then a parabola through the points
within 3 sigma of it), the 1-sigma its curvature's, scaled by chi2 per degree of freedom when above 1.

The information is the angular acceleration. A rate step carries a lot of it; smooth,
acceleration-limited turns little (and constant-rate parts none: a shift of a constant rate is
the same rate); a structural mode rung by the turns (devices.structural_mode) rings for minutes
and restores it. The alignment filter (ground.calibration.filter) sees the offset another way,
as the attitude error rate x offset during the turns, which needs no acceleration.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ground.calibration.model import ARCSEC, N_PARAMS, gyro_axes
from ground.telemetry import CalibrationData
from icd.geometry import TRACKER_ALIGNMENTS

MAX_OFFSET_S = 0.5
GRID_STEP_S = 0.005
PARABOLA_LEVEL = 9.0             # chi2 above the minimum: the 3-sigma interval the parabola spans
MAX_PAIR_GAP_S = 0.15           # two 10 Hz measurements with none lost between them
MIN_PAIRS = 100
# 1-sigma of the gyro terms profiled out: M 2 % (misalignments up to ~1,500 arcsec, AST2's included,
# scale factors of hundreds of ppm), b 10 deg/h
PRIOR_INFORMATION = np.tile([0.02 ** -2] * 3 + [(np.radians(10.0) / 3600.0) ** -2], 3)   # per body axis: M row, b


@dataclass(frozen=True)
class TimeSync:
    tracker: str
    offset_s: float          # tracker epoch = tag - offset, as the filter's tracker_offset
    sigma_s: float
    chi2_per_dof: float
    pairs: int


def rate_alignment(data: CalibrationData, tracker: str, cross_arcsec: float = 4.5,
                   about_arcsec: float = 41.0) -> TimeSync:
    """The offset of one tracker's tags from the IMU's (1-sigma noise per tracker axis given)."""
    start, end, w_trk, w0, s = _tracker_rates(data, tracker, cross_arcsec, about_arcsec)
    theta = data.gyro_angle @ np.linalg.pinv(gyro_axes(np.zeros(N_PARAMS))).T

    def chi2(d: float) -> float:
        t0, t1 = start - d, end - d
        w_imu = np.column_stack([np.interp(t1, data.imu_tag, theta[:, j]) - np.interp(t0, data.imu_tag, theta[:, j])
                                 for j in range(3)]) / (t1 - t0)[:, None]
        return _profiled_chi2(w_trk, w_imu, w0, s)

    grid = np.arange(-MAX_OFFSET_S, MAX_OFFSET_S + GRID_STEP_S / 2, GRID_STEP_S)
    values = np.array([chi2(g) for g in grid])
    near = _near_minimum(values)
    a, b, _ = np.polyfit(grid[near], values[near], 2)
    if a <= 0:
        raise ValueError(f"{tracker}: the time offset is unobservable in this recording (no angular acceleration)")
    d = -b / (2 * a)
    dof = 3 * len(start) - 13                              # 12 gyro terms and the offset
    chi2_per_dof = chi2(d) / dof
    return TimeSync(tracker, float(d), float(np.sqrt(1.0 / a * max(chi2_per_dof, 1.0))), float(chi2_per_dof), len(start))


def _near_minimum(values: np.ndarray) -> np.ndarray:
    """The grid points around the minimum within 3 sigma of it (chi2 within 9), at least five: the
    parabola through them spans the minimum's real width, not the kinks of the IMU's 10 ms
    interpolation nor the ripple of a flat, weakly observed profile."""
    m = int(np.argmin(values))
    lo, hi = m, m
    while lo > 0 and values[lo - 1] - values[m] < PARABOLA_LEVEL:
        lo -= 1
    while hi < len(values) - 1 and values[hi + 1] - values[m] < PARABOLA_LEVEL:
        hi += 1
    lo, hi = max(min(lo, m - 2), 0), min(max(hi, m + 2), len(values) - 1)
    return np.arange(lo, hi + 1)


def _tracker_rates(data: CalibrationData, tracker: str, cross_arcsec: float, about_arcsec: float):
    """Disjoint pairs of successive valid epochs away from the record's ends: their tags, the rate
    over each in body axes, and its inverse covariance W0 dt^2 (two tracker noises differenced,
    tracker axes seen in body axes)."""
    trk = data.trackers[tracker]
    keep = (trk.tag_met >= data.imu_tag[0] + MAX_OFFSET_S + 0.5) & (trk.tag_met <= data.imu_tag[-1] - MAX_OFFSET_S - 0.5)
    tags, q = trk.tag_met[keep], Rotation.from_quat(trk.q[keep])
    k = _pairs(tags)
    if len(k) < MIN_PAIRS:
        raise ValueError(f"{tracker}: {len(k)} pairs of successive measurements, too few for a time sync")
    dt = tags[k + 1] - tags[k]
    w_trk = (q[k].inv() * q[k + 1]).as_rotvec() / dt[:, None]
    c = TRACKER_ALIGNMENTS[tracker].as_matrix()
    cov = c @ np.diag(np.array([cross_arcsec, cross_arcsec, about_arcsec]) ** 2) @ c.T * 2 * ARCSEC ** 2
    return tags[k], tags[k + 1], w_trk, np.linalg.inv(cov), dt ** 2


def _pairs(tags: np.ndarray) -> np.ndarray:
    """First index of disjoint pairs of successive measurements (none across an outage)."""
    k = np.arange(0, len(tags) - 1, 2)
    return k[tags[k + 1] - tags[k] < MAX_PAIR_GAP_S]


def _profiled_chi2(w_trk: np.ndarray, w_imu: np.ndarray, w0: np.ndarray, s: np.ndarray) -> float:
    """min over X = [M b] (3x4) of sum_k s_k r_k' W0 r_k + prior, r_k = w_trk_k - w_imu_k - X z_k,
    z_k = (w_imu_k, 1): every pair's weight is W0 scaled by s_k, so the normal matrix is
    kron(W0, sum s z z'). The prior keeps the columns of axes the turns never rotate about from
    fitting tracker noise with the IMU's quantisation noise (chi2 went ragged, by several units per
    10 ms of offset, without it)."""
    z = np.column_stack([w_imu, np.ones(len(w_imu))])
    e = w_trk - w_imu
    zs = z * s[:, None]
    normal = np.kron(w0, z.T @ zs) + np.diag(PRIOR_INFORMATION)
    x = np.linalg.solve(normal, (w0 @ (e.T @ zs)).ravel()).reshape(3, 4)
    r = e - z @ x.T
    return float(np.sum((r * s[:, None]) @ w0 * r) + x.ravel() @ (PRIOR_INFORMATION * x.ravel()))
