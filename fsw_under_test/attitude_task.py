"""The 1 Hz attitude task inside an FSW process: the second's IMU samples and tracker messages in,
FswAttitude + FswAttitudeCov out (AAS 06-086, "Additional Software Changes for Build 4.9").

The algorithms live in fsw_under_test.attitude; this module only steps the estimator on one
major frame's inputs and encodes its AttitudeSecond for the wire.

Hookup, for any FlightSoftware (build47.py and build49.py do exactly this):

    self.attitude = AttitudeTask.build49(params)           # __init__ (or .build47(params))
    # in on_second, once the second's tags are known:
    extra = self.attitude.step(second, ImuSamples(tags, obs.gyro_angle, obs.gyro_valid, rejected),
                               tracker_names, trackers)    # build49: new messages only
    return SecondReport(..., extra=extra)

The tags are the MET this build assigns to each message's sampling instant (Build 4.9: its 1 Hz
corrected tag; Build 4.7: the MET of the pull). Samples with `rejected` set are dropped by the
Build 4.9 estimator (the accumulated angles have no gaps) and replaced by tracker rates by the
Build 4.7 one.

Flight parameters (HIL_FSW_PARAMS, all optional; see EstimatorParams.from_flight_params):
- gyro ground calibration: gyro_misalignment_arcsec (8: du, dv per gyro A-D),
  gyro_scale_factor_ppm (4), gyro_asym_scale_factor_ppm (4); default: nominal axes, no errors;
- gyro noise model: att_arw_deg_rt_h, att_brw_deg_h_rt_h; att_process_noise_factor (Build 4.9: 1);
  build47_process_noise_factor (Build 4.7's formulation error, default 10);
- tracker covariance, variance = raw count * scale + bias per diagonal term:
  trk_cov_scale_rad2 (3), trk_cov_bias_rad2 (3) (the Fig 15 fix is a non-zero bias);
- trk_latency_s: tracker time-tag latency correction, s (default 0.1; 0 = uncorrected);
- ast2_alignment_arcsec (3): ground-calibrated AST2 misalignment, AST2 axes;
- att_chi2_threshold (3 dof, default 25.9), att_reset_after_s (default 50), att_sigma0_arcsec,
  att_bias_sigma0_deg_h, att_min_imu_intervals (tracker-only mode below it), att_misalignment_tau_s.

Wire encoding: a second without an estimate (no tracker seen yet) sends q = (0, 0, 0, 0), which is
not a unit quaternion; NaN marks other missing floats. Covariance: attitude rad^2, bias (deg/h)^2.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from icd.messages import ATT_RESET, ATT_TRACKER_ONLY, QUATERNION_LSB, FswAttitude, FswAttitudeCov, Message
from fsw_under_test.attitude import AttitudeEstimator, AttitudeSecond, EstimatorParams, ImuSamples
from fsw_under_test.attitude.build47_flaws import PROCESS_NOISE_FACTOR, Build47Estimator
from fsw_under_test.attitude.mekf import DEG_H

U8_MAX = 255


@dataclass
class AttitudeTask:
    estimator: AttitudeEstimator

    @classmethod
    def build49(cls, params: dict) -> "AttitudeTask":
        return cls(AttitudeEstimator(EstimatorParams.from_flight_params(params)))

    @classmethod
    def build47(cls, params: dict) -> "AttitudeTask":
        factor = float(params.get("build47_process_noise_factor", PROCESS_NOISE_FACTOR))
        return cls(Build47Estimator(EstimatorParams.from_flight_params(params), noise_factor=factor))

    def set_bias_estimation(self, on: bool) -> None:
        """The ground's bias-estimation command: off zeroes the estimate and holds it there."""
        self.estimator.set_bias_estimation(on)

    def step(self, second: int, samples: ImuSamples, tracker_names: Sequence[str], trackers: np.ndarray) -> list[Message]:
        """Step the filter over the second; the two messages to publish."""
        out = self.estimator.step(second, samples, tracker_names, trackers)
        return list(encode(out, tracker_only=self.estimator.coast is not None))


def encode(out: AttitudeSecond, tracker_only: bool) -> tuple[FswAttitude, FswAttitudeCov]:
    """tracker_only: the estimator is in tracker-only mode (also while coasting without a tracker)."""
    flags = (ATT_RESET if out.reset else 0) | (ATT_TRACKER_ONLY if tracker_only else 0)
    q = out.q.tolist()
    q = tuple(round(v / QUATERNION_LSB) for v in q) if all(map(math.isfinite, q)) else (0, 0, 0, 0)  # as np.rint
    att = FswAttitude(second=out.second, status=int(out.status), flags=flags,
                      accepted=min(out.accepted, U8_MAX), rejected=min(out.rejected, U8_MAX), epoch=float(out.met),
                      q=q, rate=_floats(out.rate), bias=_floats(out.bias_deg_h))
    a0, a1, a2, b0, b1, b2 = out.cov_diag.tolist()
    cov = (a0, a1, a2, b0 / DEG_H ** 2, b1 / DEG_H ** 2, b2 / DEG_H ** 2)
    return att, FswAttitudeCov(second=out.second, cov=cov, innovation=_floats(out.innovation),
                               chi2=float(out.chi2), misalignment=_floats(out.misalignment_arcsec))


def _floats(values: np.ndarray) -> tuple[float, ...]:
    return tuple(np.asarray(values, float).tolist())
