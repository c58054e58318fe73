"""Tracker messages -> body-frame attitude measurements: covariance, alignment, latency-corrected epoch.

The A-STR reports q (the nominal inertial-to-body quaternion) and the covariance diagonal in
tracker axes as raw 16-bit counts; the flight parameters turn each term into a variance,
var = raw * scale + bias (the Build 4.9 fix for cross-boresight terms that read 0). Noise in
tracker axes n_T appears in body axes as A n_T with A = TRACKER_ALIGNMENTS[name] (tracker -> body),
so R_B = A diag(var) A^T. An optional ground-calibrated misalignment m_T (tracker axes) is removed:
q = q_reported * exp(-A m_T). Epoch = tag_met - latency. A second's messages decode as one batch;
only valid ones (status bit and a unit quaternion) become measurements.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from functools import lru_cache
from typing import Sequence

import numpy as np

from icd.geometry import TRACKER_ALIGNMENT_MATRICES
from icd.messages import QUATERNION_LSB, TRACKER_COV_LSB_RAD2, TRACKER_NOMINAL_LATENCY_S, TRACKER_VALID
from fsw_under_test.attitude import quat

ARCSEC = np.pi / 648_000.0
QUATERNION_NORM_TOLERANCE = 1e-3


@dataclass(frozen=True)
class TrackerParams:
    cov_scale: tuple[float, float, float] = TRACKER_COV_LSB_RAD2  # rad^2 per count, per term (ICD nominal)
    cov_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)       # rad^2 added, per term
    latency_s: float = TRACKER_NOMINAL_LATENCY_S
    alignment_arcsec: dict[str, tuple[float, float, float]] = field(default_factory=dict)


@dataclass(frozen=True)
class Measurements:
    """Valid tracker measurements, one row each."""
    name: np.ndarray          # (n,) "ast1" / "ast2"
    epoch: np.ndarray         # (n,) MET of the measurement
    q: np.ndarray             # (n, 4) q_BI, alignment-corrected
    q_nominal: np.ndarray     # (n, 4) q_BI as reported (nominal optical alignment only)
    r: np.ndarray             # (n, 3, 3) body-frame covariance, rad^2
    variance: np.ndarray      # (n, 3) tracker-axis variances, rad^2

    @classmethod
    def empty(cls) -> "Measurements":
        return cls(np.zeros(0, "<U4"), np.zeros(0), np.zeros((0, 4)), np.zeros((0, 4)), np.zeros((0, 3, 3)),
                   np.zeros((0, 3)))

    def __len__(self) -> int:
        return len(self.epoch)

    @property
    def informative(self) -> np.ndarray:
        """The reported covariance is positive definite (no term reads 0): only such a measurement
        may initialise the filter or be forced in at a reset, since a zero variance would
        collapse a large covariance on that axis, bias error and all (AAS 06-086, Fig 15)."""
        return np.logical_and.reduce(self.variance > 0.0, axis=1)

    def take(self, rows) -> "Measurements":
        return Measurements(*(getattr(self, f.name)[rows] for f in fields(self)))

    def then(self, other: "Measurements") -> "Measurements":
        return Measurements(*(np.concatenate([getattr(self, f.name), getattr(other, f.name)]) for f in fields(self)))


def tracker_variance(raw: np.ndarray, params: TrackerParams) -> np.ndarray:
    scale, bias = _coding(params.cov_scale, params.cov_bias)
    return np.maximum(np.asarray(raw, float) * scale + bias, 0.0)


@lru_cache(maxsize=16)
def _coding(scale: tuple, bias: tuple) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(scale, float), np.asarray(bias, float)


@lru_cache(maxsize=16)
def _correction(name: str, alignment_arcsec: tuple | None) -> np.ndarray | None:
    """exp(-A m_T) for a ground-calibrated misalignment; None for none (composing with exp(-0)
    would only renormalise)."""
    mis = np.asarray(alignment_arcsec or (0.0, 0.0, 0.0), float) * ARCSEC
    if not mis.any():
        return None
    return np.array(quat.from_rotvec(tuple((-(TRACKER_ALIGNMENT_MATRICES[name] @ mis)).tolist())))


def decode_trackers(names: Sequence[str], records: np.ndarray, params: TrackerParams) -> Measurements:
    """The valid measurements among TrackerMessage records (icd.bulk; names[i] sent records[i]),
    in epoch order (stable: ties keep the bus order)."""
    q_raw = records["q"] * QUATERNION_LSB
    norm = np.sqrt(np.einsum("ij,ij->i", q_raw, q_raw))
    valid = ((records["status"] & TRACKER_VALID) != 0) & (np.abs(norm - 1.0) < QUATERNION_NORM_TOLERANCE)
    present = set(names)
    names = np.asarray(names, "<U4")
    epoch = records["tag_met"] - params.latency_s
    if not np.logical_and.reduce(valid) or np.logical_or.reduce(epoch[1:] < epoch[:-1]):
        rows = np.flatnonzero(valid)
        rows = rows[np.argsort(epoch[rows], kind="stable")]
        records, names, q_raw, norm, epoch = records[rows], names[rows], q_raw[rows], norm[rows], epoch[rows]
    q_nom = quat.normalise_rows(q_raw / norm[:, None])
    var = tracker_variance(records["cov"], params)
    if len(present) == 1:                        # the usual second: one tracker
        q, r = _corrected(q_nom, var, next(iter(present)), params)
        return Measurements(names, epoch, q, q_nom, r, var)
    q, r = np.empty_like(q_nom), np.empty((len(names), 3, 3))
    for name in present:
        at = names == name
        q[at], r[at] = _corrected(q_nom[at], var[at], name, params)
    return Measurements(names, epoch, q, q_nom, r, var)


def _corrected(q_nom: np.ndarray, var: np.ndarray, name: str, params: TrackerParams) -> tuple[np.ndarray, np.ndarray]:
    """One tracker's q (ground-calibrated misalignment removed) and body-frame covariance."""
    a, fix = TRACKER_ALIGNMENT_MATRICES[name], _correction(name, params.alignment_arcsec.get(name))
    q = quat.normalise_rows(q_nom) if fix is None else quat.mul_rows(q_nom, fix)
    return q, (a * var[:, None, :]) @ a.T
