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

import numpy as np

from icd.messages import (SAMPLE_NEW, SAMPLE_RATE_VALID, SAMPLE_REJECTED, SAMPLE_STALE,
                          SAMPLE_TAG_VALID, FswSample, ImuMessage, ImuPull, TrackerMessage)
from fsw_under_test.attitude_task import AttitudeTask
from fsw_under_test.imu import ImuUnwrapper, MessageCounter, PullObservation, body_rates
from fsw_under_test.runtime import STATUS_IMU_OK, FlightSoftware, SecondReport, fsw_params, main

NOMINAL_DT_S = 0.01
DT_TOLERANCE_S = 0.002     # limit check on the computed dt (rejects 0-tags, passes the .0108 pull)
NAN3 = (float("nan"),) * 3


@dataclass(frozen=True)
class Row47:
    """One line of the paper's tables: what G&C computed for one pull."""
    pull_seq: int
    tag: float                  # G&C IMU time tag (0 for a stale message)
    dt: float | None            # G&C computed dt (None on the first row)
    accepted: bool
    rate: np.ndarray | None     # body rate, rad/s, or None
    stale: bool


class Build47(FlightSoftware):
    name = "build4.7"

    def __init__(self, dt_tolerance_s: float = DT_TOLERANCE_S, attitude: AttitudeTask | None = None) -> None:
        self.tolerance = dt_tolerance_s
        self.attitude = attitude or AttitudeTask.build47({})
        self.unwrapper = ImuUnwrapper()
        self.counter = MessageCounter()
        self.rejected = 0
        self.rows: list[Row47] = []          # this second's rows
        self._prev: tuple[Row47, PullObservation] | None = None

    def on_pull(self, pull: ImuPull, imu: ImuMessage) -> None:
        obs = self.unwrapper.observe(pull, imu)
        self.counter.observe(obs)
        row = self.process(obs)
        self.rows.append(row)
        self.attitude.add_sample(obs, obs.met, rejected=not row.accepted)

    def on_tracker(self, tracker: str, msg: TrackerMessage) -> None:
        self.attitude.on_tracker(tracker, msg)

    def process(self, obs: PullObservation) -> Row47:
        stale = not obs.is_new
        tag = 0.0 if stale else obs.met
        dt = None if self._prev is None else tag - self._prev[0].tag
        accepted = dt is None or abs(dt - NOMINAL_DT_S) <= self.tolerance
        rate = None
        if accepted and self._prev is not None and self._prev[0].accepted:
            prev_obs = self._prev[1]
            rate = body_rates(obs.gyro_angle - prev_obs.gyro_angle, NOMINAL_DT_S,
                              obs.gyro_valid & prev_obs.gyro_valid)[0]
            rate = None if np.isnan(rate[0]) else rate
        row = Row47(obs.pull_seq, tag, dt, accepted, rate, stale)
        self.rejected += not accepted
        self._prev = (row, obs)
        return row

    def end_of_second(self, second: int) -> SecondReport:
        samples = [self._sample(row) for row in self.rows]
        any_rate = any(row.rate is not None for row in self.rows)
        self.rows = []
        return SecondReport(samples=samples, messages=self.counter.end_second(second),
                            status=STATUS_IMU_OK if any_rate else 0, stale=self.unwrapper.stale,
                            skipped=0, rejected=self.rejected, extra=self.attitude.end_of_second(second))

    @staticmethod
    def _sample(row: Row47) -> FswSample:
        flags = (SAMPLE_STALE if row.stale else SAMPLE_NEW) | (0 if row.accepted else SAMPLE_REJECTED)
        flags |= SAMPLE_TAG_VALID if row.tag != 0.0 else 0
        if row.rate is not None:
            flags |= SAMPLE_RATE_VALID
        rate = NAN3 if row.rate is None else tuple(float(x) for x in row.rate)
        dt = NOMINAL_DT_S if row.rate is not None else float("nan")
        return FswSample(pull_seq=row.pull_seq, flags=flags, n_skipped=0, time_tag=row.tag, dt=dt, rate=rate)


def from_params(params: dict) -> Build47:
    return Build47(dt_tolerance_s=float(params.get("dt_tolerance_s", DT_TOLERANCE_S)),
                   attitude=AttitudeTask.build47(params))


if __name__ == "__main__":
    main(from_params(fsw_params()))
