"""RunRecorder: one MCAP file per run, written as the major frames (SecondRecords) close.

Records are gathered into batches of up to BATCH_FRAMES consecutive frames (or BATCH_WALL_S of
wall time, whichever comes first) and each batch is written as one record block per bulk topic
(harness.recording.blocks: its header says which rows belong to which frame) followed by the
low-rate JSON rows of its frames, each with its frame's MET second as MCAP `sequence`; a full
batch is written a step at a time over the next frames' write() calls. Chunks end only between
batches, at the first after FLUSH_WALL_S of wall time or CHUNK_BYTES of data,
and are handed to the OS then: a harness killed without close() loses at most about a second of
wall time (which at any speed above 1x holds more than a second of MET).
log_time and publish_time are MESSENGER's launch epoch plus MET, in ns (harness.recording.timebase:
the "time" metadata record states the epoch and the rule). Metadata records: "run" (the runner's
flat arguments), "profile" (toml, path, name), "versions", "time". The Foxglove-only channels
(foxglove.Log, foxglove.FrameTransform, the FSW sample envelope: foxglove_view) ride along.
"""
from __future__ import annotations

import importlib.metadata
import json
import math
import platform
import time
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
from mcap.writer import CompressionType, Writer

from harness.recording import foxglove_view as fv
from harness.recording.blocks import ENCODING, BlockLayout
from harness.recording.json_rows import (EVENT_COLS, EVENT_EXTRA, SECOND_COLS, MessageEncoder, Raw, json_safe,
                                         message_schema, num, object_schema)
from harness.recording.layout import (BLOCK_TOPICS, EVENTS, FRAMES, FSW_TF, RUN_LOG, SAMPLE_ENVELOPE,
                                      TRUTH_ATTITUDE, TRUTH_CONTROL, TRUTH_MESSAGES, TRUTH_PULLS, TRUTH_SECOND,
                                      TRUTH_TF, TRUTH_TRACKERS)
from harness.recording.batch import RecordBatch, cat_records
from harness.recording.reader import CLOSED_LOOP_BLOCKS, Event
from harness.recording.records import Frames, SecondRecord
from harness.recording.timebase import TIME_RECORD, TimeBase
from icd.messages import QUATERNION_LSB, FswAttitude

LIBRARY = "messenger-hil recorder"
FLUSH_WALL_S = 0.7      # plus a batch's BATCH_WALL_S: a crash loses under a second of wall time
CHUNK_BYTES = 4 << 20
# A full batch is written a step at a time over the next frames' write() calls: in one go its
# ~5 ms would outlast the ~4 s of downlink a pty holds (~2.6 ms of FSW work) and starve the FSW.
BATCH_FRAMES = 32
JSON_ROWS_STEP = 8          # frames' JSON rows per step
BATCH_WALL_S = 0.25
PROFILE_KEYS = {"profile_text": "toml", "profile_path": "path", "profile_name": "name"}


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def versions() -> dict[str, str]:
    return {"python": platform.python_version(), "numpy": _version("numpy"),
            "python-can": _version("python-can"), "mcap": _version("mcap"),
            "messenger-hil": _version("messenger-hil")}


def _stringify(record: dict) -> dict[str, str]:
    """MCAP metadata is str -> str: strings stay, anything else is JSON-encoded."""
    return {str(k): v if isinstance(v, str) else json.dumps(v, default=str) for k, v in record.items()}


def metadata_records(metadata: dict) -> dict[str, dict[str, str]]:
    """Flat run arguments -> "run"; profile_text/_path/_name -> "profile" (toml, path, name);
    a dict value -> a record of its own name; a Profile object -> "profile"; plus "versions"."""
    records: dict[str, dict] = {"versions": versions(), "run": {}, "profile": {}}
    for key, value in metadata.items():
        if hasattr(value, "source") and hasattr(value, "run"):   # a harness.profile.Profile
            records["profile"].update(name=value.run.name, path=value.path, toml=value.source)
        elif isinstance(value, dict):
            records.setdefault(key, {}).update(value)
        elif key in PROFILE_KEYS:
            records["profile"][PROFILE_KEYS[key]] = value
        else:
            records["run"][key] = value
    return {name: _stringify(rec) for name, rec in records.items() if rec}


class RunRecorder:
    """Writes one run: SecondRecords, events and metadata."""

    def __init__(self, path: str | Path, metadata: dict, time_base: TimeBase = TimeBase()):
        self.path = Path(path)
        self.time_base = time_base
        self._file = open(self.path, "wb")
        # chunks are cut by flush() between records only (chunk_size never reached)
        self._writer = Writer(self._file, chunk_size=1 << 62, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=LIBRARY)
        for name, record in {**metadata_records(metadata), TIME_RECORD: time_base.metadata()}.items():
            self._writer.add_metadata(name, record)
        self._last_pull: tuple[int, int] | None = None     # (second, message index) of the last truth pull
        self._channels: dict[str, int] = {}
        self._encoders: dict[type, MessageEncoder] = {}
        self._pending_bytes = 0
        self._last_flush = time.monotonic()
        self._batch: list[SecondRecord] = []
        self._batch_started = 0.0
        self._writing: Iterator[bool] | None = None   # the full batch being written, a step per write()
        self._closed = False
        self.events: list[Event] = []            # as the reader will read them back

    # --- channels ---------------------------------------------------------------------
    def _channel(self, topic: str, schema_name: str, schema_encoding: str, schema: Callable[[], bytes],
                 message_encoding: str) -> int:
        known = self._channels.get(topic)
        if known is None:
            schema_id = self._writer.register_schema(schema_name, schema_encoding, schema())
            known = self._channels[topic] = self._writer.register_channel(topic, message_encoding, schema_id)
        return known

    def _add(self, channel: int, met: float, data: bytes, sequence: int) -> None:
        t = self.time_base.log_time(met)
        self._writer.add_message(channel, t, data, t, sequence)
        self._pending_bytes += len(data)

    def _block(self, topic: str, layout: BlockLayout, first: int, counts: list[int], records: np.ndarray,
               data=(), lengths: np.ndarray | None = None) -> None:
        if len(records):
            channel = self._channels.get(topic) or self._channel(topic, layout.name, ENCODING, layout.schema, ENCODING)
            self._add(channel, float(first), layout.encode(first, counts, records, data, lengths), first)

    def _json(self, topic: str, title: str, schema, met: float, sequence: int, row: bytes) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channel(topic, title, "jsonschema", schema, "json")
        self._add(channel, met, row, sequence)

    def _well_known(self, topic: str, schema_name: str, met: float, sequence: int, row: bytes) -> None:
        self._json(topic, schema_name, lambda: fv.well_known_schema(schema_name), met, sequence, row)

    # --- records ------------------------------------------------------------------------
    def write(self, record: SecondRecord) -> None:
        """One major frame; written with its batch (at the latest BATCH_WALL_S from now). A full
        batch is written a step at a time, one step per later write() (see BATCH_FRAMES)."""
        if not self._batch:
            self._batch_started = time.monotonic()
        elif record.second != self._batch[-1].second + 1:
            self._write_batch()
            self._batch_started = time.monotonic()
        self._batch.append(record)
        if self._writing is not None and next(self._writing, None) is None:
            self._writing = None
        if len(self._batch) >= BATCH_FRAMES:
            self._start_writing()
        self._due()

    def tick(self) -> None:
        """Write the batch and close the chunk when they are due (the run loop calls this while it
        waits too, so a stalled FSW does not hold back what has been recorded)."""
        self._finish_writing()
        self._due()

    def _due(self) -> None:
        if self._batch and time.monotonic() - self._batch_started >= BATCH_WALL_S:
            self._write_batch()
        self._maybe_flush()

    def _start_writing(self) -> None:
        """The gathered batch becomes the one being written (the previous one finished first)."""
        self._finish_writing()
        self._writing = self._batch_steps(RecordBatch(self._batch))
        self._batch = []

    def _finish_writing(self) -> None:
        if self._writing is not None:
            for _ in self._writing:
                pass
            self._writing = None

    def _write_batch(self) -> None:
        """Everything gathered, now: the batch being written, then the one being gathered."""
        if self._batch:
            self._start_writing()
        self._finish_writing()

    def _batch_steps(self, b: RecordBatch) -> Iterator[bool]:
        """Write one batch: its blocks, then its frames' JSON rows, yielding between parts
        (each well under a millisecond) so that the run loop can serve the link in between."""
        first = b.records[0].second
        per = lambda get: [len(get(r)) for r in b.records]          # noqa: E731  rows per frame
        truth_rows = iter(self._truth(b, first) if b.truths else [])
        yield True
        for topic, direction in (("/bus/down/frames", "down"), ("/bus/up/frames", "up")):
            self._frames(topic, [getattr(r, direction) for r in b.records], first)
            yield True
        self._block("/bus/imu_pull", BLOCK_TOPICS["/bus/imu_pull"], first, per(lambda r: r.pulls), b.pulls)
        for name in ("ast1", "ast2"):
            if any(name in r.trackers for r in b.records):
                self._block(f"/bus/{name}", BLOCK_TOPICS[f"/bus/{name}"], first,
                            per(lambda r: r.trackers.get(name, ())), b.trackers(name))
        yield True
        sample_counts = per(lambda r: r.samples)
        self._block("/fsw/sample", BLOCK_TOPICS["/fsw/sample"], first, sample_counts, b.samples)
        self._block("/run/pacing", BLOCK_TOPICS["/run/pacing"], first, per(lambda r: r.pacing), b.pacing)
        self._closed_loop(b, first)
        envelopes = (fv.sample_envelopes([r.second for r in b.records], sample_counts, b.samples) if len(b.samples)
                     else [None] * len(b.records))
        yield True
        for k, (r, envelope) in enumerate(zip(b.records, envelopes), 1):
            if r.truth is not None:
                self._truth_rows(r, *next(truth_rows))
            for topic, met, message in r.messages:
                self._message(topic, message, met, r.second)
            if envelope is not None:
                self._json(SAMPLE_ENVELOPE, "fsw.sample_envelope",
                           lambda: object_schema("fsw.sample_envelope", fv.ENVELOPE_COLS), r.second + 1.0, r.second,
                           envelope)
            if k % JSON_ROWS_STEP == 0:
                yield True

    def _closed_loop(self, b: RecordBatch, first: int) -> None:
        """The closed loop's blocks, only in runs that have them (open-loop recordings are unchanged)."""
        if all(r.truth is None or r.truth.control is None for r in b.records) and not any(len(r.wheel_cmds) for r in b.records):
            return
        for name, topic in CLOSED_LOOP_BLOCKS.items():
            parts = [getattr(r, name) for r in b.records]
            self._block(topic, BLOCK_TOPICS[topic], first, [len(p) for p in parts], cat_records(parts))
        control = [r.truth.control if r.truth is not None and r.truth.control is not None
                   else np.zeros(0, TRUTH_CONTROL.dtype) for r in b.records]
        self._block("/truth/control", TRUTH_CONTROL, first, [len(c) for c in control], cat_records(control))

    def _truth_rows(self, r: SecondRecord, steps: list[float], last: tuple | None) -> None:
        """/truth/second, then the truth's FrameTransform at its last 10 Hz row (met, q, rate)."""
        self._json(TRUTH_SECOND, "truth.second", lambda: object_schema("truth.second", SECOND_COLS),
                   float(r.second), r.second, _second_row(r.truth, steps, last[2] if last else _NO_RATE))
        if last is not None:
            self._well_known(TRUTH_TF, fv.FRAME_TRANSFORM_SCHEMA, last[0], r.second,
                             fv.frame_transform_row(self.time_base, last[0], fv.BODY_TRUTH, last[1]))

    def _previous_pull(self, b: RecordBatch) -> int | None:
        """The message index read by the pull before this batch's first (None at the run's start)."""
        last, self._last_pull = self._last_pull, (b.truths[-1].second, int(b.pull_index[-1]))
        return last[1] if last and last[0] == b.truths[0].second - 1 else None

    def _frames(self, topic: str, parts: list[Frames], first: int) -> None:
        frames = Frames.concat(parts)
        if not len(frames):
            return
        rows = np.zeros(len(frames), FRAMES.dtype)
        lengths = np.fromiter(map(len, frames.data), np.int64, len(frames))
        rows["can_id"], rows["length"] = frames.can_id, lengths
        rows["met"], rows["imu_clock"], rows["wall"], rows["fault"] = (frames.met, frames.imu_clock, frames.wall,
                                                                      frames.fault)
        self._block(topic, FRAMES, first, [len(p) for p in parts], rows, frames.data, lengths)

    def _message(self, topic: str, message, met: float, seq: int) -> None:
        cls = type(message)
        encoder = self._encoders.get(cls) or self._encoders.setdefault(cls, MessageEncoder(cls))
        self._json(topic, cls.NAME, lambda: message_schema(cls), met, seq, encoder.encode(message))
        if cls is FswAttitude:
            q = [float(v) * QUATERNION_LSB for v in message.q]
            if fv.plausible_rotation(q):
                self._well_known(FSW_TF, fv.FRAME_TRANSFORM_SCHEMA, met, seq,
                                 fv.frame_transform_row(self.time_base, message.epoch, fv.BODY_ESTIMATE, q))

    def _truth(self, b: RecordBatch, first: int) -> Iterator[tuple[list[float], tuple | None]]:
        """The truth blocks of the batch; returns, per truth frame, what its JSON rows need."""
        counts = {"pulls": [0] * len(b.records), "msgs": [0] * len(b.records), "trk": [0] * len(b.records),
                  "att": [0] * len(b.records)}
        for i, r in enumerate(b.records):
            if r.truth is not None:
                t = r.truth
                counts["pulls"][i], counts["msgs"][i] = len(t.pull_seq), len(t.msg_index)
                counts["trk"][i], counts["att"][i] = len(t.trk_name), len(t.att_met)
        pulls = np.zeros(len(b.pull_seq), TRUTH_PULLS.dtype)
        pulls["pull_seq"], pulls["met"], pulls["index"] = b.pull_seq, b.pull_met, b.pull_index
        pulls["stale"], pulls["skipped"] = b.pull_stale, b.pull_skipped
        msgs = np.zeros(len(b.msg_index), TRUTH_MESSAGES.dtype)
        msgs["index"], msgs["sample_met"], msgs["body_angle"] = b.msg_index, b.msg_sample_met, b.msg_body_angle
        msgs["imu_clock"] = b.msg_imu_clock
        for name, field in (("time_tag", "msg_time_tag"), ("put_met", "msg_put_met"), ("read_by", "msg_read_by")):
            msgs[name] = np.concatenate([np.asarray(getattr(t, field)) for t in b.truths])
        trk = np.zeros(sum(counts["trk"]), TRUTH_TRACKERS.dtype)
        if len(trk):
            trk["tracker"] = [name == "ast2" for t in b.truths for name in t.trk_name]
            for name, field, width in (("epoch_met", "trk_epoch_met", 0), ("tag_met", "trk_tag_met", 0),
                                       ("q_true", "trk_q_true", 4), ("valid", "trk_valid", 0)):
                parts = [np.asarray(getattr(t, field)) for t in b.truths]
                trk[name] = np.concatenate([p.reshape(-1, width) if width else p for p in parts])
        att = np.zeros(len(b.att_met), TRUTH_ATTITUDE.dtype)
        att["met"], att["q"] = b.att_met, b.att_q
        att["rate"] = np.concatenate([np.asarray(t.att_rate).reshape(-1, 3) for t in b.truths])
        for topic, layout, rows, key in (("/truth/pull", TRUTH_PULLS, pulls, "pulls"),
                                         ("/truth/imu_message", TRUTH_MESSAGES, msgs, "msgs"),
                                         ("/truth/tracker", TRUTH_TRACKERS, trk, "trk"),
                                         ("/truth/attitude", TRUTH_ATTITUDE, att, "att")):
            self._block(topic, layout, first, counts[key], rows)
        steps = fv.pull_step_envelopes(b.pull_index, b.pull_counts, self._previous_pull(b)) if len(b.pull_index) \
            else [[math.nan, math.nan]] * len(b.truths)
        return zip(steps, fv.last_rows(att, [n for n, r in zip(counts["att"], b.records) if r.truth is not None]))

    def event(self, kind: str, met: float, sequence: int = 0, **details) -> None:
        """A run event (fsw_ready, fsw_crash, link_dead, interrupted, stopped, ...), flushed at once."""
        row = {"kind": kind, "met": json_safe(float(met)), "details": {k: json_safe(v) for k, v in details.items()}}
        self.events.append(Event(kind, float(met), json.loads(json.dumps(row["details"], default=str))))
        self._write_batch()                       # an event follows the frames it comes after
        self._json(EVENTS, "run.event", lambda: object_schema("event", EVENT_COLS, EVENT_EXTRA), met, sequence,
                   json.dumps(row, default=str).encode())
        self._well_known(RUN_LOG, fv.LOG_SCHEMA, met, sequence,
                         fv.log_row(self.time_base, kind, float(met), row["details"]))
        self.flush()

    # --- chunks and end ------------------------------------------------------------------------
    def _maybe_flush(self) -> None:
        if self._pending_bytes >= CHUNK_BYTES or (self._pending_bytes and
                                                   time.monotonic() - self._last_flush >= FLUSH_WALL_S):
            self.flush()

    def flush(self) -> None:
        """Write the batch, close the open chunk and hand it to the OS: what a crash can lose
        starts after it."""
        if not self._closed:
            self._write_batch()
            self._writer.flush()
            self._pending_bytes, self._last_flush = 0, time.monotonic()

    def close(self) -> None:
        if self._closed:
            return
        self._write_batch()
        self._closed = True
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> "RunRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_SECOND_ROW = ('{"second":%d,"messages":%d,"stale":%d,"skipped":%d,"gyro_bias_deg_h":[%r,%r,%r,%r],'
               '"bias_body_deg_h":[%r,%r,%r],"ast2_rel_misalignment_arcsec":[%r,%r,%r],'
               '"pull_dt_min_ms":%r,"pull_dt_max_ms":%r,"rate":[%r,%r,%r]}')


_NO_RATE = [math.nan] * 3


def _second_row(t, steps: list[float], rate: list[float]) -> bytes:
    floats = [*np.asarray(t.gyro_bias_deg_h, float).reshape(4).tolist(),
              *np.asarray(t.bias_body_deg_h, float).reshape(3).tolist(),
              *np.asarray(t.ast2_rel_misalignment_arcsec, float).reshape(3).tolist(), *steps, *rate]
    if not math.isfinite(sum(floats)):
        floats = [Raw(num(v)) for v in floats]
    return (_SECOND_ROW % (int(t.second), int(t.messages_in_second), int(np.count_nonzero(t.pull_stale)),
                           int(np.sum(t.pull_skipped)), *floats)).encode()
