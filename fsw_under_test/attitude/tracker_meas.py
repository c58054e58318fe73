"""TrackerMessage -> body-frame attitude measurement: covariance, alignment, latency-corrected epoch.

The A-STR reports q (the nominal inertial-to-body quaternion) and the covariance diagonal in
tracker axes as raw 16-bit counts; the flight parameters turn each term into a variance,
var = raw * scale + bias (the Build 4.9 fix for cross-boresight terms that read 0). Noise in
tracker axes n_T appears in body axes as A n_T with A = TRACKER_ALIGNMENTS[name] (tracker -> body),
so R_B = A diag(var) A^T. An optional ground-calibrated misalignment m_T (tracker axes) is removed:
q = q_reported * exp(-A m_T). Epoch = tag_met - latency.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from icd.geometry import TRACKER_ALIGNMENTS
from icd.messages import (QUATERNION_LSB, TRACKER_COV_LSB_RAD2, TRACKER_NOMINAL_LATENCY_S, TRACKER_VALID,
                          TrackerMessage)

ARCSEC = np.pi / 648_000.0
QUATERNION_NORM_TOLERANCE = 1e-3


@dataclass(frozen=True)
class TrackerParams:
    cov_scale: tuple[float, float, float] = TRACKER_COV_LSB_RAD2  # rad^2 per count, per term (ICD nominal)
    cov_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)       # rad^2 added, per term
    latency_s: float = TRACKER_NOMINAL_LATENCY_S
    alignment_arcsec: dict[str, tuple[float, float, float]] = field(default_factory=dict)


@dataclass(frozen=True)
class TrackerMeasurement:
    name: str
    epoch: float              # MET of the measurement
    valid: bool
    q: Rotation               # q_BI, alignment-corrected
    q_nominal: Rotation       # q_BI as reported (nominal optical alignment only)
    r: np.ndarray             # (3, 3) body-frame covariance, rad^2
    variance: np.ndarray      # (3,) tracker-axis variances, rad^2

    @property
    def informative(self) -> bool:
        """The reported covariance is positive definite (no term reads 0): only such a measurement
        may initialise the filter or be forced in at a reset, since a zero variance would
        collapse a large covariance on that axis, bias error and all (AAS 06-086, Fig 15)."""
        return bool(np.all(self.variance > 0.0))


def tracker_variance(raw: tuple[int, int, int], params: TrackerParams) -> np.ndarray:
    var = np.asarray(raw, float) * np.asarray(params.cov_scale) + np.asarray(params.cov_bias)
    return np.maximum(var, 0.0)


def decode_tracker(name: str, msg: TrackerMessage, params: TrackerParams) -> TrackerMeasurement:
    q_raw = np.asarray(msg.q, float) * QUATERNION_LSB
    norm = float(np.linalg.norm(q_raw))
    valid = bool(msg.status & TRACKER_VALID) and abs(norm - 1.0) < QUATERNION_NORM_TOLERANCE
    q_nom = Rotation.from_quat(q_raw / norm) if valid else Rotation.identity()
    a = TRACKER_ALIGNMENTS[name]
    mis = np.asarray(params.alignment_arcsec.get(name, (0.0, 0.0, 0.0)), float) * ARCSEC
    q = q_nom * Rotation.from_rotvec(-a.apply(mis))
    var = tracker_variance(msg.cov, params)
    a_mat = a.as_matrix()
    return TrackerMeasurement(name, msg.tag_met - params.latency_s, valid, q, q_nom,
                              a_mat @ np.diag(var) @ a_mat.T, var)
