"""Link framings: how a Message becomes frames on a serial line, a CAN FD bus or a classic CAN bus.

Every framing delivers only messages whose own CRC checks (icd.messages); the framing adds the
CAN id (which message, and which tracker) and, for classic CAN, segmentation. See docs/ICD.md.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Sequence

import struct
from binascii import crc_hqx as _crc_hqx

from cobs.cobs import DecodeError, decode as cobs_decode, encode as cobs_encode

from .messages import Message, crc16, message_types_by_id

CANFD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
CAN_SEGMENT_PAYLOAD = 7            # classic CAN: 1 header byte + 7 data bytes per frame
SERIAL_DELIMITER = b"\x00"
_ID_BYTES = 2                      # serial: CAN id, little-endian, ahead of the message
_LINK_CRC_BYTES = 2                # serial: CRC-16 over id + message (the message CRC misses the id)
_U16 = struct.Struct("<H")


@dataclass(frozen=True)
class Frame:
    """One link frame: a CAN frame (id + data) or, on serial, a chunk of bytes (id None)."""
    arbitration_id: int | None
    data: bytes
    is_fd: bool = False


def canfd_length(size: int) -> int:
    """Smallest valid CAN FD data length holding `size` bytes."""
    for length in CANFD_LENGTHS:
        if length >= size:
            return length
    raise ValueError(f"{size} bytes do not fit one CAN FD frame")


def can_segments(size: int) -> int:
    return -(-size // CAN_SEGMENT_PAYLOAD)


class Decoder(ABC):
    """Stateful receiver: frames in, checked messages out; failures are counted, never returned."""

    def __init__(self) -> None:
        self.corrupted = 0          # frames/transfers that failed a check
        self.discarded_bytes = 0    # serial bytes skipped while resynchronising
        self._types = message_types_by_id()
        self._sizes = {can_id: cls.size() for can_id, cls in self._types.items()}

    def feed(self, frame: Frame) -> list[Message]:
        return [message for _, message in self.feed_tagged(frame)]

    def feed_tagged(self, frame: Frame) -> list[tuple[int, Message]]:
        """Message objects, with the CAN id each came on (tells AST1 from AST2)."""
        ids = [-1 if frame.arbitration_id is None else frame.arbitration_id]
        return [(can_id, self._types[can_id].decode(data)) for can_id, data in self.feed_many(ids, [frame.data])]

    def feed_many(self, can_ids: Sequence[int], datas: Sequence[bytes]) -> list[tuple[int, bytes]]:
        """(CAN id, encoded message) of every message completed by these frames, in order: each
        has passed every check of the framing and its own CRC (icd.bulk decodes them in bulk)."""
        return [(can_id, message) for _, can_id, message in self.feed_indexed(can_ids, datas)]

    @abstractmethod
    def feed_indexed(self, can_ids: Sequence[int], datas: Sequence[bytes]) -> list[tuple[int, int, bytes]]:
        """Like feed_many, each message with the index of the frame (item of datas) that completed it."""

    def _checked(self, can_id: int, data: bytes) -> bytes | None:
        """The message of this id in data[:size] if its length and CRC check, else None (counted)."""
        size = self._sizes.get(can_id)
        if size is None or len(data) < size or crc16(data[:size - 2]) != int.from_bytes(data[size - 2:size], "little"):
            self.corrupted += 1
            return None
        return data[:size]


class Framing(ABC):
    kind: str
    is_fd: bool = False

    def encode(self, msg: Message, can_id: int | None = None) -> list[Frame]:
        """Frames for msg on can_id (default msg.CAN_ID; pass TRACKER_CAN_IDS[...] for AST2)."""
        ids, datas, _ = self.encode_many([msg.CAN_ID if can_id is None else can_id], [msg.encode()])
        return [Frame(None if i < 0 else i, d, self.is_fd) for i, d in zip(ids, datas)]

    @abstractmethod
    def encode_many(self, can_ids: Sequence[int], messages: Sequence[bytes]) -> tuple[list[int], list[bytes], list[int]]:
        """(frame ids, frame bytes, frames per message) of encoded messages, in order. Serial frames
        have id -1; a classic-CAN message takes several frames, every other framing one."""

    @abstractmethod
    def decoder(self) -> Decoder: ...


# --- serial: COBS(id + message + link CRC) + 0x00 ------------------------------------------------------

class SerialFraming(Framing):
    kind = "serial"

    def encode_many(self, can_ids: Sequence[int], messages: Sequence[bytes]) -> tuple[list[int], list[bytes], list[int]]:
        frames, crc, pack = [], _crc_hqx, _U16.pack
        for can_id, message in zip(can_ids, messages):
            body = pack(can_id) + message
            frames.append(cobs_encode(body + pack(crc(body, 0xFFFF))) + SERIAL_DELIMITER)
        return [-1] * len(frames), frames, [1] * len(frames)

    def decoder(self) -> SerialDecoder:
        return SerialDecoder()


class SerialDecoder(Decoder):
    """Splits the byte stream at 0x00. A chunk that fails whole is searched for a valid frame at
    its tail (garbage ahead of a frame merges with it): COBS adds exactly one byte below 254, so
    each message size gives one candidate suffix."""

    def __init__(self) -> None:
        super().__init__()
        self._encoded_lengths = sorted({s + _ID_BYTES + _LINK_CRC_BYTES + 1 for s in self._sizes.values()},
                                       reverse=True)
        self._buffer = b""

    def feed_indexed(self, can_ids: Sequence[int], datas: Sequence[bytes]) -> list[tuple[int, int, bytes]]:
        out = []
        for k, data in enumerate(datas):
            if self._buffer or data[-1:] != SERIAL_DELIMITER or data.count(SERIAL_DELIMITER) != 1:
                *chunks, rest = (self._buffer + data).split(SERIAL_DELIMITER)
                self._buffer = self._trim(rest)
            else:                                   # the usual case: exactly one whole frame
                chunks = [data[:-1]]
            for chunk in chunks:
                if chunk:
                    found = self._try(chunk) or self._search(chunk)
                    if found is not None:
                        out.append((k, *found))
        return out

    def _trim(self, rest: bytes) -> bytes:
        """Without a delimiter only the last max-frame bytes can still start a frame."""
        keep = self._encoded_lengths[0]
        if len(rest) > keep:
            self.discarded_bytes += len(rest) - keep
            return rest[-keep:]
        return rest

    def _search(self, chunk: bytes) -> tuple[int, bytes] | None:
        for length in self._encoded_lengths:
            if length < len(chunk):
                found = self._try(chunk[-length:])
                if found is not None:
                    self.discarded_bytes += len(chunk) - length
                    return found
        self.corrupted += 1
        return None

    def _try(self, encoded: bytes) -> tuple[int, bytes] | None:
        """Silent attempt (the caller counts): bad COBS, link CRC, unknown id, length, CRC -> None."""
        try:
            raw = cobs_decode(encoded)
        except DecodeError:
            return None
        n = len(raw) - _LINK_CRC_BYTES
        if n <= _ID_BYTES or _crc_hqx(raw[:n], 0xFFFF) != raw[n] | raw[n + 1] << 8:
            return None
        can_id = raw[0] | raw[1] << 8
        if self._sizes.get(can_id) != n - _ID_BYTES or \
                _crc_hqx(raw[_ID_BYTES:n - 2], 0xFFFF) != raw[n - 2] | raw[n - 1] << 8:
            return None
        return can_id, raw[_ID_BYTES:n]


# --- CAN FD: one message per frame, zero padded -------------------------------------------

class CanFdFraming(Framing):
    kind = "canfd"
    is_fd = True

    def encode_many(self, can_ids: Sequence[int], messages: Sequence[bytes]) -> tuple[list[int], list[bytes], list[int]]:
        frames = [m + bytes(canfd_length(len(m)) - len(m)) for m in messages]
        return list(can_ids), frames, [1] * len(frames)

    def decoder(self) -> CanFdDecoder:
        return CanFdDecoder()


class CanFdDecoder(Decoder):
    def feed_indexed(self, can_ids: Sequence[int], datas: Sequence[bytes]) -> list[tuple[int, int, bytes]]:
        out = []
        for k, (can_id, data) in enumerate(zip(can_ids, datas)):
            message = self._checked(can_id, data)
            if message is not None:
                out.append((k, can_id, message))
        return out


# --- classic CAN: 7-byte segments behind a (counter << 4 | index) header ------------------

class ClassicCanFraming(Framing):
    kind = "can"

    def __init__(self) -> None:
        self._counters: dict[int, int] = {}   # per CAN id transfer counter, mod 16

    def encode_many(self, can_ids: Sequence[int], messages: Sequence[bytes]) -> tuple[list[int], list[bytes], list[int]]:
        ids, frames, counts = [], [], []
        for can_id, data in zip(can_ids, messages):
            counter = self._counters.get(can_id, 0)
            self._counters[can_id] = (counter + 1) % 16
            data += bytes(can_segments(len(data)) * CAN_SEGMENT_PAYLOAD - len(data))
            n = len(data) // CAN_SEGMENT_PAYLOAD
            frames += [bytes([counter << 4 | i]) + data[i * 7:(i + 1) * 7] for i in range(n)]
            ids += [can_id] * n
            counts.append(n)
        return ids, frames, counts

    def decoder(self) -> ClassicCanDecoder:
        return ClassicCanDecoder()


@dataclass
class _Transfer:
    counter: int
    state: str = "open"       # "open" (collecting), "broken" (counted), "done" (delivered)
    next_index: int = 0
    data: bytearray = field(default_factory=bytearray)


class ClassicCanDecoder(Decoder):
    """Reassembles per CAN id. A gap, repeat or reordering breaks the transfer (counted once) and
    its remaining segments are ignored; a repeat of a delivered transfer counts too. A stray
    segment of another transfer (its start lost, or late) is counted and leaves the open one alone."""

    def __init__(self) -> None:
        super().__init__()
        self._transfers: dict[int, _Transfer] = {}
        self._orphans: dict[int, int] = {}       # per id: counter of a transfer seen without its start
        self._segments = {can_id: can_segments(size) for can_id, size in self._sizes.items()}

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
            message = self._checked(can_id, bytes(transfer.data))
            if message is not None:
                out.append((k, can_id, message))
        return out

    def _step(self, can_id: int, counter: int, index: int) -> _Transfer | None:
        """The open transfer this segment extends, or None if it breaks, repeats or strays."""
        current = self._transfers.get(can_id)
        if current is not None and current.counter == counter:
            if current.state == "open" and current.next_index == index:
                return current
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
