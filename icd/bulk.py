"""Messages in bulk: numpy structured records with the wire layout of icd.messages, byte for byte.

`message_dtype(cls)` is the packed little-endian record of one message, CRC last, with IMU_PULL's
embedded S-SIRU message as a nested record (`pulls["imu"]["gyro"]` is an (n, 4) array). A second
of messages is encoded or decoded with one numpy call plus the CRCs of all rows at once (icd.crc), which
is what lets both ends of the link run far faster than real time. Single messages keep using
`Message.encode()` / `decode()`; the two are byte-identical (tests/test_icd_bulk.py).
"""
from __future__ import annotations

from functools import lru_cache
from typing import Iterable, Sequence

import numpy as np

from . import crc
from .messages import CorruptMessage, ImuMessage, ImuPull, Message

_CODES = {"B": "u1", "b": "i1", "H": "<u2", "h": "<i2", "I": "<u4", "i": "<i4", "Q": "<u8", "q": "<i8",
          "f": "<f4", "d": "<f8"}


@lru_cache(maxsize=None)
def message_dtype(cls: type[Message]) -> np.dtype:
    """The record of one encoded message: its LAYOUT fields (pad bytes named "spare") then "crc"."""
    fields = []
    for f in cls.LAYOUT:
        if f.code == "x":
            fields.append((f.name, "u1"))
        elif cls is ImuPull and f.name == "imu":
            fields.append((f.name, message_dtype(ImuMessage)))
        elif f.code.endswith("s"):
            fields.append((f.name, f"V{int(f.code[:-1])}"))
        else:
            fields.append((f.name, _CODES[f.code], (f.count,)) if f.count > 1 else (f.name, _CODES[f.code]))
    dtype = np.dtype(fields + [("crc", "<u2")])
    if dtype.itemsize != cls.size():
        raise AssertionError(f"{cls.NAME}: dtype {dtype.itemsize} bytes, layout {cls.size()}")
    return dtype


def empty(cls: type[Message], n: int) -> np.ndarray:
    return np.zeros(n, message_dtype(cls))


def _bodies(records: np.ndarray) -> np.ndarray:
    """(n, size - 2) uint8: each record's bytes without its CRC (nested records are copied first)."""
    raw = np.ascontiguousarray(records).view(np.uint8).reshape(len(records), records.dtype.itemsize)
    return raw[:, :-2]


def crc_fill(records: np.ndarray) -> np.ndarray:
    """Set each record's CRC (CRC-16/CCITT-FALSE over the bytes before it); returns records."""
    records["crc"] = crc.rows(_bodies(records))
    return records


def encode_records(records: np.ndarray) -> list[bytes]:
    """One encoded message per record (CRCs must be set: see crc_fill)."""
    raw = records.tobytes()
    n = records.dtype.itemsize
    return [raw[i:i + n] for i in range(0, len(raw), n)]


def decode_records(cls: type[Message], messages: Sequence[bytes]) -> np.ndarray:
    """Records of already checked messages of one class (icd.framing's decoders check them)."""
    if not messages:
        return empty(cls, 0)
    return np.frombuffer(b"".join(messages), message_dtype(cls)).copy()


def crc_ok(records: np.ndarray) -> np.ndarray:
    """(n,) bool: each record's CRC matches its bytes (an IMU_PULL's embedded message, say)."""
    return crc.rows(_bodies(records)) == records["crc"]


def to_records(cls: type[Message], messages: Iterable[Message]) -> np.ndarray:
    """Records of message objects (tests, tools): encode() each, then view them."""
    return decode_records(cls, [m.encode() for m in messages])


def from_record(cls: type[Message], record) -> Message:
    """The message object of one record (raises CorruptMessage if its CRC does not check)."""
    data = record.tobytes()
    if len(data) != cls.size():
        raise CorruptMessage(f"{cls.NAME}: record of {len(data)} bytes")
    return cls.decode(data)
