"""Build 4.7's attitude filter (the launch version), as AAS 06-086 describes its flaws:

- process noise an order of magnitude too large (a formulation error): 10 x the gyro model's
  (ARW/BRW) Q that Build 4.9 uses, so the chi-square gate accepts every valid tracker measurement;
- where IMU samples were rejected (or gyro data are missing) the body rate from the tracker
  replaces the gyro rate: the least-squares slope of one tracker's quaternions over the last
  second (tracker_only.tracker_rate). That same tracker data then also updates the filter
  (propagation *and* update, the "erratic filter performance"): the filter takes the substituted
  rate's noise as process noise over the bridged time, (bridged duration)^2 x the slope's
  covariance R / sum (t - t_mean)^2, fully correlated since neighbouring intervals share the
  same quaternions, but ignores its correlation with the update; there is no tracker-only mode;
- samples are time-tagged with the MET of the pull that read them (a constant 10 ms assumed):
  feed `samples_from_pulls`, one sample per pull, stale ones included.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from fsw_under_test.attitude.estimator import AttitudeEstimator
from fsw_under_test.attitude.mekf import Mekf
from fsw_under_test.attitude.params import EstimatorParams
from fsw_under_test.attitude.timeline import ImuSample, Intervals, build_intervals
from fsw_under_test.attitude.tracker_meas import TrackerMeasurement
from fsw_under_test.attitude.tracker_only import RATE_WINDOW_S, tracker_rate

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
        self._bridged: list[tuple[float, float, np.ndarray]] = []   # (start, end, rate covariance)

    def _usable(self, imu: list[ImuSample]) -> list[ImuSample]:
        return list(imu)                         # rejected samples stay: their intervals get tracker rates

    def _intervals(self, samples: list[ImuSample], valid: list[TrackerMeasurement]) -> Intervals:
        iv = build_intervals(samples, self.p.calibration)
        if not len(iv.start):
            return iv
        rejected_at = {s.met for s in samples if s.rejected}
        bad = ~iv.good | np.array([(a in rejected_at) or (b in rejected_at) for a, b in zip(iv.start, iv.end)])
        history, self._bridged = self._history + valid, []
        for k in np.flatnonzero(bad):
            sub = self._tracker_rate_at(history, iv.start[k])
            if sub is not None:
                iv.increment[k] = sub[0] * (iv.end[k] - iv.start[k])
                iv.mask[k] = True
                self._bridged.append((float(iv.start[k]), float(iv.end[k]), sub[1]))
                self.tracker_rate_intervals += 1
            else:
                iv.increment[k] = np.nan
        return iv

    @staticmethod
    def _tracker_rate_at(history: list[TrackerMeasurement], met: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(rate, its covariance): least-squares slope over the last second's valid measurements
        of the latest tracker at or before met; None with fewer than two."""
        before = [m for m in history if m.epoch <= met]
        if not before:
            return None
        last = before[-1]
        window = [m for m in before if m.name == last.name and m.epoch > last.epoch - RATE_WINDOW_S - 1e-6]
        rate = tracker_rate(window)
        if rate is None:
            return None
        t = np.array([m.epoch for m in window])
        return rate, last.r / float(np.sum((t - t.mean()) ** 2))

    def _propagate(self, iv: Intervals, t: float, f: Mekf | None = None) -> None:
        f = f or self.filter
        t0 = f.met
        super()._propagate(iv, t, f)
        overlap = [(min(e, t) - max(s, t0), c) for s, e, c in self._bridged if min(e, t) > max(s, t0)]
        if overlap:
            bridged = sum(dt for dt, _ in overlap)
            cov = sum(dt * c for dt, c in overlap) / bridged
            f.P[:3, :3] += bridged ** 2 * cov

    def _imu_good(self, intervals: Intervals) -> bool:
        return bool(intervals.good.any())        # no tracker-only mode in Build 4.7
