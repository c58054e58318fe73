"""Our IMU processing: Build 4.9's 50 Hz path, time tags from the window-bracket fit.

50 Hz path (as Build 4.9): dt from the IMU time tags, rate = dTheta / dt from the valid gyros;
stale pulls carry no rate and are never rejected; a skip's dTheta spans its longer dt.
1 Hz path: every pull's constraint goes into fsw_under_test.clock_fit.WindowBracketFit; at Sync
the fit is updated and each message read this second is tagged with the fitted MET of its
sampling instant (causal: nothing after Sync(n) can change the tags of second n).
Run as `python -m fsw_under_test.ours`; flight parameters (HIL_FSW_PARAMS) may set any
FitConfig field, and `imu_latency_s` as for Build 4.9.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from icd.messages import (SAMPLE_NEW, SAMPLE_RATE_VALID, SAMPLE_SKIPPED, SAMPLE_STALE, SAMPLE_TAG_VALID,
                          FswSample, ImuMessage, ImuPull)
from fsw_under_test.clock_fit import FitConfig, WindowBracketFit
from fsw_under_test.imu import ImuUnwrapper, MessageCounter, PullObservation, body_rates
from fsw_under_test.runtime import (STATUS_ALIGNED, STATUS_CLOCK_MODEL, STATUS_IMU_OK, FlightSoftware,
                                    SecondReport, fsw_params, main)

MESSAGES_PER_S = 100


class Ours(FlightSoftware):
    name = "ours"

    def __init__(self, config: FitConfig = FitConfig()) -> None:
        self.unwrapper = ImuUnwrapper()
        self.counter = MessageCounter()
        self.fit = WindowBracketFit(config)
        self.observations: list[PullObservation] = []
        self.previous: list[PullObservation | None] = []   # last new message before each new one
        self._last_new: PullObservation | None = None

    def on_pull(self, pull: ImuPull, imu: ImuMessage) -> None:
        obs = self.unwrapper.observe(pull, imu)
        self.counter.observe(obs)
        self.fit.observe(obs.met, obs.imu_time, obs.is_new, obs.n_skipped)
        self.observations.append(obs)
        self.previous.append(self._last_new if obs.is_new else None)
        if obs.is_new:
            self._last_new = obs

    def rates(self) -> tuple[np.ndarray, np.ndarray]:
        """Body rates (n, 3) and IMU-clock dt (n,) of this second's pulls; NaN for stale pulls."""
        n = len(self.observations)
        rates, dts = np.full((n, 3), np.nan), np.full(n, np.nan)
        rows = [i for i, prev in enumerate(self.previous) if prev is not None]
        if rows:
            now = [self.observations[i] for i in rows]
            before = [self.previous[i] for i in rows]
            dts[rows] = [a.imu_time - b.imu_time for a, b in zip(now, before)]
            d_angle = np.array([a.gyro_angle - b.gyro_angle for a, b in zip(now, before)])
            valid = np.array([a.gyro_valid & b.gyro_valid for a, b in zip(now, before)])
            rates[rows] = body_rates(d_angle, dts[rows], valid)
        return rates, dts

    def end_of_second(self, second: int) -> SecondReport:
        messages = self.counter.end_second(second)
        self.fit.update()
        rates, dts = self.rates()
        tags = self.fit.met_of(np.array([obs.imu_time for obs in self.observations]))
        samples = [self._sample(obs, rate, dt, float(tag))
                   for obs, rate, dt, tag in zip(self.observations, rates, dts, np.atleast_1d(tags))]
        calibrated = self.fit.calibrated
        aligned = self.counter.exact and abs(messages - MESSAGES_PER_S) == 1
        status = (STATUS_IMU_OK if not np.all(np.isnan(rates)) else 0) \
            | (STATUS_CLOCK_MODEL if calibrated else 0) | (STATUS_ALIGNED if aligned else 0)
        self.observations, self.previous = [], []
        return SecondReport(samples=samples, messages=messages, status=status, stale=self.unwrapper.stale,
                            skipped=self.unwrapper.skipped, rejected=0,
                            drift_ppm=self.fit.rate_error_ppm if calibrated else math.nan,
                            drift_period=self.fit.drift_period_s if calibrated else math.nan)

    @staticmethod
    def _sample(obs: PullObservation, rate: np.ndarray, dt: float, tag: float) -> FswSample:
        valid = not np.isnan(rate[0])
        flags = (SAMPLE_NEW if obs.is_new else SAMPLE_STALE) | SAMPLE_TAG_VALID
        flags |= (SAMPLE_SKIPPED if obs.n_skipped else 0) | (SAMPLE_RATE_VALID if valid else 0)
        return FswSample(pull_seq=obs.pull_seq, flags=flags, n_skipped=min(obs.n_skipped, 255),
                         time_tag=tag, dt=float(dt) if valid else math.nan,
                         rate=tuple(float(x) for x in rate))


def config_from_params(params: dict) -> FitConfig:
    """FitConfig with the flight parameters that name its fields (and imu_latency_s) applied."""
    names = {f.name: f.type for f in dataclasses.fields(FitConfig)}
    values = {k: (int(v) if names[k] == "int" else float(v)) for k, v in params.items() if k in names}
    if "imu_latency_s" in params:
        values["latency_s"] = float(params["imu_latency_s"])
    return FitConfig(**values)


if __name__ == "__main__":
    main(Ours(config_from_params(fsw_params())))
