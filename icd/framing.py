"""Link framings: how a Message becomes frames on a serial line, a CAN FD bus or a classic CAN bus.

Every framing delivers only messages whose own CRC checks (icd.messages); the framing adds the
CAN id (which message, and which tracker), a check that covers the id, and, for classic CAN,
segmentation. See docs/ICD.md. The interfaces are in icd.framing_base, the serial framing in
icd.serial_framing; this module holds the CAN framings and `make_framing`, and is where callers
import all of them from.
"""
from __future__ import annotations

import struct
from binascii import crc_hqx
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Sequence

from .crc import INIT

from .framing_base import (CAN_SEGMENT_PAYLOAD, CANFD_LENGTHS, SERIAL_DELIMITER, Decoder, Frame,  # noqa: F401
                           Framing, Received, can_segments, canfd_length)
from .messages import message_types_by_id
from .serial_framing import SerialDecoder, SerialFraming  # noqa: F401


# --- the id check of both CAN framings -----------------------------------------------------
#
# A message's CRC covers its bytes, not the CAN id: on a bus without a CRC of its own
# (udp_multicast) a flipped id bit would deliver a valid message under another id of the same
# size (AST1/AST2, SYNC/ACK/STOP, FSW_ATTITUDE/FSW_ATT_COV). So on CAN the CRC's two bytes carry
# crc(id_lo id_hi | body) instead of crc(body) (docs/ICD.md 4.2). CRC-16/CCITT-FALSE is linear,
# so crc(id | body) = crc(body) ^ KEY[id] with KEY[id] = crc_hqx(zeros(size - 2), REGISTER[id] ^ INIT)
# (REGISTER[id]: the register after the id's two bytes): sealing and opening a message is an XOR
# of its CRC, checking it one crc_hqx from REGISTER[id], the cost of the plain check.

_U16 = struct.Struct("<H")


@lru_cache(maxsize=None)
def _id_register(can_id: int) -> int:
    return crc_hqx(_U16.pack(can_id & 0xFFFF), INIT)


@lru_cache(maxsize=None)
def _id_key(can_id: int, size: int) -> int:
    """crc(id | body) ^ crc(body) for any body of size - 2 bytes."""
    return crc_hqx(bytes(size - 2), _id_register(can_id) ^ INIT)


class _IdCheck:
    """Per known id: message size, REGISTER and KEY (the tables of the CAN encoders and decoders)."""

    def __init__(self, sizes: dict[int, int]) -> None:
        self.sizes = sizes
        self.register = {can_id: _id_register(can_id) for can_id in sizes}
        self.key = {can_id: _id_key(can_id, size) for can_id, size in sizes.items()}
        # CAN FD, per (id << 7 | size): the key at the CRC's place in the message as a little-endian
        # int, and the frame length (to_bytes pads with zeros at the end: one XOR seals and pads)
        self.fd_seal = {can_id << 7 | size: (self.key[can_id] << 8 * (size - 2), canfd_length(size))
                        for can_id, size in sizes.items()}

    def seal(self, can_id: int, message: bytes) -> bytes:
        """The message with crc(id | body) in its CRC's place (its CRC XOR KEY: a wrong CRC stays wrong)."""
        n = len(message)
        if n < 2:
            return message                 # no CRC to carry it (tests and fault injection only)
        key = self.key.get(can_id) if self.sizes.get(can_id) == n else _id_key(can_id, n)
        return message[:-2] + _U16.pack((message[-2] | message[-1] << 8) ^ key)

    def open(self, can_id: int, data: bytes) -> bytes | None:
        """The message in data[:size] with its own CRC back, if the id check passes; else None."""
        size = self.sizes.get(can_id)
        if size is None or len(data) < size:
            return None
        body, wire = data[:size - 2], data[size - 2] | data[size - 1] << 8
        if crc_hqx(body, self.register[can_id]) != wire:
            return None
        return body + _U16.pack(wire ^ self.key[can_id])


@lru_cache(maxsize=None)
def _id_check() -> _IdCheck:
    return _IdCheck({can_id: cls.size() for can_id, cls in message_types_by_id().items()})


# --- CAN FD: one message per frame, zero padded -------------------------------------------

_CANFD_PADDING = [bytes(canfd_length(n) - n) for n in range(CANFD_LENGTHS[-1] + 1)]   # by message length


class CanFdFraming(Framing):
    kind = "canfd"
    is_fd = True

    def encode_many(self, can_ids: Sequence[int], messages: Sequence[bytes]) -> tuple[list[int], list[bytes], list[int]]:
        check = _id_check()
        padding, seals, as_int = _CANFD_PADDING, check.fd_seal, int.from_bytes
        try:
            frames = []
            for i, m in zip(can_ids, messages):       # _IdCheck.seal and the padding, as one int XOR
                mask, length = seals[i << 7 | len(m)]
                frames.append((as_int(m, "little") ^ mask).to_bytes(length, "little"))
        except KeyError:                  # an unknown id or another length (tests, fault injection)
            try:
                frames = [check.seal(i, m) + padding[len(m)] for i, m in zip(can_ids, messages)]
            except IndexError:
                raise ValueError(f"{max(map(len, messages))} bytes do not fit one CAN FD frame") from None
        return list(can_ids), frames, [1] * len(frames)

    def decoder(self) -> CanFdDecoder:
        return CanFdDecoder()


class CanFdDecoder(Decoder):
    def feed_indexed(self, can_ids: Sequence[int], datas: Sequence[bytes]) -> list[tuple[int, int, bytes]]:
        """_IdCheck.open inlined (one crc_hqx per frame is most of what is left)."""
        check = _id_check()
        out, sizes, registers, keys, pack, failed = [], check.sizes, check.register, check.key, _U16.pack, 0
        for k, (can_id, data) in enumerate(zip(can_ids, datas)):
            size = sizes.get(can_id)
            if size is None or len(data) < size:
                failed += 1
                continue
            body, wire = data[:size - 2], data[size - 2] | data[size - 1] << 8
            if crc_hqx(body, registers[can_id]) != wire:
                failed += 1
            else:
                out.append((k, can_id, body + pack(wire ^ keys[can_id])))
        self.corrupted += failed
        return out


# --- classic CAN: 7-byte segments behind a (counter << 4 | index) header ------------------

@lru_cache(maxsize=None)
def _segmenting(counter: int, size: int) -> tuple[list[bytes], bytes, list[slice]]:
    """A message's segment headers, its zero padding and each segment's slice of the padded bytes."""
    n = can_segments(size)
    return ([bytes([counter << 4 | i]) for i in range(n)], bytes(n * CAN_SEGMENT_PAYLOAD - size),
            [slice(i * CAN_SEGMENT_PAYLOAD, (i + 1) * CAN_SEGMENT_PAYLOAD) for i in range(n)])


class ClassicCanFraming(Framing):
    kind = "can"

    def __init__(self) -> None:
        self._counters: dict[int, int] = {}   # per CAN id transfer counter, mod 16

    def encode_many(self, can_ids: Sequence[int], messages: Sequence[bytes]) -> tuple[list[int], list[bytes], list[int]]:
        ids, frames, counts, counters, seal = [], [], [], self._counters, _id_check().seal
        for can_id, data in zip(can_ids, messages):
            counter = counters.get(can_id, 0)
            counters[can_id] = (counter + 1) % 16
            heads, pad, cuts = _segmenting(counter, len(data))
            frames += map(bytes.__add__, heads, map((seal(can_id, data) + pad).__getitem__, cuts))
            ids += [can_id] * len(heads)
            counts.append(len(heads))
        return ids, frames, counts

    def decoder(self) -> ClassicCanDecoder:
        return ClassicCanDecoder()


@dataclass
class _Transfer:
    counter: int
    state: str = "open"       # "open" (collecting), "broken" (counted), "done" (delivered)
    next_index: int = 0
    repeat: bool = False      # started again after the transfer of this counter ended
    data: bytearray = field(default_factory=bytearray)


class ClassicCanDecoder(Decoder):
    """Reassembles per CAN id. A gap, repeat or reordering breaks the transfer (counted once) and
    its remaining segments are ignored. The whole transfer again, from its first segment, after
    the last one of its id ended (a duplicate transfer) is reassembled and delivered once more,
    as the other framings deliver a repeated frame, and counted in `duplicates` (once it checks),
    not `corrupted`.
    A stray segment of another transfer (its start lost, or late) is counted and leaves the open
    one alone. The message CRC, seeded with the id (_IdCheck), is the end check."""

    def __init__(self) -> None:
        super().__init__()
        self._transfers: dict[int, _Transfer] = {}
        self._orphans: dict[int, int] = {}       # per id: counter of a transfer seen without its start
        self._segments = {can_id: can_segments(size) for can_id, size in self._sizes.items()}
        self._open = _id_check().open

    def feed_indexed(self, can_ids: Sequence[int], datas: Sequence[bytes]) -> list[tuple[int, int, bytes]]:
        out, transfers, segments = [], self._transfers, self._segments
        for k, (can_id, data) in enumerate(zip(can_ids, datas)):
            n = segments.get(can_id)
            if n is None or len(data) != 8:
                self.corrupted += 1
                continue
            head = data[0]
            transfer = transfers.get(can_id)
            if not (transfer is not None and transfer.counter == head >> 4 and transfer.state == "open"
                    and transfer.next_index == head & 0x0F):           # not the next segment in order
                transfer = self._step(can_id, head >> 4, head & 0x0F)
                if transfer is None:
                    continue
            transfer.data += data[1:]
            transfer.next_index += 1
            if transfer.next_index < n:
                continue
            transfer.state = "done"
            message = self._open(can_id, bytes(transfer.data))
            if message is None:
                self.corrupted += 1
            else:
                self.duplicates += transfer.repeat
                out.append((k, can_id, message))
        return out

    def _step(self, can_id: int, counter: int, index: int) -> _Transfer | None:
        """The transfer this segment starts or extends, or None if it breaks, repeats or strays."""
        current = self._transfers.get(can_id)
        if current is not None and current.counter == counter:
            if current.state == "open" and current.next_index == index:
                return current
            if index == 0 and current.state != "open":     # the ended transfer again: a duplicate
                self._transfers[can_id] = _Transfer(counter, repeat=True)
                return self._transfers[can_id]
            if current.state != "broken":
                self.corrupted += 1
                current.state = "broken"
            return None
        if index != 0:
            if self._orphans.get(can_id) != counter:
                self.corrupted += 1
                self._orphans[can_id] = counter
            return None
        if current is not None and current.state == "open":
            self.corrupted += 1                    # cut short by the next transfer
        self._orphans.pop(can_id, None)
        self._transfers[can_id] = _Transfer(counter)
        return self._transfers[can_id]


_FRAMINGS = {"serial": SerialFraming, "canfd": CanFdFraming, "can": ClassicCanFraming}


def make_framing(kind: str) -> Framing:
    try:
        return _FRAMINGS[kind]()
    except KeyError:
        raise ValueError(f"unknown framing {kind!r}; expected one of {sorted(_FRAMINGS)}") from None
