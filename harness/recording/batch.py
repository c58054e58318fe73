"""Consecutive SecondRecords seen as one: each array field concatenated once, on first use.

The recorder writes a batch as one block per topic and the analysis scores it with one set of
numpy calls, which is what makes a major frame cost microseconds rather than a millisecond.
"""
from __future__ import annotations

from functools import cached_property
from typing import Iterable, Iterator

import numpy as np

from harness.recording.layout import PACING
from harness.recording.records import SecondRecord
from icd.bulk import empty
from icd.messages import FswSample, ImuPull, Message, TrackerMessage


def _cat(parts: list[np.ndarray], dtype=None, width: int | None = None) -> np.ndarray:
    if not parts:
        return np.zeros((0, width) if width else 0, dtype)
    if parts[0].dtype.names is not None and all(p.dtype == parts[0].dtype for p in parts):
        return cat_records(parts)
    return np.concatenate(parts)


def cat_records(parts: list[np.ndarray]) -> np.ndarray:
    """np.concatenate of 1-D structured arrays of one dtype, as bytes: numpy promotes structured
    dtypes field by field in Python on every call (~20x slower for a batch of records)."""
    dtype = parts[0].dtype
    return np.concatenate([np.ascontiguousarray(p).view(np.uint8) for p in parts]).view(dtype)


class RecordBatch:
    def __init__(self, records: list[SecondRecord]) -> None:
        self.records = records
        self.truths = [r.truth for r in records if r.truth is not None]

    def _truth(self, name: str, dtype=float, width: int | None = None) -> np.ndarray:
        parts = [np.asarray(getattr(t, name)) for t in self.truths]
        if width:
            parts = [p.reshape(-1, width) for p in parts]
        return _cat(parts, dtype, width)

    # --- truth ----------------------------------------------------------------------
    @cached_property
    def pull_counts(self) -> np.ndarray:
        return np.array([len(t.pull_seq) for t in self.truths], np.int64)

    @cached_property
    def pull_seq(self) -> np.ndarray:
        return self._truth("pull_seq", np.int64).astype(np.int64)

    @cached_property
    def pull_met(self) -> np.ndarray:
        return self._truth("pull_met")

    @cached_property
    def pull_index(self) -> np.ndarray:
        return self._truth("pull_index", np.int64).astype(np.int64)

    @cached_property
    def pull_stale(self) -> np.ndarray:
        return self._truth("pull_stale", bool).astype(bool)

    @cached_property
    def pull_skipped(self) -> np.ndarray:
        return self._truth("pull_skipped", np.int64).astype(np.int64)

    @cached_property
    def msg_counts(self) -> np.ndarray:
        return np.array([len(t.msg_index) for t in self.truths], np.int64)

    @cached_property
    def msg_index(self) -> np.ndarray:
        return self._truth("msg_index", np.int64).astype(np.int64)

    @cached_property
    def msg_sample_met(self) -> np.ndarray:
        return self._truth("msg_sample_met")

    @cached_property
    def msg_body_angle(self) -> np.ndarray:
        return self._truth("msg_body_angle", float, 3)

    @cached_property
    def msg_imu_clock(self) -> np.ndarray:
        return self._truth("msg_imu_clock")

    @cached_property
    def att_met(self) -> np.ndarray:
        return self._truth("att_met")

    @cached_property
    def att_q(self) -> np.ndarray:
        return self._truth("att_q", float, 4)

    # --- link and FSW ------------------------------------------------------------------
    @cached_property
    def samples(self) -> np.ndarray:
        return _cat([r.samples for r in self.records], empty(FswSample, 0).dtype)

    @cached_property
    def pulls(self) -> np.ndarray:
        return _cat([r.pulls for r in self.records], empty(ImuPull, 0).dtype)

    def trackers(self, name: str) -> np.ndarray:
        return _cat([r.trackers[name] for r in self.records if name in r.trackers], empty(TrackerMessage, 0).dtype)

    @cached_property
    def down_fault(self) -> np.ndarray:
        return _cat([r.down.fault for r in self.records], np.uint8)

    @cached_property
    def pacing(self) -> np.ndarray:
        return _cat([r.pacing for r in self.records], PACING.dtype)

    def of_type(self, cls: type[Message]) -> list[Message]:
        return [m for r in self.records for _, _, m in r.messages if isinstance(m, cls)]

    @cached_property
    def wall_span(self) -> tuple[float, float]:
        walls = [f.wall for r in self.records for f in (r.down, r.up) if len(f)]
        if not walls:
            return float("nan"), float("nan")
        return float(min(w.min() for w in walls)), float(max(w.max() for w in walls))


def batches(records: Iterable[SecondRecord], size: int) -> Iterator[RecordBatch]:
    """Consecutive records in batches of `size` (the last may be shorter)."""
    batch: list[SecondRecord] = []
    for record in records:
        batch.append(record)
        if len(batch) >= size:
            yield RecordBatch(batch)
            batch = []
    if batch:
        yield RecordBatch(batch)
