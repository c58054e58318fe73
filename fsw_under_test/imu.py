"""IMU bookkeeping shared by every FSW build: turns each bus pull into an unwrapped observation.

The S-SIRU time tag and its gyro / dV counters are 16-bit and wrap (the tag every 0.262 s), so
every step is taken modulo 2**16 and the wrap count is chosen from what is physically expected:
the MET elapsed since the last pull for the tag, the last increment rate for the counters.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fsw_under_test.attitude.gyro_rates import GyroCalibration, body_increments
from icd.messages import (ACCEL_LSB_M_S, ACCEL_VALID_BITS, COUNTER_MODULUS, GYRO_LSB_RAD,
                          GYRO_VALID_BITS, IMU_COUNTS_PER_MESSAGE, IMU_COUNTS_PER_S, SAMPLE_NEW,
                          SAMPLE_RATE_VALID, SAMPLE_SKIPPED, SAMPLE_STALE, SAMPLE_TAG_VALID,
                          TIME_TAG_MODULUS, FswSample, ImuMessage, ImuPull)

MINOR_FRAME_S = 0.01              # one pull per minor frame
END_OF_SECOND_MARGIN_S = 0.005    # the second's last pull is at MET n + 1.00 (+ jitter)


@dataclass(frozen=True, slots=True)
class PullObservation:
    pull_seq: int
    met: float                # MET of the pull as the FC read it
    is_new: bool              # a message not seen at the previous pull
    n_skipped: int            # messages the bus missed before it (time tag step, less lost pulls)
    time_tag: int             # raw 16-bit
    imu_time: float           # unwrapped IMU clock seconds of the message (count / 250,000)
    gyro_angle: np.ndarray    # (4,) unwrapped accumulated angles, rad
    delta_v: np.ndarray       # (4,) unwrapped accumulated dV, m/s
    gyro_valid: np.ndarray    # (4,) bool
    accel_valid: np.ndarray   # (4,) bool


def _bits(status: int, bits: tuple[int, ...]) -> np.ndarray:
    return np.array([bool(status & b) for b in bits])


def unwrap_step(raw_step: np.ndarray, expected: np.ndarray, modulus: int) -> np.ndarray:
    """The steps congruent to raw_step (mod modulus) nearest the expected steps."""
    return raw_step + modulus * np.round((expected - raw_step) / modulus)


def unwrap_tag_step(raw_step: int, expected: float) -> int:
    """Scalar unwrap_step for the time tag (plain ints: this runs at every pull)."""
    return raw_step + TIME_TAG_MODULUS * round((expected - raw_step) / TIME_TAG_MODULUS)


class ImuUnwrapper:
    """Keeps the previous message; counts stale pulls and skipped messages since start."""

    def __init__(self) -> None:
        self.stale = 0
        self.skipped = 0
        self._last: PullObservation | None = None
        self._count = 0                          # unwrapped IMU time-tag count
        self._gyro_counts = np.zeros(4)          # unwrapped counters
        self._accel_counts = np.zeros(4)
        self._gyro_per_count = np.zeros(4)       # last counter increment per IMU clock count
        self._accel_per_count = np.zeros(4)
        self._raw_gyro = np.zeros(4, np.int64)
        self._raw_accel = np.zeros(4, np.int64)

    def observe(self, pull: ImuPull, imu: ImuMessage) -> PullObservation:
        raw_gyro = np.array(imu.gyro, np.int64)
        raw_accel = np.array(imu.accel, np.int64)
        if self._last is None:
            self._first(imu, raw_gyro, raw_accel)
            is_new, n_skipped = True, 0
        else:
            expected = (pull.met - self._last.met) * IMU_COUNTS_PER_S
            step = unwrap_tag_step((imu.time_tag - self._last.time_tag) % TIME_TAG_MODULUS, expected)
            is_new = step != 0
            # a pull lost on the link read (about) one message: not a message the bus missed
            lost_pulls = max(round((pull.met - self._last.met) / MINOR_FRAME_S) - 1, 0)
            n_skipped = max(round(step / IMU_COUNTS_PER_MESSAGE) - 1 - lost_pulls, 0) if is_new else 0
            if is_new:
                self._advance(step, raw_gyro, raw_accel)
            self.stale += not is_new
            self.skipped += n_skipped
        obs = PullObservation(
            pull_seq=pull.pull_seq, met=pull.met, is_new=is_new, n_skipped=n_skipped,
            time_tag=imu.time_tag, imu_time=self._count / IMU_COUNTS_PER_S,
            gyro_angle=self._gyro_counts * GYRO_LSB_RAD, delta_v=self._accel_counts * ACCEL_LSB_M_S,
            gyro_valid=_bits(imu.status, GYRO_VALID_BITS), accel_valid=_bits(imu.status, ACCEL_VALID_BITS))
        self._last = obs
        return obs

    def _first(self, imu: ImuMessage, raw_gyro: np.ndarray, raw_accel: np.ndarray) -> None:
        self._count = imu.time_tag
        self._gyro_counts = raw_gyro.astype(float)
        self._accel_counts = raw_accel.astype(float)
        self._raw_gyro, self._raw_accel = raw_gyro, raw_accel

    def _advance(self, step: int, raw_gyro: np.ndarray, raw_accel: np.ndarray) -> None:
        """Counters advance by the increment nearest the last rate times the clock step."""
        d_gyro = unwrap_step((raw_gyro - self._raw_gyro) % COUNTER_MODULUS,
                             self._gyro_per_count * step, COUNTER_MODULUS)
        d_accel = unwrap_step((raw_accel - self._raw_accel) % COUNTER_MODULUS,
                              self._accel_per_count * step, COUNTER_MODULUS)
        self._count += step
        self._gyro_counts = self._gyro_counts + d_gyro
        self._accel_counts = self._accel_counts + d_accel
        self._gyro_per_count, self._accel_per_count = d_gyro / step, d_accel / step
        self._raw_gyro, self._raw_accel = raw_gyro, raw_accel


class MessageCounter:
    """Messages put per spacecraft second, the paper's way: the index of the message read at this
    second's last pull minus the previous second's, from the unwrapped time tags. When the last
    pull of a second was lost on the link, one message per missing window is assumed and the
    count (and the next second's) is flagged inexact."""

    def __init__(self) -> None:
        self.exact = False
        self._first: float | None = None      # IMU time of this second's first message
        self._last: PullObservation | None = None
        self._previous_end: float | None = None
        self._previous_exact = False

    def observe(self, obs: PullObservation) -> None:
        if self._first is None:
            self._first = obs.imu_time
        self._last = obs

    def end_second(self, second: int) -> int:
        """Second `second`'s count; the very first second (no previous end) counts its own span."""
        if self._last is None:
            self.exact = self._previous_exact = False
            return 0
        missing = max(round((second + 1.0 - self._last.met) / MINOR_FRAME_S), 0)
        end = self._last.imu_time + missing * IMU_COUNTS_PER_MESSAGE / IMU_COUNTS_PER_S
        start = self._previous_end
        if start is None:
            start = self._first - IMU_COUNTS_PER_MESSAGE / IMU_COUNTS_PER_S
        ended = self._last.met >= second + 1.0 - END_OF_SECOND_MARGIN_S
        self.exact = ended and self._previous_exact
        count = round((end - start) * IMU_COUNTS_PER_S / IMU_COUNTS_PER_MESSAGE)
        self._previous_end, self._previous_exact, self._first = end, ended, None
        return count


def body_rates(d_angle: np.ndarray, dt: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Least-squares body rates (n, 3) from gyro angle increments (n, 4) over dt (n,), using the
    gyros valid (n, 4) in both messages, on the nominal axes; NaN rows where fewer than 3 are valid."""
    return body_increments(d_angle, valid, NOMINAL_GYROS) / np.reshape(dt, (-1, 1))


NOMINAL_GYROS = GyroCalibration()   # the 50 Hz path uses the nominal axes, as the paper's rates do


class SecondPulls:
    """One second's pull observations, each new message paired with the new one before it:
    the count-based 50 Hz path (Build 4.9 and ours). No gaps: a skip's dTheta spans its dt."""

    def __init__(self) -> None:
        self.observations: list[PullObservation] = []
        self.previous: list[PullObservation | None] = []   # last new message before each new one
        self._last_new: PullObservation | None = None

    def add(self, obs: PullObservation) -> None:
        self.observations.append(obs)
        self.previous.append(self._last_new if obs.is_new else None)
        if obs.is_new:
            self._last_new = obs

    def clear(self) -> None:
        """Start the next second (the last new message is kept: it pairs with the next one)."""
        self.observations, self.previous = [], []

    def rates(self) -> tuple[np.ndarray, np.ndarray]:
        """Body rates (n, 3) and IMU-clock dt (n,) of the pulls; NaN where stale or first."""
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


def count_based_sample(obs: PullObservation, rate: np.ndarray, dt: float, tag: float) -> FswSample:
    """FSW_SAMPLE of the 50 Hz path: stale pulls carry no rate and are never rejected."""
    valid = not np.isnan(rate[0])
    flags = (SAMPLE_NEW if obs.is_new else SAMPLE_STALE) | SAMPLE_TAG_VALID
    flags |= (SAMPLE_SKIPPED if obs.n_skipped else 0) | (SAMPLE_RATE_VALID if valid else 0)
    return FswSample(pull_seq=obs.pull_seq, flags=flags, n_skipped=min(obs.n_skipped, 255),
                     time_tag=tag, dt=float(dt) if valid else math.nan, rate=tuple(float(x) for x in rate))
