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
  one sample per pull, stale ones included.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from fsw_under_test.attitude import mat3
from fsw_under_test.attitude.estimator import AttitudeEstimator
from fsw_under_test.attitude.mekf import Mekf
from fsw_under_test.attitude.params import EstimatorParams
from fsw_under_test.attitude.timeline import ImuSamples, Intervals, Timeline, build_intervals
from fsw_under_test.attitude.tracker_meas import Measurements
from fsw_under_test.attitude.tracker_only import RATE_WINDOW_S, WINDOW_TOLERANCE_S, rate_slope

PROCESS_NOISE_FACTOR = 10.0


class Build47Estimator(AttitudeEstimator):
    def __init__(self, params: EstimatorParams | None = None, noise_factor: float = PROCESS_NOISE_FACTOR) -> None:
        params = params or EstimatorParams()
        super().__init__(replace(params, process_noise_factor=noise_factor))
        self.tracker_rate_intervals = 0          # intervals propagated on tracker rates since start
        self._bridged = (np.zeros(0), np.zeros(0), np.zeros((0, 3, 3)))   # start, end, rate covariance

    def _usable(self, imu: ImuSamples) -> ImuSamples:
        return imu                               # rejected samples stay: their intervals get tracker rates

    def _intervals(self, samples: ImuSamples, valid: Measurements) -> Intervals:
        iv = build_intervals(samples, self.p.calibration)
        self._bridged = (np.zeros(0), np.zeros(0), np.zeros((0, 3, 3)))
        if not len(iv.start):
            return iv
        bad = ~iv.good
        if samples.rejected.any():
            rejected_at = samples.met[samples.rejected]
            bad |= _is_in(iv.start, rejected_at) | _is_in(iv.end, rejected_at)
        bad = np.flatnonzero(bad)
        if not len(bad):
            return iv
        rate, cov = self.tracker_rates_at(self._history.then(valid), iv.start[bad])
        sub = np.isfinite(rate[:, 0])
        k = bad[sub]
        iv.increment[bad] = np.nan
        iv.increment[k] = rate[sub] * (iv.end[k] - iv.start[k])[:, None]
        iv.mask[k] = True
        self._bridged = (iv.start[k], iv.end[k], cov[sub])
        self.tracker_rate_intervals += len(k)
        return iv

    @staticmethod
    def tracker_rates_at(history: Measurements, mets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per MET, (rate (3,), its covariance (3, 3)): the least-squares slope over the last second's
        valid measurements of the latest tracker at or before it; NaN rows with fewer than two."""
        rate, cov = np.full((len(mets), 3), np.nan), np.full((len(mets), 3, 3), np.nan)
        if not len(history):
            return rate, cov
        t = history.epoch
        before = t[None, :] <= np.asarray(mets)[:, None]
        last = len(t) - 1 - np.argmax(before[:, ::-1], axis=1)
        window = before & (history.name[None, :] == history.name[last][:, None]) \
            & (t[None, :] > (t[last] - RATE_WINDOW_S - WINDOW_TOLERANCE_S)[:, None])
        for at in _same_rows(window):            # one fit per distinct window
            rows = window[at[0]]
            if np.count_nonzero(rows) >= 2:
                rate[at] = rate_slope(t[rows], history.q[rows])
                cov[at] = history.r[np.flatnonzero(rows)[-1]] / float(np.sum((t[rows] - t[rows].mean()) ** 2))
        return rate, cov

    def _propagate(self, tl: Timeline, t: float, f: Mekf | None = None) -> None:
        f = f or self.filter
        t0 = f.met
        super()._propagate(tl, t, f)
        start, end, cov = self._bridged
        if not len(start):
            return
        overlap = np.minimum(end, t) - np.maximum(start, t0)
        if np.any(overlap > 0):
            dt, c = overlap[overlap > 0], cov[overlap > 0]
            bridged = float(dt.sum())
            extra = bridged ** 2 * (np.tensordot(dt, c, axes=1) / bridged)
            f.cov = f.cov._replace(a=mat3.add(f.cov.a, tuple(extra.ravel().tolist())))

    def _imu_good(self, intervals: Intervals) -> bool:
        return bool(intervals.good.any())        # no tracker-only mode in Build 4.7


def _same_rows(rows: np.ndarray) -> list[list[int]]:
    """Indices of equal rows of a bool matrix, grouped (np.unique(axis=0) costs ~100 us)."""
    groups: dict[bytes, list[int]] = {}
    for i, key in enumerate(np.packbits(rows, axis=1)):
        groups.setdefault(key.tobytes(), []).append(i)
    return list(groups.values())


def _is_in(x: np.ndarray, values: np.ndarray) -> np.ndarray:
    """np.isin for a handful of values (a comparison table: np.isin sorts)."""
    return (x[:, None] == values[None, :]).any(axis=1)
