"""1 Hz attitude estimation of the FSW under test (AAS 06-086, Build 4.9), as pure algorithms.

- gyro_rates: body angle increments from the four skewed gyros (least squares, >= 3 valid).
- mekf: multiplicative EKF, attitude-error + gyro-bias states, standard gyro noise model.
- tracker_meas: TrackerMessage records -> body-frame attitude measurements with covariance and epoch.
- quat: the quaternion kernel (scipy Rotation's formulas on plain floats and on row batches).
- increments: composition sums of gyro increments for any bias, O(1) per filter step.
- timeline: one second's IMU samples as piecewise-constant-rate intervals, sliced between epochs.
- estimator: the 1 Hz task (gating, reset, tracker-only mode, status flag).
- misalignment: AST2-vs-AST1 relative alignment by low-pass filtering q_err.
- build47_flaws: the launch version's filter (too much process noise, tracker rates, MET tags).
"""
from fsw_under_test.attitude.estimator import AttitudeEstimator, AttitudeSecond, EstimatorParams, Status
from fsw_under_test.attitude.timeline import ImuSamples

__all__ = ["AttitudeEstimator", "AttitudeSecond", "EstimatorParams", "ImuSamples", "Status"]
