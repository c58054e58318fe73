"""IMU bookkeeping shared by every FSW build: a second's bus pulls -> unwrapped observations, and
the paper's message count per spacecraft second.

The S-SIRU time tag and its gyro / dV counters are 16-bit and wrap (the tag every 0.262 s); see
fsw_under_test.unwrap. State (the previous pull, the counters, their last rate) carries across
seconds, so a second is processed as one batch of arrays.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsw_under_test.unwrap import counter_steps, unwrap_step
from icd.bulk import message_dtype
from icd.messages import (ACCEL_LSB_M_S, GYRO_LSB_RAD, IMU_COUNTS_PER_MESSAGE, IMU_COUNTS_PER_S,
                          TIME_TAG_MODULUS, ImuMessage, ImuPull)

MINOR_FRAME_S = 0.01              # one pull per minor frame
END_OF_SECOND_MARGIN_S = 0.005    # the second's last pull is at MET n + 1.00 (+ jitter)
# status bits 0-3: gyro A-D valid, 4-7: accelerometer A-D valid
LSB = np.array([GYRO_LSB_RAD] * 4 + [ACCEL_LSB_M_S] * 4)    # of the eight counters


def _counters_view() -> np.dtype:
    """An IMU_PULL record seen as its eight counters (gyro A-D then accel A-D are adjacent)."""
    imu, msg = message_dtype(ImuPull).fields["imu"][1], message_dtype(ImuMessage).fields
    assert msg["accel"][1] == msg["gyro"][1] + 8
    return np.dtype({"names": ["counters"], "formats": [("<u2", (8,))], "offsets": [imu + msg["gyro"][1]],
                     "itemsize": message_dtype(ImuPull).itemsize})


COUNTERS = _counters_view()


@dataclass
class Observations:
    """One second's pulls that carried a good S-SIRU message, one row per pull."""
    pull_seq: np.ndarray      # (n,) int
    met: np.ndarray           # (n,) MET of the pull as the FC read it
    is_new: np.ndarray        # (n,) bool: a message not seen at the previous pull
    n_skipped: np.ndarray     # (n,) messages the bus missed before it (time tag step, less lost pulls)
    time_tag: np.ndarray      # (n,) raw 16-bit
    imu_time: np.ndarray      # (n,) unwrapped IMU clock seconds of the message (count / 250,000)
    gyro_angle: np.ndarray    # (n, 4) unwrapped accumulated angles, rad
    delta_v: np.ndarray       # (n, 4) unwrapped accumulated dV, m/s
    gyro_valid: np.ndarray    # (n, 4) bool
    accel_valid: np.ndarray   # (n, 4) bool

    def __len__(self) -> int:
        return len(self.met)


class ImuUnwrapper:
    """Carries the previous pull and the counters; counts stale pulls and skipped messages since start."""

    def __init__(self) -> None:
        self.stale = 0
        self.skipped = 0
        self._last: tuple[float, int] | None = None   # MET and raw time tag of the previous pull
        self._count = 0                               # unwrapped IMU time-tag count
        self._counts = np.zeros(8, np.int64)          # unwrapped gyro A-D, accel A-D counters
        self._raw = np.zeros(8, np.int64)             # raw counters of the last new message
        self._rate = np.zeros(8)                      # their last increment per IMU clock count

    def observe(self, pulls: np.ndarray) -> Observations:
        """ImuPull records (icd.bulk) of one second, in bus order, their S-SIRU messages checked."""
        imu, met = pulls["imu"], pulls["met"]
        tag = imu["time_tag"].astype(np.int64)
        raw = pulls.view(COUNTERS)["counters"]
        first = self._last is None and len(met) > 0      # the run's first pull starts the counts
        if first:
            self._last, self._counts, self._raw = (float(met[0]), int(tag[0])), raw[0].astype(np.int64), raw[0].copy()
        if not len(met):
            return self._observations(pulls, met, np.zeros(0, bool), np.zeros(0, np.int64), tag,
                                      np.zeros(0, np.int64), np.zeros((0, 8), np.int64))
        elapsed = steps(met, self._last[0])
        step = unwrap_step(steps(tag, self._last[1]) % TIME_TAG_MODULUS, elapsed * IMU_COUNTS_PER_S,
                           TIME_TAG_MODULUS).astype(np.int64)
        new = step != 0
        n_skipped = self._skips(elapsed, step, new)
        if first:
            step[0], new[0], n_skipped[0] = tag[0], True, 0
        counts = self._advance(None if not first and new.all() else np.flatnonzero(new[1:] if first else new)
                               + first, step, raw)
        count = np.add.accumulate(step)
        count += self._count
        self._count, self._last = int(count[-1]), (float(met[-1]), int(tag[-1]))
        self.stale += len(new) - int(np.count_nonzero(new))
        self.skipped += int(np.add.reduce(n_skipped))
        return self._observations(pulls, met, new, n_skipped, tag, count, counts)

    @staticmethod
    def _skips(elapsed: np.ndarray, step: np.ndarray, new: np.ndarray) -> np.ndarray:
        """Messages the bus missed before each pull: tag steps of more than one message."""
        if np.maximum.reduce(step) < 1.5 * IMU_COUNTS_PER_MESSAGE:   # none rounds to two messages
            return np.zeros(len(step), np.int64)
        # a pull lost on the link read (about) one message: not a message the bus missed
        lost_pulls = np.maximum(np.rint(elapsed / MINOR_FRAME_S) - 1, 0)
        return (np.maximum(np.rint(step / IMU_COUNTS_PER_MESSAGE) - 1 - lost_pulls, 0) * new).astype(np.int64)

    @staticmethod
    def _observations(pulls, met, new, n_skipped, tag, count, counts) -> Observations:
        valid = np.unpackbits(pulls["imu"]["status"][:, None], axis=1, bitorder="little").view(bool)  # bit i: column i
        scaled = counts * LSB
        return Observations(pulls["pull_seq"].astype(np.int64), met, new, n_skipped, tag, count / IMU_COUNTS_PER_S,
                            scaled[:, :4], scaled[:, 4:], valid[:, :4], valid[:, 4:])

    def _advance(self, rows: np.ndarray | None, step: np.ndarray, raw: np.ndarray) -> np.ndarray:
        """Counters of every pull (n, 8): new messages (rows; None: all) advance by their unwrapped increments."""
        if rows is None:
            d, self._rate = counter_steps(raw, step, self._raw, self._rate)
            self._raw = raw[-1].copy()
        else:
            d = np.zeros((len(step), 8), np.int64)
            if len(rows):
                d[rows], self._rate = counter_steps(raw[rows], step[rows], self._raw, self._rate)
                self._raw = raw[rows[-1]].copy()
        counts = np.add.accumulate(d, axis=0)
        counts += self._counts
        self._counts = counts[-1]
        return counts


def pairwise(op: np.ufunc, x: np.ndarray, before) -> np.ndarray:
    """op(x[i], x[i - 1]) for every row, with x[-1] = before (no concatenation)."""
    out = np.empty_like(x)
    out[0] = op(x[0], before)
    op(x[1:], x[:-1], out=out[1:])
    return out


def steps(x: np.ndarray, before) -> np.ndarray:
    """x[i] - x[i - 1], with x[-1] = before."""
    return pairwise(np.subtract, x, before)


class MessageCounter:
    """Messages put per spacecraft second, the paper's way: the index of the message read at this
    second's last pull minus the previous second's, from the unwrapped time tags. When the last
    pull of a second was lost on the link, one message per missing window is assumed and the
    count (and the next second's) is flagged inexact."""

    def __init__(self) -> None:
        self.exact = False
        self._last: tuple[float, float] | None = None   # MET and IMU time of the latest pull
        self._previous_end: float | None = None
        self._previous_exact = False

    def end_second(self, second: int, obs: Observations) -> int:
        """Second `second`'s count from its observations; the very first second (no previous
        end) counts its own span."""
        first = float(obs.imu_time[0]) if len(obs) else None
        if len(obs):
            self._last = (float(obs.met[-1]), float(obs.imu_time[-1]))
        if self._last is None:
            self.exact = self._previous_exact = False
            return 0
        last_met, last_imu = self._last
        missing = max(round((second + 1.0 - last_met) / MINOR_FRAME_S), 0)
        end = last_imu + missing * IMU_COUNTS_PER_MESSAGE / IMU_COUNTS_PER_S
        start = self._previous_end
        if start is None:
            start = first - IMU_COUNTS_PER_MESSAGE / IMU_COUNTS_PER_S
        ended = last_met >= second + 1.0 - END_OF_SECOND_MARGIN_S
        self.exact = ended and self._previous_exact
        count = round((end - start) * IMU_COUNTS_PER_S / IMU_COUNTS_PER_MESSAGE)
        self._previous_end, self._previous_exact = end, ended
        return count
