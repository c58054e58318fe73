"""Build 4.7's attitude filter (the launch version), as AAS 06-086 describes its flaws:

- process noise an order of magnitude too large (a formulation error): Q x 10, so the chi-square
  gate accepts every valid tracker measurement;
- where IMU samples were rejected (or gyro data are missing) the body rate from successive tracker
  quaternions replaces the gyro rate, and that same tracker data then also updates the filter
  (propagation *and* update, the "erratic filter performance"); there is no tracker-only mode;
- samples are time-tagged with the MET of the pull that read them (a constant 10 ms assumed):
  feed `samples_from_pulls`, one sample per pull, stale ones included.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from fsw_under_test.attitude.estimator import AttitudeEstimator
from fsw_under_test.attitude.params import EstimatorParams
from fsw_under_test.attitude.timeline import ImuSample, Intervals, build_intervals
from fsw_under_test.attitude.tracker_meas import TrackerMeasurement
from fsw_under_test.attitude.tracker_only import tracker_rate

PROCESS_NOISE_FACTOR = 10.0


def samples_from_pulls(pull_met: np.ndarray, gyro_angle: np.ndarray, gyro_valid: np.ndarray,
                       rejected: np.ndarray) -> list[ImuSample]:
    """One sample per pull, tagged with the pull's MET (Build 4.7's time tag)."""
    return [ImuSample(float(t), np.asarray(a, float), np.asarray(v, bool), bool(r))
            for t, a, v, r in zip(pull_met, gyro_angle, gyro_valid, rejected)]


class Build47Estimator(AttitudeEstimator):
    def __init__(self, params: EstimatorParams | None = None, noise_factor: float = PROCESS_NOISE_FACTOR) -> None:
        params = params or EstimatorParams()
        super().__init__(replace(params, process_noise_factor=noise_factor))
        self.tracker_rate_intervals = 0          # intervals propagated on tracker rates since start

    def _usable(self, imu: list[ImuSample]) -> list[ImuSample]:
        return list(imu)                         # rejected samples stay: their intervals get tracker rates

    def _intervals(self, samples: list[ImuSample], valid: list[TrackerMeasurement]) -> Intervals:
        iv = build_intervals(samples, self.p.calibration)
        if not len(iv.start):
            return iv
        rejected_at = {s.met for s in samples if s.rejected}
        bad = ~iv.good | np.array([(a in rejected_at) or (b in rejected_at) for a, b in zip(iv.start, iv.end)])
        history = self._history + valid
        for k in np.flatnonzero(bad):
            rate = self._tracker_rate_at(history, iv.start[k])
            if rate is not None:
                iv.increment[k] = rate * (iv.end[k] - iv.start[k])
                iv.mask[k] = True
                self.tracker_rate_intervals += 1
            else:
                iv.increment[k] = np.nan
        return iv

    @staticmethod
    def _tracker_rate_at(history: list[TrackerMeasurement], met: float) -> np.ndarray | None:
        """Rate from the two latest valid measurements of one tracker at or before met."""
        before = [m for m in history if m.epoch <= met]
        if not before:
            return None
        name = before[-1].name
        return tracker_rate([m for m in before if m.name == name][-2:])

    def _imu_good(self, intervals: Intervals) -> bool:
        return bool(intervals.good.any())        # no tracker-only mode in Build 4.7
