"""Hypothesis strategies for every icd message, built from the LAYOUT tables (shared by icd tests)."""
from __future__ import annotations

import struct

from hypothesis import strategies as st

from icd.messages import ALL_MESSAGES, Message

_INTS = {"B": (0, 0xFF), "H": (0, 0xFFFF), "I": (0, 0xFFFF_FFFF), "i": (-(1 << 31), (1 << 31) - 1)}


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
