"""`hil export`: every frame of a run recording that crossed the bus, both directions, written through
python-can's own log writers (BLF, ASC, CSV, candump -L), streamed one interval at a time.

What is written (docs/RECORDING.md, "Exporting the bus"):
- timestamps: MESSENGER's launch (2004-08-03 06:15:56 UTC, Unix 1,091,513,756 s) + the MET of the
  crossing, in seconds since the Unix epoch. MET is the bench's time base, so the log is the same
  whatever the wall clock did; BLF and ASC need a real date (BLF stores none before 1990), which the
  launch gives them.
- one bus, python-can channel 0 (BLF and ASC number it 1, candump names it can0); is_rx from the
  harness's seat: downlink (harness -> FSW) is Tx (is_rx False), uplink (FSW -> harness) is Rx.
- CAN FD runs: the recorded data fields (zero padded to the CAN FD length) with is_fd and
  bitrate_switch set; classic CAN runs: the 8-byte segments as classic frames.
- serial runs: each COBS frame that checks (link and message CRC) as the CAN FD frame the ICD's
  canfd framing gives its message (its CAN id, docs/ICD.md 4.2); a frame that does not check
  (corrupted, garbage) as an error frame at its time, so the log keeps one entry per serial frame.
- a frame the fault injector dropped (fault 2) never crossed and is not written; corrupted and
  duplicated frames are written as they crossed.
- order: by time, downlink before uplink at equal times, each direction in crossing order.
  python-can's CSV format has no direction or CAN FD columns, so a CSV log carries neither.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import can
import numpy as np
from cobs.cobs import DecodeError, decode as cobs_decode

from harness.recording import Frames, NotARunRecording, RunReader, SecondRecord, recorded_link
from harness.recording.timebase import LAUNCH_EPOCH_NS
from icd.framing import SERIAL_DELIMITER, make_framing
from icd.serial_checks import ID_BYTES, LINK_CRC_BYTES, LinkChecks
from icd.errors import HilError

MESSENGER_LAUNCH_UNIX_S = LAUNCH_EPOCH_NS / 1e9  # 2004-08-03 06:15:56 UTC: MET 0 (the recording's epoch)
CHANNEL = 0
WRITERS = {"blf": can.BLFWriter, "asc": can.ASCWriter, "csv": can.CSVWriter, "candump": can.CanutilsLogWriter}
DROPPED = 2                                    # harness.recording.FAULTS: recorded, not sent
ORDER_LIMIT = 1 << 17                          # frames held back for time order at most


class ExportError(HilError, ValueError):
    """Bad arguments to export_run (the message names the file or the format)."""


@dataclass
class ExportCounts:
    downlink: int = 0          # frames written, harness -> FSW
    uplink: int = 0            # frames written, FSW -> harness
    error_frames: int = 0      # serial frames that do not check, written as error frames
    dropped: int = 0           # recorded as dropped by the fault injector: never crossed, not written
    complete: bool = True      # False: the recording was cut short (what it holds was written)

    @property
    def frames(self) -> int:
        return self.downlink + self.uplink


@dataclass
class _Part:
    """Bus frames of both directions as arrays (data as a list): what the writers get, in pieces."""
    met: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rx: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    can_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    error: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    data: list[bytes] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.data)

    @classmethod
    def concat(cls, parts: list["_Part"]) -> "_Part":
        arrays = (np.concatenate([getattr(p, k) for p in parts]) for k in ("met", "rx", "can_id", "error"))
        return cls(*arrays, [d for p in parts for d in p.data])

    def take(self, rows: np.ndarray) -> "_Part":
        return _Part(self.met[rows], self.rx[rows], self.can_id[rows], self.error[rows],
                     [self.data[i] for i in rows.tolist()])


class _BusFrames:
    """A record's recorded frames as the bus frames of the export (serial: converted, see above)."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.canfd = make_framing("canfd")

    def part(self, frames: Frames, rx: bool) -> tuple[_Part, int]:
        """(the frames that crossed, the number dropped)."""
        sent = np.flatnonzero(frames.fault != DROPPED)
        met = frames.met[sent]
        data = [frames.data[i] for i in sent.tolist()]
        if self.kind == "serial":
            can_id, error, data = self._serial(data)
        else:
            can_id, error = frames.can_id[sent].astype(np.int64), np.zeros(len(sent), bool)
        return _Part(met, np.full(len(sent), rx), can_id, error, data), len(frames) - len(sent)

    def _serial(self, frames: list[bytes]) -> tuple[np.ndarray, np.ndarray, list[bytes]]:
        """Each frame on its own: COBS, then both CRCs, id and length (icd.serial_checks, the rules
        of the per-frame decoder without its resynchronisation: garbage is a frame of its own here)."""
        raws = [_cobs_frame(f) for f in frames]
        ok, ids = LinkChecks.get().frames_ok(raws) if raws else (np.zeros(0, bool), np.zeros(0, np.int64))
        good = np.flatnonzero(ok).tolist()
        can_id, out = np.where(ok, ids, 0).astype(np.int64), [b""] * len(frames)
        _, padded, _ = self.canfd.encode_many([int(ids[k]) for k in good],
                                              [raws[k][ID_BYTES:-LINK_CRC_BYTES] for k in good])
        for k, d in zip(good, padded):
            out[k] = d
        return can_id, ~ok, out


def _cobs_frame(frame: bytes) -> bytes:
    """The decoded bytes of one whole COBS frame (one 0x00, at its end); b"" (never valid) otherwise."""
    if not frame.endswith(SERIAL_DELIMITER) or frame.count(0) != 1:
        return b""
    try:
        return cobs_decode(frame[:-1])
    except DecodeError:
        return b""


class _TimeOrder:
    """Both directions merged into time order, streamed. Each direction crosses in time order, so
    every frame up to the earlier of the two directions' latest times is final; at most
    ORDER_LIMIT frames are held back (past that, a silent direction no longer holds the other)."""

    def __init__(self, limit: int = ORDER_LIMIT) -> None:
        self.pending = _Part()
        self.latest = [-math.inf, -math.inf]      # downlink, uplink
        self.limit = limit

    def push(self, parts: list[_Part]) -> _Part:
        for p in parts:
            if len(p):
                self.latest[int(p.rx[0])] = max(self.latest[int(p.rx[0])], float(p.met.max()))
        merged = _Part.concat([self.pending, *parts])
        merged = merged.take(np.argsort(merged.met, kind="stable"))
        cut = len(merged) if len(merged) > self.limit else int(np.searchsorted(merged.met, min(self.latest), "right"))
        self.pending = merged.take(np.arange(cut, len(merged)))
        return merged.take(np.arange(cut))

    def flush(self) -> _Part:
        out, self.pending = self.pending, _Part()
        return out


def export_run(mcap: Path, out: Path, fmt: str) -> ExportCounts:
    """Write mcap's bus frames to out in fmt (a key of WRITERS); out is removed if this fails."""
    if fmt not in WRITERS:
        raise ExportError(f"unknown format {fmt!r}: expected one of {', '.join(WRITERS)}")
    mcap, out = Path(mcap), Path(out)
    try:
        kind = recorded_link(mcap)
    except NotARunRecording as err:
        raise ExportError(str(err)) from None
    if out.exists() and out.resolve() == mcap.resolve():
        raise ExportError(f"{out}: the output would overwrite the recording")
    writer = WRITERS[fmt](out)
    try:
        counts = _write(RunReader(mcap), kind, writer, fmt == "asc")
    except BaseException:
        writer.stop()
        out.unlink(missing_ok=True)
        raise
    writer.stop()
    return counts


def _write(reader: RunReader, kind: str, writer: can.io.generic.MessageWriter, anchor: bool) -> ExportCounts:
    counts, frames, order = ExportCounts(), _BusFrames(kind), _TimeOrder()
    fd = kind != "can"
    for part in _ordered(reader.records(), frames, order, counts):
        if anchor and len(part):
            # ASC writes times relative to its first event and that event's date to the ms only:
            # a first event on a whole second keeps absolute times exact for ASCReader(relative_timestamp=False)
            start = math.floor(MESSENGER_LAUNCH_UNIX_S + part.met[0])
            writer.log_event("hil export: MESSENGER MET + launch epoch", start)
            anchor = False
        for message in _messages(part, fd):
            writer.on_message_received(message)
    counts.complete = reader.complete
    return counts


def _ordered(records: Iterator[SecondRecord], frames: _BusFrames, order: _TimeOrder,
             counts: ExportCounts) -> Iterator[_Part]:
    for record in records:
        down, dropped_down = frames.part(record.down, rx=False)
        up, dropped_up = frames.part(record.up, rx=True)
        counts.downlink += len(down)
        counts.uplink += len(up)
        counts.dropped += dropped_down + dropped_up
        counts.error_frames += int(down.error.sum() + up.error.sum())
        yield order.push([down, up])
    yield order.flush()


def _messages(part: _Part, fd: bool) -> Iterator[can.Message]:
    stamps = (MESSENGER_LAUNCH_UNIX_S + part.met).tolist()
    for t, rx, can_id, error, data in zip(stamps, part.rx.tolist(), part.can_id.tolist(), part.error.tolist(),
                                          part.data):
        if error:
            yield can.Message(timestamp=t, is_error_frame=True, is_rx=rx, channel=CHANNEL, dlc=0)
        else:
            yield can.Message(timestamp=t, arbitration_id=can_id, is_extended_id=False, is_fd=fd,
                              bitrate_switch=fd, is_rx=rx, dlc=len(data), data=data, channel=CHANNEL)
