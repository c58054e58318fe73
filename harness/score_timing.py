"""Per-sample timing truth joins: the FSW's time tags and rates against the emulator's truth.

Time-tag error: FswSample.time_tag - true sampling MET of the message read at that pull, for
pulls that truly delivered a new message (truth: not stale) and whose sample has TAG_VALID.
Rate error: FswSample.rate - true mean body rate between the message read at this pull and the
message read at the FSW's previous new-message pull (its previous sample flagged SAMPLE_NEW),
i.e. (body_angle_k - body_angle_prev) / (sample_met_k - sample_met_prev), for truly new pulls
whose sample has RATE_VALID. The body angle is the exact integral of the body rate, so this is
the rate a perfect FSW would report over the same interval.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.run_data import RunData
from icd.messages import GYRO_LSB_RAD, SAMPLE_NEW, SAMPLE_RATE_VALID, SAMPLE_TAG_VALID

# One gyro count over one 10 ms message: below this a rate error is quantisation, not timing.
RATE_QUANTUM_DEG_S = np.degrees(GYRO_LSB_RAD / 0.01)
SPIKE_FACTOR = 5.0


@dataclass
class SampleJoin:
    """FSW samples (first per pull_seq, pull order) joined to the truth of their pull."""
    pull_seq: np.ndarray
    met: np.ndarray            # pull MET
    flags: np.ndarray
    time_tag: np.ndarray
    rate: np.ndarray           # (n, 3) rad/s
    truly_new: np.ndarray      # truth: the pull read a message not read before
    msg_pos: np.ndarray        # row of the message read in the truth message table, -1 unknown


def _lookup(keys: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """Row of each wanted key in keys (unique), -1 where absent."""
    if len(keys) == 0:
        return np.full(len(wanted), -1)
    order = np.argsort(keys, kind="stable")
    pos = np.clip(np.searchsorted(keys[order], wanted), 0, len(keys) - 1)
    return np.where(keys[order][pos] == wanted, order[pos], -1)


def join_samples(run: RunData) -> SampleJoin:
    samples, pulls, msgs = run.table("/fsw/sample"), run.table("/truth/pull"), run.table("/truth/imu_message")
    if len(samples) == 0 or len(pulls) == 0:
        empty = np.zeros(0)
        return SampleJoin(empty.astype(int), empty, empty.astype(int), empty, np.zeros((0, 3)),
                          empty.astype(bool), empty.astype(int))
    seq, first = np.unique(samples["pull_seq"], return_index=True)
    pull_row = _lookup(pulls["pull_seq"], seq)
    known = pull_row >= 0
    seq, first, pull_row = seq[known], first[known], pull_row[known]
    msg_pos = _lookup(msgs["index"], pulls["index"][pull_row]) if len(msgs) else np.full(len(seq), -1)
    return SampleJoin(seq, pulls["met"][pull_row], samples["flags"][first].astype(int),
                      samples["time_tag"][first], samples["rate"][first].reshape(-1, 3),
                      ~pulls["stale"][pull_row].astype(bool), msg_pos)


def time_tag_errors(run: RunData, t0: float, j: SampleJoin | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(pull MET, time-tag error in s) of the scored samples."""
    j = join_samples(run) if j is None else j
    use = (j.truly_new & ((j.flags & SAMPLE_TAG_VALID) != 0) & (j.met >= t0) & (j.msg_pos >= 0))
    truth = run.table("/truth/imu_message")["sample_met"][j.msg_pos[use]] if use.any() else np.zeros(0)
    return j.met[use], j.time_tag[use] - truth


def rate_errors(run: RunData, t0: float, j: SampleJoin | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(pull MET, (n, 3) rate error in deg/s) of the scored samples."""
    j = join_samples(run) if j is None else j
    new_rows = np.flatnonzero((j.flags & SAMPLE_NEW) != 0)
    prev = np.searchsorted(new_rows, np.arange(len(j.met))) - 1        # FSW's previous new sample
    prev_row = np.where(prev >= 0, new_rows[np.maximum(prev, 0)], -1)
    prev_pos = np.where(prev_row >= 0, j.msg_pos[np.maximum(prev_row, 0)], -1)
    use = (j.truly_new & ((j.flags & SAMPLE_RATE_VALID) != 0) & (j.met >= t0)
           & (j.msg_pos >= 0) & (prev_pos >= 0))
    if not use.any():
        return np.zeros(0), np.zeros((0, 3))
    msgs = run.table("/truth/imu_message")
    angle, t = msgs["body_angle"].reshape(-1, 3), msgs["sample_met"]
    k, p = j.msg_pos[use], prev_pos[use]
    dt = t[k] - t[p]
    ok = dt > 0
    truth = (angle[k[ok]] - angle[p[ok]]) / dt[ok, None]
    return j.met[use][ok], np.degrees(j.rate[use][ok] - truth)


def rate_noise_floor(err_norm: np.ndarray) -> float:
    """Median error norm, but never below one gyro count per 10 ms (deg/s)."""
    median = float(np.median(err_norm)) if len(err_norm) else 0.0
    return max(median, float(RATE_QUANTUM_DEG_S))
