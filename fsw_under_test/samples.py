"""The count-based 50 Hz path (Build 4.9 and ours) and the second's FSW_SAMPLE records.

Each new message is paired with the new one before it (carried across seconds): dt from the IMU
time tags, rate = dTheta / dt from the gyros valid in both; no gaps, a skip's dTheta spans its dt.
Stale pulls carry no rate and are never rejected.
"""
from __future__ import annotations

import numpy as np

from fsw_under_test.attitude import ImuSamples
from fsw_under_test.attitude.gyro_rates import GyroCalibration, body_increments
from fsw_under_test.imu import Observations, pairwise, steps
from icd.bulk import empty
from icd.messages import SAMPLE_NEW, SAMPLE_RATE_VALID, SAMPLE_SKIPPED, SAMPLE_STALE, SAMPLE_TAG_VALID, FswSample

NOMINAL_GYROS = GyroCalibration()   # the 50 Hz path uses the nominal axes, as the paper's rates do
U8_MAX = 255


def body_rates(d_angle: np.ndarray, dt: np.ndarray | float, valid: np.ndarray) -> np.ndarray:
    """Least-squares body rates (n, 3) from gyro angle increments (n, 4) over dt, using the gyros
    valid (n, 4) in both messages, on the nominal axes; NaN rows where fewer than 3 are valid."""
    return body_increments(d_angle, valid, NOMINAL_GYROS) / np.reshape(dt, (-1, 1))


class CountRates:
    """The 50 Hz rates of each second's new messages; keeps the last new message for the next."""

    def __init__(self) -> None:
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None   # IMU time, angles, valid

    def rates(self, obs: Observations) -> tuple[np.ndarray, np.ndarray]:
        """Body rates (n, 3) and IMU-clock dt (n,) of the pulls; NaN where stale or first."""
        rows = np.flatnonzero(obs.is_new)
        every = len(rows) == len(obs)            # the usual second: no stale pull
        time, angle, valid = (obs.imu_time, obs.gyro_angle, obs.gyro_valid) if every else \
            (obs.imu_time[rows], obs.gyro_angle[rows], obs.gyro_valid[rows])
        if self._last is None and len(rows):     # the run's first message has no rate
            self._last, every = (time[0], angle[0], valid[0]), False
            rows, time, angle, valid = rows[1:], time[1:], angle[1:], valid[1:]
        if not len(rows):
            return np.full((len(obs), 3), np.nan), np.full(len(obs), np.nan)
        t0, a0, v0 = self._last
        self._last = (time[-1], angle[-1], valid[-1])
        dt = steps(time, t0)
        rate = body_rates(steps(angle, a0), dt, pairwise(np.logical_and, valid, v0))
        if every:
            return rate, dt
        rates, dts = np.full((len(obs), 3), np.nan), np.full(len(obs), np.nan)
        rates[rows], dts[rows] = rate, dt
        return rates, dts


def count_based_samples(obs: Observations, rates: np.ndarray, dts: np.ndarray, tags: np.ndarray,
                        tag_valid: bool = True) -> np.ndarray:
    """FswSample records of the 50 Hz path: every pull tagged, rate where one was computed;
    SAMPLE_TAG_VALID unless tag_valid is False (the tag is still sent: the FSW does not trust it)."""
    rated = rates[:, 0] == rates[:, 0]           # not NaN
    tag = SAMPLE_TAG_VALID if tag_valid else 0
    flags = np.where(obs.is_new, SAMPLE_NEW | tag, SAMPLE_STALE | tag)
    flags |= rated * SAMPLE_RATE_VALID
    skipped = obs.n_skipped
    if np.maximum.reduce(skipped, initial=0):
        flags |= (skipped > 0) * SAMPLE_SKIPPED
        skipped = np.minimum(skipped, U8_MAX)
    return sample_records(obs.pull_seq, flags, skipped, tags, dts if rated.all() else np.where(rated, dts, np.nan),
                          rates)


def sample_records(pull_seq, flags, n_skipped, time_tag, dt, rate) -> np.ndarray:
    """FswSample records (CRC unset: the runtime fills it when it sends them)."""
    out = empty(FswSample, len(pull_seq))
    out["pull_seq"], out["flags"], out["n_skipped"] = pull_seq, flags, n_skipped
    out["time_tag"], out["dt"], out["rate"] = time_tag, dt, rate
    return out


def new_samples(obs: Observations, tags: np.ndarray) -> ImuSamples:
    """The attitude task's samples of the 50 Hz path: each new message at its tag (stale pulls
    repeat a message already given)."""
    if obs.is_new.all():
        return ImuSamples(tags, obs.gyro_angle, obs.gyro_valid, np.zeros(len(tags), bool))
    new = obs.is_new
    return ImuSamples(tags[new], obs.gyro_angle[new], obs.gyro_valid[new], np.zeros(int(new.sum()), bool))
