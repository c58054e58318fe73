"""What the 1 Hz attitude task publishes each second, and its status flag enumeration."""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

IMU_GOOD = 0x4          # the second's gyro data were good enough to run the Kalman filter
TRACKER_VALID = 0x2     # at least one valid tracker measurement arrived this second
TRACKER_USED = 0x1      # the second's latest valid tracker measurement was used


class Status(IntEnum):
    """Status flag (bits above). 7 and 6 are the paper's (AAS 06-086, Fig 15)."""
    NO_DATA = 0             # no usable gyro or tracker data: coasting on the last estimate
    TRACKER_ONLY = TRACKER_VALID | TRACKER_USED            # 3: gyro data lost, attitude from the tracker
    IMU_ONLY = IMU_GOOD                                    # 4: propagation only, no valid tracker
    TRACKER_REJECTED = IMU_GOOD | TRACKER_VALID            # 6: chi-square test rejected the tracker
    GOOD = IMU_GOOD | TRACKER_VALID | TRACKER_USED         # 7: IMU and tracker good


@dataclass
class AttitudeSecond:
    second: int
    met: float                  # epoch of the estimate: the end of the major frame (second + 1)
    q: np.ndarray               # (4,) q_BI, scalar last, w >= 0 (NaN before initialisation)
    rate: np.ndarray            # (3,) body rate, rad/s (bias-corrected gyro, or tracker-derived)
    bias_deg_h: np.ndarray      # (3,) gyro bias estimate, body axes
    cov_diag: np.ndarray        # (6,) attitude error rad^2 (body axes), bias (rad/s)^2
    innovation: np.ndarray      # (3,) rad, of the second's latest valid tracker measurement
    chi2: float                 # its chi-square value (NaN if none was tested)
    status: Status
    accepted: int               # tracker measurements used this second
    rejected: int               # tracker measurements rejected by the chi-square test
    reset: bool                 # the filter was reset this second
    misalignment_arcsec: np.ndarray   # (3,) AST2-vs-AST1 estimate in AST2 axes (NaN until paired)


def canonical(q: np.ndarray) -> np.ndarray:
    return -q if q[3] < 0 else q


NAN3 = np.full(3, np.nan)
