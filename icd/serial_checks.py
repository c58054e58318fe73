"""Every check of many COBS-decoded serial frames at once, from one crc_hqx per frame.

A decoded frame is raw = id (2) | body | c (2, the message CRC) | l (2, the link CRC), and the
per-frame decoder checks crc(id | body | c) == l and crc(body) == c. Both follow from
R = crc(raw), the CRC of the whole frame, because a CRC step over known bytes is a bijection of
the register, and the register is linear in (register, data) together (icd.crc). With
S(r, v) = register r stepped through the two little-endian bytes of v, and MIX[v] = S(v, v):
- link:    crc(id | body | c) == l  <=>  R == S(l, l) = MIX[l]
- message: crc(body) == c  <=>  crc(id | body) == c ^ Z[id]  (Z[id]: the header's effect on a body
  of zeros)  <=>  l == S(c ^ Z[id], c) = MIX[c] ^ S(Z[id], 0), given the link check.
So the per-frame work is cobs_decode and crc_hqx (C calls), the rest a few numpy gathers.
"""
from __future__ import annotations

import struct
from binascii import crc_hqx
from functools import lru_cache
from itertools import repeat

import numpy as np

from . import crc
from .crc import INIT
from .messages import message_types_by_id

ID_BYTES = 2                       # serial: CAN id, little-endian, ahead of the message
LINK_CRC_BYTES = 2                 # serial: CRC-16 over id + message (the message CRC misses the id)
U16 = struct.Struct("<H")
_PAD = bytes(4)                    # around the joined frames: the gathers stay in bounds


def _step2(register: np.ndarray, value: np.ndarray) -> np.ndarray:
    """S(register, value): the register after the two little-endian bytes of value."""
    return crc.step(crc.step(register, value & 0xFF), value >> 8)


class LinkChecks:
    """Per-id tables of the link layer: the header and the CRC register after it (encoding);
    the frame length, S(Z[id], 0) and MIX (checking)."""

    def __init__(self) -> None:
        sizes = {can_id: cls.size() for can_id, cls in message_types_by_id().items()}
        self.head = {i: U16.pack(i) for i in sizes}
        self.register = {i: crc_hqx(head, INIT) for i, head in self.head.items()}
        every = np.arange(1 << 16)
        self.mix = _step2(every, every)
        self.raw_length = np.full(1 << 16, -1, np.intp)       # unknown ids: no length matches
        self.head_effect = np.zeros(1 << 16, np.intp)
        for can_id, size in sizes.items():
            self.raw_length[can_id] = ID_BYTES + size + LINK_CRC_BYTES
            zeros = crc_hqx(bytes(size - 2), self.register[can_id] ^ INIT)
            self.head_effect[can_id] = _step2(np.array([zeros]), np.array([0]))[0]

    @staticmethod
    @lru_cache(maxsize=None)
    def get() -> LinkChecks:
        return LinkChecks()

    def frames_ok(self, raws: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
        """(ok, CAN id) of each decoded frame: ok exactly when the per-frame decoder accepts it."""
        n = len(raws)
        lengths = np.fromiter(map(len, raws), np.intp, n)
        whole = np.fromiter(map(crc_hqx, raws, repeat(INIT)), np.intp, n)
        flat = np.frombuffer(b"".join([_PAD, *raws, _PAD]), np.uint8).astype(np.intp)
        u16 = flat[:-1] | flat[1:] << 8                     # the little-endian u16 at each offset
        ends = np.cumsum(lengths) + len(_PAD)
        ids, message_crc, link_crc = u16[ends - lengths], u16[ends - 4], u16[ends - 2]
        ok = (self.raw_length[ids] == lengths) & (whole == self.mix[link_crc])
        ok &= link_crc == self.mix[message_crc] ^ self.head_effect[ids]
        return ok, ids
