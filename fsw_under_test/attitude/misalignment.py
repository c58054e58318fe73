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

from icd.geometry import TRACKER_ALIGNMENTS
from fsw_under_test.attitude.tracker_meas import ARCSEC, TrackerMeasurement

PAIR_PERIOD_S = 0.1           # trackers run at 10 Hz on the bus schedule


@dataclass
class MisalignmentFilter:
    time_constant_s: float = 1800.0
    sync_tolerance_s: float = 1e-3
    estimate_body: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))   # rad
    pairs: int = 0

    def update(self, measurements: list[TrackerMeasurement]) -> int:
        """Feed one second's measurements (any order); returns the number of pairs used."""
        ones = sorted((m for m in measurements if m.name == "ast1" and m.valid), key=lambda m: m.epoch)
        twos = [m for m in measurements if m.name == "ast2" and m.valid]
        used = 0
        for one in ones:
            two = min(twos, key=lambda m: abs(m.epoch - one.epoch), default=None)
            if two is not None and abs(two.epoch - one.epoch) <= self.sync_tolerance_s:
                self._add((one.q_nominal.inv() * two.q_nominal).as_rotvec())
                used += 1
        return used

    def _add(self, z: np.ndarray) -> None:
        self.pairs += 1
        alpha = max(1.0 / self.pairs, PAIR_PERIOD_S / self.time_constant_s)
        self.estimate_body = z if self.pairs == 1 else self.estimate_body + alpha * (z - self.estimate_body)

    @property
    def body_arcsec(self) -> np.ndarray:
        return self.estimate_body / ARCSEC

    @property
    def ast2_arcsec(self) -> np.ndarray:
        """The estimate in AST2 axes (the ground calibration's format, Table 6)."""
        return TRACKER_ALIGNMENTS["ast2"].inv().apply(self.estimate_body) / ARCSEC
