"""MESSENGER G&C Build 4.9 IMU processing (AAS 06-086, "IMU data processing changes for Build 4.9").

50 Hz path: dt from the IMU time tags (rollover handled), rate = dTheta / dt; stale pulls are
ignored, never rejected, and the accumulated angles have no gaps (a skip's dTheta spans 20 ms).

The bench publishes at Sync, so the 50 Hz rates are computed in one batch per second
(fsw_under_test.samples).

1 Hz path: absolute tags in the spacecraft frame (DriftModel below): a 99-message
second after a long run of 100s (101 for a fast IMU) marks a burst start, where the put instants
cross the pulls; the drift period t_CD is trended between burst starts, and between them the put
offset is interpolated linearly (Eq. 1, sign corrected), stepping message to message with the IMU
counts; the nominal latency is subtracted to get the sampling instant. Until t_CD is known the
message is tagged at mid-window.

1 Hz attitude task (fsw_under_test.attitude_task): each new message at its 1 Hz corrected tag,
the Build 4.9 AttitudeEstimator; FswAttitude + FswAttitudeCov published after FswSecond.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from icd.messages import IMU_NOMINAL_LATENCY_S
from fsw_under_test.attitude_task import AttitudeTask
from fsw_under_test.control import ControlTask
from fsw_under_test.imu import ImuUnwrapper, MessageCounter, Observations
from fsw_under_test.runtime import (STATUS_ALIGNED, STATUS_CLOCK_MODEL, STATUS_IMU_OK, FlightSoftware,
                                    SecondReport, fsw_params, main)
from fsw_under_test.samples import CountRates, count_based_samples, new_samples

MESSAGES_PER_S = 100
MESSAGE_PERIOD_S = 0.01
MIN_CLEAN_RUN_S = 30       # a burst start needs this many 100-message seconds before it
PERIODS_TRENDED = 3        # t_CD = mean of the latest periods


@dataclass(frozen=True)
class BurstStart:
    second: int            # the 99 (or 101) second
    met: float             # its end, the major-frame boundary where the clock frames align
    direction: int         # -1: IMU slow (99 first), +1: IMU fast (101 first)
    offset: float          # put MET - IMU time of the message put at the boundary


@dataclass
class DriftModel:
    """Burst starts, the trended drift period, and the put offset a(t) = put MET - IMU time."""
    min_clean_run: int = MIN_CLEAN_RUN_S
    clean_run: int = 0
    starts: list[BurstStart] = field(default_factory=list)
    periods: list[float] = field(default_factory=list)

    def end_second(self, second: int, messages: int, last_imu_time: float) -> BurstStart | None:
        """Feed one second's count and the IMU time of its last message; a new burst start or None."""
        if messages == MESSAGES_PER_S:
            self.clean_run += 1
            return None
        long_run, self.clean_run = self.clean_run >= self.min_clean_run, 0
        if not long_run or abs(messages - MESSAGES_PER_S) != 1:
            return None
        direction = -1 if messages < MESSAGES_PER_S else 1
        # slow: the message just missed at the boundary is the next one; fast: the extra one read
        at_boundary = last_imu_time + (MESSAGE_PERIOD_S if direction < 0 else 0.0)
        return self._add(BurstStart(second, second + 1.0, direction, second + 1.0 - at_boundary))

    def _add(self, start: BurstStart) -> BurstStart | None:
        if self.starts:
            elapsed = start.met - self.starts[-1].met
            # a burst start lost to a link outage shows as a period twice as long
            cycles = round(elapsed / self.drift_period) if self.periods else 1
            if cycles < 1:
                return None                 # too soon after the last one to be a new burst
            self.periods.append(elapsed / cycles)
            # the offset moves one message period per drift period: keep the anchors consistent
            predicted = self.offset(start.met)
            start = BurstStart(start.second, start.met, start.direction, start.offset + MESSAGE_PERIOD_S
                               * round((predicted - start.offset) / MESSAGE_PERIOD_S))
        self.starts.append(start)
        return start

    @property
    def drift_period(self) -> float:
        latest = self.periods[-PERIODS_TRENDED:]
        return sum(latest) / len(latest) if latest else math.nan    # left to right, as np.mean of 3

    @property
    def drift_rate(self) -> float:
        """d(offset)/dt: +0.01/t_CD for a slow IMU (it loses one message period per t_CD)."""
        if not self.periods:
            return math.nan
        return -self.starts[-1].direction * MESSAGE_PERIOD_S / self.drift_period

    @property
    def drift_ppm(self) -> float:
        return -self.drift_rate * 1e6

    @property
    def known(self) -> bool:
        return bool(self.periods)

    def offset(self, met: float | np.ndarray) -> float | np.ndarray:
        """Eq. (1), sign corrected: the put offset interpolated from the last burst start."""
        anchor = self.starts[-1]
        return anchor.offset + self.drift_rate * (met - anchor.met)


class Build49(FlightSoftware):
    name = "build4.9"

    def __init__(self, min_clean_run_s: int = MIN_CLEAN_RUN_S,
                 latency_s: float = IMU_NOMINAL_LATENCY_S, attitude: AttitudeTask | None = None) -> None:
        self.latency = latency_s
        self.attitude = attitude or AttitudeTask.build49({})
        self.unwrapper = ImuUnwrapper()
        self.counter = MessageCounter()
        self.model = DriftModel(min_clean_run=min_clean_run_s)
        self.rates = CountRates()
        self._first_tag = math.nan           # mid-window tag of the message last read new

    def on_second(self, second: int, pulls: np.ndarray, trackers: np.ndarray,
                  tracker_names: Sequence[str]) -> SecondReport:
        obs = self.unwrapper.observe(pulls)
        messages = self.counter.end_second(second, obs)
        aligned = self.counter.exact and abs(messages - MESSAGES_PER_S) == 1
        if self.counter.exact:      # a count guessed across a lost pull must not start a burst
            self.model.end_second(second, messages, float(obs.imu_time[-1]))
        rates, dts = self.rates.rates(obs)
        tags = self.sampling_tags(obs)
        extra = self.attitude.step(second, new_samples(obs, tags), tracker_names, trackers)
        status = (STATUS_IMU_OK if not np.all(np.isnan(rates)) else 0) \
            | (STATUS_CLOCK_MODEL if self.model.known else 0) | (STATUS_ALIGNED if aligned else 0)
        return SecondReport(samples=count_based_samples(obs, rates, dts, tags), messages=messages, status=status,
                            stale=self.unwrapper.stale, skipped=self.unwrapper.skipped, rejected=0,
                            drift_ppm=self.model.drift_ppm, drift_period=self.model.drift_period, extra=extra)

    def sampling_tags(self, obs: Observations) -> np.ndarray:
        """MET of the sampling instant of the message each pull read: from the drift model once
        known, else mid-window of the pull that first read it (a stale pull repeats that tag)."""
        if self.model.known:
            return obs.imu_time + self.model.offset(obs.met) - self.latency
        first = np.where(obs.is_new, obs.met - MESSAGE_PERIOD_S / 2 - self.latency, np.nan)
        latest_new = np.maximum.accumulate(np.where(obs.is_new, np.arange(len(obs)), -1))
        tags = np.where(latest_new >= 0, first[np.maximum(latest_new, 0)], self._first_tag)
        if len(obs) and latest_new[-1] >= 0:
            self._first_tag = float(first[latest_new[-1]])
        return tags


def from_params(params: dict) -> Build49:
    fsw = Build49(min_clean_run_s=int(params.get("min_clean_run_s", MIN_CLEAN_RUN_S)),
                  latency_s=float(params.get("imu_latency_s", IMU_NOMINAL_LATENCY_S)),
                  attitude=AttitudeTask.build49(params))
    fsw.control = ControlTask.for_build(build47=False, params=params)
    return fsw


if __name__ == "__main__":
    main(from_params(fsw_params()))
