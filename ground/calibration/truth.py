"""The emulator's values of the calibrated parameters, read from a recording after the calibration,
for scoring only: the profile's device errors (gyro du/dv and scale factors, AST2 misalignment),
the true gyro biases at the end of the run (the filter's bias states are the last second's) and the
tracker offset the data imply (tracker latency less the mean error of the IMU time tags used).

The calibration's frame is AST1's: with AST1 misaligned by m1, the gyro axes and AST2's
misalignment are expressed in the frame where AST1 is exactly nominal.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from icd.geometry import TRACKER_ALIGNMENTS
from scipy.spatial.transform import Rotation

from ground.calibration.model import ARCSEC, DU, DV, N_PARAMS, U_AXES, V_AXES, gyro_axes
from harness.profile import parse_profile
from harness.recording.reader import RunReader


def read_truth(path: str | Path, profile_text: str, pull_seq: np.ndarray, tags: np.ndarray) -> np.ndarray:
    """(24,) truth in the calibration's order and display units; pull_seq and tags: the IMU tags the
    calibration used, by the pull that delivered each message."""
    profile = parse_profile(profile_text)
    g, trk = profile.gyros, profile.trackers
    bias_end, tag_error = _bias_and_tag_error(path, dict(zip(pull_seq.tolist(), tags.tolist())))
    ast1 = Rotation.from_rotvec(np.asarray(trk.ast1.misalignment_arcsec) * ARCSEC)   # AST1 axes = body axes
    p = np.zeros(N_PARAMS)
    p[DU], p[DV] = (np.asarray(g.misalignment_arcsec, float) * ARCSEC).T
    axes = gyro_axes(p) @ ast1.as_matrix()                            # rows: a' = R1^T a
    du, dv = np.sum(axes * U_AXES, axis=1) / ARCSEC, np.sum(axes * V_AXES, axis=1) / ARCSEC
    nominal2 = TRACKER_ALIGNMENTS["ast2"]
    ast2 = (nominal2.inv() * ast1.inv() * nominal2
            * Rotation.from_rotvec(np.asarray(trk.ast2.misalignment_arcsec) * ARCSEC)).as_rotvec() / ARCSEC
    latency = trk.ast1.latency_s if trk.ast1.enabled else trk.ast2.latency_s
    return np.concatenate([du, dv, g.scale_factor_ppm, g.asym_scale_factor_ppm, bias_end, ast2,
                           [latency - tag_error]])


def _bias_and_tag_error(path, tags: dict[int, float]) -> tuple[np.ndarray, float]:
    """The true bias (deg/h) at the last second, and the mean of (tag - true sampling instant)."""
    bias = None
    errors = []
    for record in RunReader(path).records():
        truth = record.truth
        if truth is None:
            continue
        bias = np.asarray(truth.gyro_bias_deg_h, float)
        sample_of = dict(zip(truth.msg_index.tolist(), truth.msg_sample_met.tolist()))
        for seq, index in zip(truth.pull_seq.tolist(), truth.pull_index.tolist()):
            if seq in tags and index in sample_of:
                errors.append(tags[seq] - sample_of[index])
    if bias is None:
        raise ValueError(f"{path}: no truth recorded")
    return bias, float(np.mean(errors)) if errors else 0.0
