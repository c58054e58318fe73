"""Record blocks: one MCAP message holds the rows of one topic over an interval of major frames,
byte-stream-split.

A block is rows of one numpy structured dtype (its fields are the columns), optionally followed
in each record by a variable-width bytes field (frames) zero padded to the block's `width`, for
`frames` consecutive major frames from `first_second`. On the wire (docs/RECORDING.md):

    u32 first_second | u32 frames | u32 rows[frames] | u16 width | the (sum(rows) x record_size) byte matrix, column-major

Column-major means byte 0 of every record, then byte 1 of every record, ...: Apache Parquet's
BYTE_STREAM_SPLIT applied to the whole record. It changes nothing in the bytes, only their
order, and lets zstd see that a time column's high bytes hardly change from row to row: a
second of the bench's traffic compresses about twice as well as the same rows stored row-major.
The channel's schema (JSON, `schema()`) lists every field with its offset, type, unit and meaning.
"""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

ENCODING = "hil-records/1"          # MCAP schema and message encoding of every block channel
_HEADER = struct.Struct("<II")
_WIDTH = struct.Struct("<H")


@dataclass(frozen=True)
class BlockLayout:
    name: str                                   # schema name, e.g. "hil.bus.Frames"
    dtype: np.dtype                             # the fixed columns
    bytes_field: str | None = None              # a trailing variable-width bytes column, if any
    units: dict[str, str] = field(default_factory=dict)
    docs: dict[str, str] = field(default_factory=dict)
    doc: str = ""

    def record_dtype(self, width: int) -> np.dtype:
        if self.bytes_field is None:
            return self.dtype
        return np.dtype(self.dtype.descr + [(self.bytes_field, "u1", (width,))] if width else self.dtype.descr)

    def encode(self, first_second: int, counts: Sequence[int], records: np.ndarray, data: Sequence[bytes] = (),
               lengths: np.ndarray | None = None) -> bytes:
        """records: (sum(counts),) of self.dtype, counts[i] of them for major frame first_second + i;
        data: one bytes per row for the bytes field (lengths: len() of each, if known)."""
        rows = len(records)
        matrix = np.ascontiguousarray(records).view(np.uint8).reshape(rows, self.dtype.itemsize)
        width = 0
        if self.bytes_field is not None and len(data):
            padded = padded_bytes(data, lengths)
            width = padded.shape[1]
            matrix = np.hstack([matrix, padded])
        return (_HEADER.pack(first_second, len(counts)) + np.asarray(counts, "<u4").tobytes() + _WIDTH.pack(width)
                + matrix.T.tobytes())

    def decode(self, payload: bytes) -> tuple[int, np.ndarray, np.ndarray, list[bytes]]:
        """(first_second, rows per frame, records of self.dtype, the bytes field per row zero padded:
        see frame_bytes)."""
        first, frames = _HEADER.unpack_from(payload)
        counts = np.frombuffer(payload, "<u4", frames, _HEADER.size).astype(np.int64)
        at = _HEADER.size + 4 * frames
        (width,) = _WIDTH.unpack_from(payload, at)
        rows, dtype = int(counts.sum()), self.record_dtype(width)
        matrix = np.frombuffer(payload, np.uint8, rows * dtype.itemsize, at + _WIDTH.size).reshape(dtype.itemsize, rows)
        records = np.ascontiguousarray(matrix.T).view(dtype).reshape(rows)
        if self.bytes_field is None or not width:
            return first, counts, records, [b""] * rows if self.bytes_field else []
        padded = records[self.bytes_field]
        fixed = np.zeros(rows, self.dtype)
        for name in self.dtype.names:
            fixed[name] = records[name]
        return first, counts, fixed, [bytes(row) for row in padded]

    def schema(self) -> bytes:
        """JSON description of the layout: enough to decode a block without this code."""
        return json.dumps({
            "encoding": ENCODING, "doc": self.doc,
            "layout": "u32 first_second, u32 frames, u32 rows[frames], u16 width, then the sum(rows) x record_size "
                      "byte matrix stored column-major (byte k of every record before byte k+1); "
                      "record_size = itemsize + width; rows[i] belong to major frame first_second + i",
            "itemsize": self.dtype.itemsize,
            "fields": [_field(name, self.dtype.fields[name], self.units, self.docs) for name in self.dtype.names],
            "bytes_field": None if self.bytes_field is None else {
                "name": self.bytes_field, "offset": self.dtype.itemsize,
                "doc": self.docs.get(self.bytes_field, "") + " (zero padded to the block's width)"},
        }).encode()


def _field(name: str, spec, units: dict, docs: dict) -> dict:
    dtype, offset = spec[0], spec[1]
    base, shape = (dtype.subdtype if dtype.subdtype else (dtype, ()))
    if base.names:                              # a nested record (IMU_PULL's S-SIRU message)
        return {"name": name, "offset": offset, "fields": [_field(n, base.fields[n], units, docs)
                                                           for n in base.names]}
    return {"name": name, "offset": offset, "type": base.str, "shape": list(shape),
            "unit": units.get(name, ""), "doc": docs.get(name, "")}


def padded_bytes(data: Sequence[bytes], lengths: np.ndarray | None = None) -> np.ndarray:
    """(rows, width) uint8: each bytes object zero padded to the longest. Rows of one length are
    copied as one block (a link has a handful of frame lengths): cheaper than a masked scatter."""
    if lengths is None:
        lengths = np.fromiter(map(len, data), np.int64, len(data))
    width = int(lengths.max()) if len(data) else 0
    out = np.zeros((len(data), width), np.uint8)
    for size in np.unique(lengths).tolist():
        rows = np.flatnonzero(lengths == size)
        if size:
            out[rows, :size] = np.frombuffer(b"".join([data[i] for i in rows.tolist()]), np.uint8).reshape(-1, size)
    return out


def frame_bytes(padded: list[bytes], lengths: np.ndarray) -> list[bytes]:
    """Frames cut back to their recorded lengths (a frame may itself end in zero bytes)."""
    return [p[:n] for p, n in zip(padded, lengths.tolist())]
