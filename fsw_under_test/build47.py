"""MESSENGER G&C Build 4.7 IMU processing, faithful to its defects (AAS 06-086, Tables 1 and 2).

- Time tag = MET at the pull (10 ms spacing assumed); a stale message gets time tag 0.
- dt = this tag - previous row's tag; the dt limit check rejects |dt - 0.01| > tolerance, so a
  stale sample and the one after it are both rejected.
- No retention of the last good angles: a rate needs this sample and the previous one accepted.
- Rate = dTheta / 0.01 s, whatever the IMU clock says: a skipped message doubles the rate.
- Build 4.7 had a stale count but no skip detection: skipped is always 0, n_skipped never set.
- 1 Hz attitude task (fsw_under_test.attitude_task): every pull's message at the pull's MET, stale
  ones included, with the dt check's rejections; the Build47Estimator (process noise x 10,
  tracker rates over rejected samples for propagation and update, no tracker-only mode).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from icd.messages import SAMPLE_NEW, SAMPLE_RATE_VALID, SAMPLE_REJECTED, SAMPLE_STALE, SAMPLE_TAG_VALID
from fsw_under_test.attitude import ImuSamples
from fsw_under_test.attitude_task import AttitudeTask
from fsw_under_test.control import ControlTask
from fsw_under_test.imu import ImuUnwrapper, MessageCounter, Observations, pairwise, steps
from fsw_under_test.runtime import STATUS_IMU_OK, FlightSoftware, SecondReport, fsw_params, main
from fsw_under_test.samples import body_rates, sample_records

NOMINAL_DT_S = 0.01
DT_TOLERANCE_S = 0.002     # limit check on the computed dt (rejects 0-tags, passes the .0108 pull)


@dataclass(frozen=True)
class Rows47:
    """Lines of the paper's tables: what G&C computed for each pull of a second."""
    pull_seq: np.ndarray
    tag: np.ndarray             # G&C IMU time tag (0 for a stale message)
    dt: np.ndarray              # G&C computed dt (NaN on the run's first row)
    accepted: np.ndarray        # bool
    rate: np.ndarray            # (n, 3) body rate, rad/s (NaN rows: none)
    stale: np.ndarray           # bool

    @property
    def rated(self) -> np.ndarray:
        return ~np.isnan(self.rate[:, 0])


class Build47(FlightSoftware):
    name = "build4.7"

    def __init__(self, dt_tolerance_s: float = DT_TOLERANCE_S, attitude: AttitudeTask | None = None) -> None:
        self.tolerance = dt_tolerance_s
        self.attitude = attitude or AttitudeTask.build47({})
        self.unwrapper = ImuUnwrapper()
        self.counter = MessageCounter()
        self.rejected = 0
        self.rows: Rows47 | None = None          # the latest second's rows
        self._prev: tuple[float, bool, np.ndarray, np.ndarray] | None = None   # tag, accepted, angles, valid

    def on_second(self, second: int, pulls: np.ndarray, trackers: np.ndarray,
                  tracker_names: Sequence[str]) -> SecondReport:
        obs = self.unwrapper.observe(pulls)
        rows = self.rows = self.process(obs)
        extra = self.attitude.step(second, ImuSamples(obs.met, obs.gyro_angle, obs.gyro_valid, ~rows.accepted),
                                   tracker_names, trackers)
        return SecondReport(samples=self.samples(rows), messages=self.counter.end_second(second, obs),
                            status=STATUS_IMU_OK if rows.rated.any() else 0, stale=self.unwrapper.stale,
                            skipped=0, rejected=self.rejected, extra=extra)

    def process(self, obs: Observations) -> Rows47:
        """The tables' rows of a second's observations (the previous row carried across seconds)."""
        stale = ~obs.is_new
        tag = np.where(stale, 0.0, obs.met)
        if not len(obs):
            return Rows47(obs.pull_seq, tag, tag, stale, np.zeros((0, 3)), stale)
        if self._prev is None:                   # the run's first row: no dt (NaN), so accepted; no rate
            self._prev = (np.nan, False, obs.gyro_angle[0], obs.gyro_valid[0])
        p_tag, p_accepted, p_angle, p_valid = self._prev
        dt = steps(tag, p_tag)
        accepted = np.isnan(dt) | (np.abs(dt - NOMINAL_DT_S) <= self.tolerance)
        both = pairwise(np.logical_and, accepted, p_accepted)
        rate = self._rates(both, steps(obs.gyro_angle, p_angle), pairwise(np.logical_and, obs.gyro_valid, p_valid))
        self.rejected += int(np.count_nonzero(~accepted))
        self._prev = (float(tag[-1]), bool(accepted[-1]), obs.gyro_angle[-1], obs.gyro_valid[-1])
        return Rows47(obs.pull_seq, tag, dt, accepted, rate, stale)

    @staticmethod
    def _rates(both: np.ndarray, d_angle: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Rates of the rows accepted with their previous one, NaN elsewhere."""
        if both.all():
            return body_rates(d_angle, NOMINAL_DT_S, valid)
        rate = np.full((len(both), 3), np.nan)
        if both.any():
            rate[both] = body_rates(d_angle[both], NOMINAL_DT_S, valid[both])
        return rate

    @staticmethod
    def samples(rows: Rows47) -> np.ndarray:
        rated = rows.rated
        flags = np.where(rows.stale, SAMPLE_STALE, SAMPLE_NEW) | np.where(rows.accepted, 0, SAMPLE_REJECTED) \
            | np.where(rows.tag != 0.0, SAMPLE_TAG_VALID, 0) | np.where(rated, SAMPLE_RATE_VALID, 0)
        return sample_records(rows.pull_seq, flags, 0, rows.tag, np.where(rated, NOMINAL_DT_S, np.nan), rows.rate)


def from_params(params: dict) -> Build47:
    fsw = Build47(dt_tolerance_s=float(params.get("dt_tolerance_s", DT_TOLERANCE_S)),
                  attitude=AttitudeTask.build47(params))
    fsw.control = ControlTask.for_build(build47=True, params=params)
    return fsw


if __name__ == "__main__":
    main(from_params(fsw_params()))
