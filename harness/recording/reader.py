"""RunReader: a run recording read back one major frame (SecondRecord) at a time, in bounded memory.

Reads the file in order with the `mcap` library's StreamReader (a chunk at a time), so it also
reads a recording whose writer was killed: it stops at the first incomplete record and reports
`complete = False`. Events and metadata are collected on the way; the "time" metadata record
(ahead of every message) gives the epoch that log_time counts MET from (timebase). The
Foxglove-only channels (layout.VIEW_TOPICS) are skipped: they repeat what the others hold.
"""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from harness.recording.blocks import frame_bytes
from harness.recording.json_rows import MessageEncoder
from harness.recording.layout import BLOCK_TOPICS, EVENTS, TRUTH_SECOND, TYPE_OF_TOPIC, VIEW_TOPICS
from harness.recording.records import Frames, SecondRecord
from harness.recording.timebase import TimeBase
from harness.scenario import SecondTruth
from icd.errors import HilError

TRACKER_NAMES = ("ast1", "ast2")
LINK_KINDS = ("serial", "canfd", "can")
PROFILE_KEYS = {"toml": "profile_text", "path": "profile_path", "name": "profile_name"}


class NotARunRecording(HilError, ValueError):
    """The file is missing, or holds no run metadata (the message names the file)."""


def recorded_link(path: str | Path) -> str:
    """The link framing a recording was made over ("serial" | "canfd" | "can"), from its metadata."""
    path = Path(path)
    if not path.is_file():
        raise NotARunRecording(f"{path}: no such file")
    kind = RunReader(path).read_metadata().get("link")
    if kind not in LINK_KINDS:
        raise NotARunRecording(f"{path}: not a run recording (no 'run' metadata with link serial, canfd or can)")
    return kind


@dataclass
class Event:
    kind: str
    met: float
    details: dict = field(default_factory=dict)


class RunReader:
    """Iterate `records()` once; `events`, `complete` and `metadata` are filled as it goes
    (the metadata is at the head of the file, so it is known after the first record)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.records_meta: dict[str, dict[str, str]] = {}
        self.events: list[Event] = []
        self.complete = False            # the file ends with its footer
        self._encoders = {topic: MessageEncoder(cls) for topic, cls in TYPE_OF_TOPIC.items()}

    @property
    def metadata(self) -> dict[str, str]:
        """The run arguments as the runner passed them (profile_text etc. included)."""
        flat = dict(self.records_meta.get("run", {}))
        for key, value in self.records_meta.get("profile", {}).items():
            flat[PROFILE_KEYS.get(key, "profile_" + key)] = value
        return flat

    @property
    def time_base(self) -> TimeBase:
        """How log_time maps to MET (epoch 0, log_time = MET ns, for recordings without it)."""
        return TimeBase.from_metadata(self.records_meta)

    @property
    def versions(self) -> dict[str, str]:
        return dict(self.records_meta.get("versions", {}))

    def read_metadata(self) -> dict[str, str]:
        """Only the head of the file: the metadata records before the first message."""
        with open(self.path, "rb") as f:
            try:
                for record in StreamReader(f).records:
                    if isinstance(record, Metadata):
                        self.records_meta[record.name] = dict(record.metadata)
                    elif isinstance(record, Message):
                        break
            except (McapError, EOFError, struct.error, ValueError):
                pass
        return self.metadata

    def records(self) -> Iterator[SecondRecord]:
        """Every major frame in order. A batch's blocks come first (all with the batch's first
        second as sequence), then its frames' JSON rows; the next batch's first block ends it."""
        channels: dict[int, str] = {}
        blocks: dict[str, tuple] = {}
        rows: dict[int, list[tuple[str, Message]]] = {}
        self._time = self.time_base
        with open(self.path, "rb") as f:
            try:
                for record in StreamReader(f).records:
                    if isinstance(record, Channel):
                        channels[record.id] = record.topic
                    elif isinstance(record, Message):
                        topic = channels[record.channel_id]
                        if topic in VIEW_TOPICS:
                            continue
                        if topic == EVENTS:
                            self._event(record.data)
                        elif topic in BLOCK_TOPICS:
                            block = BLOCK_TOPICS[topic].decode(record.data)
                            if blocks and next(iter(blocks.values()))[0] != block[0]:
                                yield from self._batch(blocks, rows)
                                blocks, rows = {}, {}
                            blocks[topic] = block
                        else:
                            rows.setdefault(record.sequence, []).append((topic, record))
                    elif isinstance(record, Metadata):
                        self.records_meta[record.name] = dict(record.metadata)
                        self._time = self.time_base
                    elif isinstance(record, Footer):
                        self.complete = True
            except (McapError, EOFError, struct.error, ValueError):
                self.complete = False       # cut short: what was complete is returned
        yield from self._batch(blocks, rows)

    def _event(self, data: bytes) -> None:
        row = json.loads(data)
        met = row.get("met")
        self.events.append(Event(row["kind"], float("nan") if met is None else float(met), row.get("details") or {}))

    def _batch(self, blocks: dict[str, tuple], rows: dict[int, list]) -> Iterator[SecondRecord]:
        if blocks:
            first, counts = next(iter(blocks.values()))[:2]
            seconds = range(first, first + len(counts))
        else:
            seconds = sorted(rows)
        split = {topic: _split(block) for topic, block in blocks.items()}
        for i, second in enumerate(seconds):
            yield self._record(second, {t: parts[i] for t, parts in split.items()}, rows.pop(second, []))
        for second in sorted(rows):          # JSON rows of frames without blocks (none expected)
            yield self._record(second, {}, rows[second])

    def _record(self, second: int, blocks: dict[str, tuple], group: list[tuple[str, Message]]) -> SecondRecord:
        out = SecondRecord(second)
        truth_row = None
        for topic, message in group:
            if topic == TRUTH_SECOND:
                truth_row = json.loads(message.data)
            elif topic in self._encoders:
                decoded = self._encoders[topic].decode(message.data)
                out.messages.append((topic, self._time.met(message.log_time), decoded))
        out.down, out.up = _frames(blocks.get("/bus/down/frames")), _frames(blocks.get("/bus/up/frames"))
        if "/bus/imu_pull" in blocks:
            out.pulls = blocks["/bus/imu_pull"][0]
        out.trackers = {name: blocks[f"/bus/{name}"][0] for name in TRACKER_NAMES
                        if f"/bus/{name}" in blocks and len(blocks[f"/bus/{name}"][0])}
        if "/fsw/sample" in blocks:
            out.samples = blocks["/fsw/sample"][0]
        if "/run/pacing" in blocks:
            out.pacing = blocks["/run/pacing"][0]
        for name, topic in CLOSED_LOOP_BLOCKS.items():
            if topic in blocks:
                setattr(out, name, blocks[topic][0])
        if truth_row is not None:
            out.truth = _truth(truth_row, blocks)
        return out


CLOSED_LOOP_BLOCKS = {"sun": "/bus/sun_sensor", "tach": "/bus/wheel_tach", "wheel_cmds": "/fsw/wheel_cmd",
                      "thruster_cmds": "/fsw/thruster_cmd"}   # SecondRecord field -> topic


def _split(block: tuple) -> list[tuple[np.ndarray, list[bytes]]]:
    """A decoded block's rows (and bytes) per major frame."""
    _, counts, records, data = block
    edges = np.concatenate([[0], np.cumsum(counts)]).tolist()
    return [(records[a:b], data[a:b] if data else []) for a, b in zip(edges[:-1], edges[1:])]


def _frames(block) -> Frames:
    if block is None or not len(block[0]):
        return Frames.empty()
    rows, padded = block
    return Frames(rows["can_id"].astype(np.int16), frame_bytes(padded, rows["length"]), rows["met"],
                  rows["imu_clock"], rows["wall"], rows["fault"])


def _nan_vector(values, n: int) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in (values or [None] * n)], float)


def _truth(row: dict, blocks: dict) -> SecondTruth:
    def table(topic: str) -> np.ndarray:
        return blocks[topic][0] if topic in blocks else np.zeros(0, BLOCK_TOPICS[topic].dtype)
    pulls, msgs = table("/truth/pull"), table("/truth/imu_message")
    trk, att = table("/truth/tracker"), table("/truth/attitude")
    return SecondTruth(
        second=int(row["second"]), pull_seq=pulls["pull_seq"].astype(np.int64), pull_met=pulls["met"],
        pull_index=pulls["index"], pull_stale=pulls["stale"].astype(bool), pull_skipped=pulls["skipped"].astype(np.int64),
        msg_index=msgs["index"], msg_time_tag=msgs["time_tag"].astype(np.int64), msg_sample_met=msgs["sample_met"],
        msg_put_met=msgs["put_met"], msg_read_by=msgs["read_by"], msg_body_angle=msgs["body_angle"],
        msg_imu_clock=msgs["imu_clock"], messages_in_second=int(row["messages"]),
        trk_name=[TRACKER_NAMES[k] for k in trk["tracker"].tolist()], trk_epoch_met=trk["epoch_met"],
        trk_tag_met=trk["tag_met"], trk_q_true=trk["q_true"], trk_valid=trk["valid"].astype(bool),
        att_met=att["met"], att_q=att["q"], att_rate=att["rate"],
        gyro_bias_deg_h=_nan_vector(row.get("gyro_bias_deg_h"), 4),
        bias_body_deg_h=_nan_vector(row.get("bias_body_deg_h"), 3),
        ast2_rel_misalignment_arcsec=_nan_vector(row.get("ast2_rel_misalignment_arcsec"), 3),
        control=blocks["/truth/control"][0] if "/truth/control" in blocks and len(blocks["/truth/control"][0]) else None)
