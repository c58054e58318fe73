"""Hypothesis strategies for every icd message, built from the LAYOUT tables (shared by icd tests)."""
from __future__ import annotations

import binascii
import struct

from hypothesis import strategies as st

from icd.messages import ALL_MESSAGES, Message

_INTS = {"B": (0, 0xFF), "H": (0, 0xFFFF), "h": (-(1 << 15), (1 << 15) - 1), "I": (0, 0xFFFF_FFFF),
         "i": (-(1 << 31), (1 << 31) - 1)}


def _scalar(code: str) -> st.SearchStrategy:
    if code in _INTS:
        return st.integers(*_INTS[code])
    if code == "d":
        return st.floats(allow_nan=False)
    if code == "f":
        return st.floats(allow_nan=False, width=32)
    if code.endswith("s"):
        n = struct.calcsize(code)
        return st.binary(min_size=n, max_size=n)
    raise ValueError(code)


def message_of(cls: type[Message]) -> st.SearchStrategy:
    args = []
    for f in cls.LAYOUT:
        if f.code == "x":
            continue
        s = _scalar(f.code)
        args.append(st.tuples(*[s] * f.count) if f.count > 1 else s)
    return st.builds(cls, *args)


any_message = st.sampled_from(ALL_MESSAGES).flatmap(message_of)


def can_wire(can_id: int, message: bytes) -> bytes:
    """A message as the CAN framings carry it (docs/ICD.md 4.2), written out from the spec: its
    CRC's two bytes replaced by CRC-16/CCITT-FALSE over the id (u16 little-endian) and the body,
    XORed with how far the message's own CRC is off (zero for a well-formed message)."""
    if len(message) < 2:
        return message                        # no CRC to carry the id check
    body, own = message[:-2], int.from_bytes(message[-2:], "little")
    off = own ^ binascii.crc_hqx(body, 0xFFFF)
    return body + (binascii.crc_hqx(can_id.to_bytes(2, "little") + body, 0xFFFF) ^ off).to_bytes(2, "little")
