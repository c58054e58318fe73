"""Run recording: one MCAP file per run, JSON channels that Foxglove opens.

log_time is MET in ns, publish_time is wall time in ns. Truth is written one MCAP message
per row (per pull, per IMU message, per tracker message, per 10 Hz attitude point, per
second) so that Foxglove plot paths such as `/truth/pull.sample_met` or
`/truth/imu_message.rate[1]` work directly; rows are rendered with precompiled templates
(recorder_topics) to keep that affordable. `flush()` closes the open chunk: a recorder killed
without `close()` loses only what was logged since its last flush (run_data reads such files).
Metadata records: "run" (the runner's flat arguments), "profile" (toml, path, name), "versions".
Topics: /bus/frames, /bus/imu_pull, /bus/ast1|2, /fsw/*, /harness/*, /truth/{pull, imu_message,
tracker, attitude, second}, /run/events, /run/pacing (layouts in recorder_topics).
"""
from __future__ import annotations

import base64
import importlib.metadata
import json
import platform
import threading
import time
from functools import lru_cache
from typing import Callable
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from harness import recorder_topics as rt
from harness.recorder_truth import truth_tables
from icd.framing import Frame
from icd.messages import Message

CHUNK_SIZE = 1 << 20
LIBRARY = "messenger-hil recorder"


def _ns(seconds: float) -> int:
    return max(0, int(round(seconds * 1e9)))


@lru_cache(maxsize=256)
def _jstr(text: str) -> str:
    return json.dumps(text)


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def versions() -> dict[str, str]:
    return {"python": platform.python_version(), "numpy": _version("numpy"),
            "python-can": _version("python-can"), "mcap": _version("mcap"),
            "messenger-hil": _version("messenger-hil")}


PROFILE_KEYS = {"profile_text": "toml", "profile_path": "path", "profile_name": "name"}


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
    """Writes one run: frames, decoded messages, truth, events, pacing and metadata."""

    def __init__(self, path: str | Path, metadata: dict):
        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=LIBRARY)
        self._lock = threading.RLock()   # writes may come from a receive thread
        self._channels: dict[str, tuple[int, object]] = {}
        self._messages: dict[type, rt.MessageEncoder] = {}
        self._closed = False
        self._prev_msgs: dict[str, np.ndarray] | None = None   # previous second's IMU messages
        for name, record in metadata_records(metadata).items():
            self._writer.add_metadata(name, record)
        self._encoders = {cols: rt.RowEncoder(cols) for cols in
                          (rt.PACING_COLS, rt.PULL_COLS, rt.IMU_MESSAGE_COLS, rt.ATTITUDE_COLS, rt.SECOND_COLS)}

    # --- channels ---------------------------------------------------------------------
    def _channel(self, topic: str, title: str, schema: Callable[[], bytes], owner: object) -> int:
        known = self._channels.get(topic)
        if known is None:
            with self._lock:
                if topic not in self._channels:
                    schema_id = self._writer.register_schema(title, "jsonschema", schema())
                    self._channels[topic] = (self._writer.register_channel(topic, "json", schema_id), owner)
                known = self._channels[topic]
        if known[1] is not owner:
            raise ValueError(f"topic {topic} already carries {known[1]}, not {owner}")
        return known[0]

    def _write_rows(self, channel: int, log_s: np.ndarray, rows: list[bytes]) -> None:
        wall = time.time_ns()
        add = self._writer.add_message
        with self._lock:
            for t, row in zip(np.asarray(log_s, float).tolist(), rows):
                add(channel, _ns(t), row, wall)

    def _write_table(self, topic: str, cols: tuple[rt.Col, ...], log_s, columns: dict) -> None:
        if len(log_s) == 0:
            return
        channel = self._channel(topic, topic.strip("/").replace("/", "."),
                                lambda: rt.object_schema(topic, cols), cols)
        self._write_rows(channel, log_s, self._encoders[cols].encode(columns))

    # --- public API -------------------------------------------------------------------
    def frame(self, direction: str, link: str, frame: Frame, met: float, imu_clock: float,
              wall: float, fault: str = "") -> None:
        channel = self._channel("/bus/frames", "bus.frame", lambda: rt.object_schema("frame", rt.FRAME_COLS),
                                rt.FRAME_COLS)
        can_id = "null" if frame.arbitration_id is None else str(int(frame.arbitration_id))
        row = (f'{{"direction":{_jstr(direction)},"link":{_jstr(link)},"can_id":{can_id},'
               f'"is_fd":{"true" if frame.is_fd else "false"},"length":{len(frame.data)},'
               f'"data":"{base64.b64encode(frame.data).decode()}","met":{rt.num(met)},'
               f'"imu_clock":{rt.num(imu_clock)},"wall":{rt.num(wall)},"fault":{_jstr(fault)}}}')
        with self._lock:
            self._writer.add_message(channel, _ns(met), row.encode(), _ns(wall))

    def message(self, topic: str, message: Message, met: float) -> None:
        cls = type(message)
        channel = self._channel(topic, cls.NAME, lambda: rt.message_schema(cls), cls)
        encoder = self._messages.get(cls) or self._messages.setdefault(cls, rt.MessageEncoder(cls))
        data = encoder.encode(message).encode()
        with self._lock:
            self._writer.add_message(channel, _ns(met), data, time.time_ns())

    def event(self, kind: str, met: float, **details) -> None:
        channel = self._channel("/run/events", "run.event",
                                lambda: rt.object_schema("event", rt.EVENT_COLS, rt.EVENT_EXTRA), rt.EVENT_COLS)
        row = {"kind": kind, "met": rt.json_safe(float(met)),
               "details": {k: rt.json_safe(v) for k, v in details.items()}}
        with self._lock:
            self._writer.add_message(channel, _ns(met), json.dumps(row, default=str).encode(), time.time_ns())

    def pacing(self, met: float, wall_lag: float, fsw_latency: float) -> None:
        self._write_table("/run/pacing", rt.PACING_COLS, [met],
                          {"met": [met], "wall_lag": [wall_lag], "fsw_latency": [fsw_latency]})

    def truth(self, t) -> None:
        """One SecondTruth (harness.scenario): pulls, IMU messages, trackers, attitude, second."""
        tables, self._prev_msgs = truth_tables(t, self._prev_msgs)
        for topic, cols, log_s, columns in tables:
            if cols is rt.TRACKER_COLS:
                self._write_trackers(log_s, columns)
            else:
                self._write_table(topic, cols, log_s, columns)

    def _write_trackers(self, log_s, columns: dict) -> None:
        if len(log_s) == 0:
            return
        channel = self._channel("/truth/tracker", "truth.tracker",
                                lambda: rt.object_schema("tracker", rt.TRACKER_COLS), rt.TRACKER_COLS)
        rows = [json.dumps({"name": str(n), "epoch_met": rt.json_safe(float(e)), "tag_met": rt.json_safe(float(g)),
                            "q_true": rt.json_safe([float(x) for x in q]), "valid": bool(v)}).encode()
                for n, e, g, q, v in zip(columns["name"], columns["epoch_met"], columns["tag_met"],
                                         columns["q_true"], columns["valid"])]
        self._write_rows(channel, log_s, rows)

    def flush(self) -> None:
        """Close the open chunk and push it to the OS: bounds the loss on a crash to ~1 s."""
        with self._lock:
            if not self._closed:
                self._writer.flush()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()

    def __enter__(self) -> "RunRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
