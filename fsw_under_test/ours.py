"""Our IMU processing: Build 4.9's 50 Hz path, time tags from the window-bracket fit.

50 Hz path (as Build 4.9): dt from the IMU time tags, rate = dTheta / dt from the valid gyros;
stale pulls carry no rate and are never rejected; a skip's dTheta spans its longer dt.
1 Hz path: every pull's constraint goes into fsw_under_test.clock_fit.WindowBracketFit; at Sync
the fit is updated and each message read this second is tagged with the fitted MET of its
sampling instant (causal: nothing after Sync(n) can change the tags of second n); the tags carry
SAMPLE_TAG_VALID only while the fit is trusted (WindowBracketFit.tag_valid: its tag 1-sigma below
10 us with two bursts in the window).
Run as `python -m fsw_under_test.ours`; flight parameters (HIL_FSW_PARAMS) may set any
FitConfig field, and `imu_latency_s` as for Build 4.9.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from fsw_under_test.attitude_task import AttitudeTask
from fsw_under_test.control import ControlTask
from fsw_under_test.clock_fit import FitConfig, WindowBracketFit
from fsw_under_test.imu import ImuUnwrapper, MessageCounter
from fsw_under_test.runtime import (STATUS_ALIGNED, STATUS_CLOCK_MODEL, STATUS_IMU_OK, FlightSoftware,
                                    SecondReport, fsw_params, main)
from fsw_under_test.samples import CountRates, count_based_samples, new_samples

MESSAGES_PER_S = 100


class Ours(FlightSoftware):
    name = "ours"

    def __init__(self, config: FitConfig = FitConfig(), attitude: AttitudeTask | None = None) -> None:
        self.unwrapper = ImuUnwrapper()
        self.counter = MessageCounter()
        self.fit = WindowBracketFit(config)
        self.rates = CountRates()
        self.attitude = attitude or AttitudeTask.build49({})

    def on_second(self, second: int, pulls: np.ndarray, trackers: np.ndarray,
                  tracker_names: Sequence[str]) -> SecondReport:
        obs = self.unwrapper.observe(pulls)
        messages = self.counter.end_second(second, obs)
        self.fit.observe(obs.met, obs.imu_time, obs.is_new, obs.n_skipped)
        self.fit.update()
        rates, dts = self.rates.rates(obs)
        tags = np.atleast_1d(self.fit.met_of(obs.imu_time))
        extra = self.attitude.step(second, new_samples(obs, tags), tracker_names, trackers)
        calibrated = self.fit.calibrated
        aligned = self.counter.exact and abs(messages - MESSAGES_PER_S) == 1
        status = (STATUS_IMU_OK if not np.all(np.isnan(rates)) else 0) \
            | (STATUS_CLOCK_MODEL if calibrated else 0) | (STATUS_ALIGNED if aligned else 0)
        # SAMPLE_TAG_VALID only while the fit is trusted (fit.tag_valid); before lock-in and in long
        # coasts the tag is still sent, and the attitude task above uses it as before
        samples = count_based_samples(obs, rates, dts, tags, tag_valid=self.fit.tag_valid)
        return SecondReport(samples=samples, messages=messages, status=status,
                            stale=self.unwrapper.stale, skipped=self.unwrapper.skipped, rejected=0,
                            drift_ppm=self.fit.rate_error_ppm if calibrated else math.nan,
                            drift_period=self.fit.drift_period_s if calibrated else math.nan, extra=extra)


def config_from_params(params: dict) -> FitConfig:
    """FitConfig with the flight parameters that name its fields (and imu_latency_s) applied."""
    names = {f.name: f.type for f in dataclasses.fields(FitConfig)}
    values = {k: (int(v) if names[k] == "int" else float(v)) for k, v in params.items() if k in names}
    if "imu_latency_s" in params:
        values["latency_s"] = float(params["imu_latency_s"])
    return FitConfig(**values)


if __name__ == "__main__":
    params = fsw_params()
    fsw = Ours(config_from_params(params), AttitudeTask.build49(params))
    fsw.control = ControlTask.for_build(build47=False, params=params)
    main(fsw)
