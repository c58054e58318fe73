"""Joins of the FSW's outputs with the emulator's truth, a batch of major frames at a time.

Time-tag error: FswSample.time_tag - true sampling MET of the message read at that pull, for
pulls that truly delivered a new message (truth: not stale) and whose sample has TAG_VALID
(an FSW clears it on tags it does not trust; the share it kept is scored beside the error).
Rate error: FswSample.rate - true mean body rate between the message read at this pull and the
message read at the FSW's previous new-message pull (its previous sample flagged SAMPLE_NEW),
i.e. (body_angle_k - body_angle_prev) / (sample_met_k - sample_met_prev), for truly new pulls
whose sample has RATE_VALID. The body angle is the exact integral of the body rate, so this is
the rate a perfect FSW would report over the same interval.

Samples are joined to the truth of their batch or the one before (a pull's answer never comes
later than the next frame); a second sample for the same pull, or one for a pull the truth does
not know, is ignored. A pull no sample answered by the end of the next batch counts as missing.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from harness.recording.batch import RecordBatch
from icd.messages import SAMPLE_NEW, SAMPLE_RATE_VALID, SAMPLE_TAG_VALID

MINOR_FRAME_MS = 10.0


@dataclass
class FrameJoin:
    """The joins of one batch, in pull order."""
    tag_met: np.ndarray        # pull MET of each scored time tag
    new_met: np.ndarray        # pull MET of every sample of a truly new message, tag valid or not
    tag_error: np.ndarray      # s
    new_error: np.ndarray      # s, the tag of every sample of new_met, flagged valid or not
    rate_met: np.ndarray
    rate_error: np.ndarray     # (n, 3) deg/s
    pull_met: np.ndarray       # every truth pull of the batch
    pull_dt_ms: np.ndarray     # message step from the previous pull, in IMU message periods x 10 ms
    pull_odd: np.ndarray       # stale, or after a skip
    unanswered: np.ndarray     # MET of earlier pulls that got no FSW sample


@dataclass
class _Window:
    """Truth of a batch: pulls (seq, MET, stale, index) and messages (index, MET, body angle)."""
    pull_seq: np.ndarray
    pull_met: np.ndarray
    pull_stale: np.ndarray
    pull_index: np.ndarray
    msg_index: np.ndarray
    msg_met: np.ndarray
    msg_angle: np.ndarray

    @classmethod
    def of(cls, b: RecordBatch) -> "_Window":
        return cls(b.pull_seq, b.pull_met, b.pull_stale, b.pull_index, b.msg_index, b.msg_sample_met, b.msg_body_angle)

    def then(self, nxt: "_Window") -> "_Window":
        return _Window(*(np.concatenate([getattr(self, f.name), getattr(nxt, f.name)]) for f in fields(self)))


class TruthJoiner:
    """Feed batches in order; keeps one batch of truth, the pulls already answered and the
    message of the FSW's last new sample."""

    def __init__(self) -> None:
        self._prev: _Window | None = None
        self._answered = np.zeros(0, np.int64)              # pull_seqs of the previous batch answered
        self._pending = (np.zeros(0, np.int64), np.zeros(0))   # previous batch's unanswered pulls: seq, MET
        self._prev_new: tuple[np.ndarray, float] | None = None
        self._last_index: int | None = None

    def add(self, b: RecordBatch) -> FrameJoin | None:
        if not b.truths:
            return None
        cur = _Window.of(b)
        known = cur if self._prev is None else self._prev.then(cur)
        seq, s, row = self._new_samples(b.samples, known)
        met = known.pull_met[row]
        truly_new = ~known.pull_stale[row]
        pos = _lookup(known.msg_index, known.pull_index[row])
        flags = s["flags"].astype(np.int64)
        known_new = truly_new & (pos >= 0)
        tag = known_new & ((flags & SAMPLE_TAG_VALID) != 0)
        new_error = s["time_tag"][known_new] - known.msg_met[pos[known_new]]
        tag_error = new_error[tag[known_new]]
        rate_met, rate_error = self._rates(s["rate"].astype(float), flags, truly_new, pos, met, known)
        unanswered = self._pending[1][~np.isin(self._pending[0], seq)]
        left = ~np.isin(cur.pull_seq, seq)
        self._pending = (cur.pull_seq[left], cur.pull_met[left])
        self._answered = seq[np.isin(seq, cur.pull_seq)]
        index = cur.pull_index
        prev = np.concatenate([[index[0] if self._last_index is None else self._last_index], index[:-1]])
        self._last_index, self._prev = int(index[-1]), cur
        return FrameJoin(met[tag], met[known_new], tag_error, new_error, rate_met, rate_error, cur.pull_met, MINOR_FRAME_MS * (index - prev),
                         cur.pull_stale | (b.pull_skipped > 0), unanswered)

    def finish(self) -> np.ndarray:
        """MET of the last batch's pulls that never got a sample."""
        out, self._pending = self._pending[1], (np.zeros(0, np.int64), np.zeros(0))
        return out

    def _new_samples(self, samples: np.ndarray, known: _Window):
        """(pull_seq, samples, row in known) of the first sample per pull, pull order, skipping pulls
        already answered and pulls the truth does not know."""
        seq = samples["pull_seq"].astype(np.int64)
        order = np.argsort(seq, kind="stable")
        seq, samples = seq[order], samples[order]
        first = np.ones(len(seq), bool)
        first[1:] = seq[1:] != seq[:-1]
        row = _lookup(known.pull_seq, seq)
        use = first & (row >= 0) & ~np.isin(seq, self._answered)
        return seq[use], samples[use], row[use]

    def _rates(self, rates, flags, truly_new, pos, met, known: _Window):
        """Rate errors against the truth over each sample's own interval, vectorised; the message
        of the last new sample is carried into the next batch."""
        n = len(flags)
        angle = np.full((n, 3), np.nan)
        t = np.full(n, np.nan)
        ok = pos >= 0
        angle[ok], t[ok] = known.msg_angle[pos[ok]], known.msg_met[pos[ok]]
        new_rows = np.flatnonzero((flags & SAMPLE_NEW) != 0)
        prev = np.searchsorted(new_rows, np.arange(n)) - 1              # last new sample before each
        prev_angle = np.full((n, 3), np.nan)
        prev_t = np.full(n, np.nan)
        have = prev >= 0
        prev_angle[have], prev_t[have] = angle[new_rows[prev[have]]], t[new_rows[prev[have]]]
        if self._prev_new is not None:
            prev_angle[~have], prev_t[~have] = self._prev_new
        if len(new_rows):
            last = new_rows[-1]
            self._prev_new = (angle[last], float(t[last])) if ok[last] else None
        dt = t - prev_t
        with np.errstate(invalid="ignore"):
            use = truly_new & ((flags & SAMPLE_RATE_VALID) != 0) & ok & np.isfinite(dt) & (dt > 0)
        truth = (angle[use] - prev_angle[use]) / dt[use, None]
        return met[use], np.degrees(rates[use] - truth)


def _lookup(keys: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """Row of each wanted key in keys, -1 where absent (keys unique)."""
    if len(keys) == 0:
        return np.full(len(wanted), -1)
    order = np.argsort(keys, kind="stable")
    pos = np.clip(np.searchsorted(keys[order], wanted), 0, len(keys) - 1)
    return np.where(keys[order][pos] == wanted, order[pos], -1)
