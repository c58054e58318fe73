"""AST2-vs-AST1 relative misalignment (AAS 06-086, Eq. 2 and Table 6).

q_err = conj(q_ast1) * q_ast2 of synchronous measurements (both nominal inertial-to-body
quaternions) is the AST2 misalignment in body coordinates; its rotation vector is low-pass
filtered, only while both trackers are valid. The filter has a growing memory at start (running
mean of the first N pairs) and then a fading memory with time constant tau, so it converges fast
yet follows slow thermal changes. Table 6 is in AST2 coordinates: m_T = A^T m_B.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fsw_under_test.attitude import quat
from fsw_under_test.attitude.tracker_meas import ARCSEC, Measurements
from icd.geometry import TRACKER_ALIGNMENT_MATRICES

PAIR_PERIOD_S = 0.1           # trackers run at 10 Hz on the bus schedule


@dataclass
class MisalignmentFilter:
    time_constant_s: float = 1800.0
    sync_tolerance_s: float = 1e-3
    estimate_body: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))   # rad
    pairs: int = 0
    _ast2: tuple = field(default=(-1, None), repr=False, compare=False)   # (pairs, ast2_arcsec) cache

    def update(self, m: Measurements) -> int:
        """Feed one second's valid measurements (epoch order); returns the number of pairs used."""
        ones, twos = np.flatnonzero(m.name == "ast1"), np.flatnonzero(m.name == "ast2")
        if not len(ones) or not len(twos):
            return 0
        gap = np.abs(m.epoch[twos][None, :] - m.epoch[ones][:, None])
        nearest = np.argmin(gap, axis=1)                 # first of equals, as min() picks
        paired = gap[np.arange(len(ones)), nearest] <= self.sync_tolerance_s
        one, two = ones[paired], twos[nearest[paired]]
        for z in quat.as_rotvec_rows(quat.mul_rows(quat.conj_rows(m.q_nominal[one]), m.q_nominal[two])):
            self._add(z)
        return len(one)

    def _add(self, z: np.ndarray) -> None:
        self.pairs += 1
        alpha = max(1.0 / self.pairs, PAIR_PERIOD_S / self.time_constant_s)
        self.estimate_body = z if self.pairs == 1 else self.estimate_body + alpha * (z - self.estimate_body)

    @property
    def body_arcsec(self) -> np.ndarray:
        return self.estimate_body / ARCSEC

    @property
    def ast2_arcsec(self) -> np.ndarray:
        """The estimate in AST2 axes (the ground calibration's format, Table 6); recomputed only
        when a pair changed it."""
        if self._ast2[0] != self.pairs:
            self._ast2 = (self.pairs, TRACKER_ALIGNMENT_MATRICES["ast2"].T @ self.estimate_body / ARCSEC)
        return self._ast2[1]
