"""Link framings: how a Message becomes frames on a serial line, a CAN FD bus or a classic CAN bus.

Every framing delivers only messages whose own CRC checks (icd.messages); the framing adds the
CAN id (which message, and which tracker) and, for classic CAN, segmentation. See docs/ICD.md.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from cobs import cobs

from .messages import ALL_MESSAGES, CorruptMessage, Message, crc16, message_types_by_id

CANFD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
CAN_SEGMENT_PAYLOAD = 7            # classic CAN: 1 header byte + 7 data bytes per frame
SERIAL_DELIMITER = b"\x00"
_ID_BYTES = 2                      # serial: CAN id, little-endian, ahead of the message
_LINK_CRC_BYTES = 2                # serial: CRC-16 over id + message (the message CRC misses the id)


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

    def feed(self, frame: Frame) -> list[Message]:
        return [message for _, message in self.feed_tagged(frame)]

    @abstractmethod
    def feed_tagged(self, frame: Frame) -> list[tuple[int, Message]]:
        """Like feed, with the CAN id each message came on (tells AST1 from AST2)."""

    def _decode(self, can_id: int, data: bytes) -> Message | None:
        """The message of this id in data[:size], or None (counted) if anything fails."""
        cls = self._types.get(can_id)
        if cls is None or len(data) < cls.size():
            self.corrupted += 1
            return None
        try:
            return cls.decode(data[:cls.size()])
        except CorruptMessage:
            self.corrupted += 1
            return None


class Framing(ABC):
    kind: str

    @abstractmethod
    def encode(self, msg: Message, can_id: int | None = None) -> list[Frame]:
        """Frames for msg on can_id (default msg.CAN_ID; pass TRACKER_CAN_IDS[...] for AST2)."""

    @abstractmethod
    def decoder(self) -> Decoder: ...


# --- serial: COBS(id + message + link CRC) + 0x00 ------------------------------------------------------

class SerialFraming(Framing):
    kind = "serial"

    def encode(self, msg: Message, can_id: int | None = None) -> list[Frame]:
        body = (msg.CAN_ID if can_id is None else can_id).to_bytes(_ID_BYTES, "little") + msg.encode()
        body += crc16(body).to_bytes(_LINK_CRC_BYTES, "little")
        return [Frame(None, cobs.encode(body) + SERIAL_DELIMITER)]

    def decoder(self) -> SerialDecoder:
        return SerialDecoder()


class SerialDecoder(Decoder):
    """Splits the byte stream at 0x00. A chunk that fails whole is searched for a valid frame at
    its tail (garbage ahead of a frame merges with it): COBS adds exactly one byte below 254, so
    each message size gives one candidate suffix."""

    def __init__(self) -> None:
        super().__init__()
        sizes = {cls.size() for cls in ALL_MESSAGES}
        self._encoded_lengths = sorted((s + _ID_BYTES + _LINK_CRC_BYTES + 1 for s in sizes), reverse=True)
        self._buffer = bytearray()

    def feed_tagged(self, frame: Frame) -> list[tuple[int, Message]]:
        self._buffer += frame.data
        *chunks, rest = bytes(self._buffer).split(SERIAL_DELIMITER)
        self._buffer = bytearray(self._trim(rest))
        out = []
        for chunk in chunks:
            if chunk:
                out.extend(self._chunk(chunk))
        return out

    def _trim(self, rest: bytes) -> bytes:
        """Without a delimiter only the last max-frame bytes can still start a frame."""
        keep = self._encoded_lengths[0]
        if len(rest) > keep:
            self.discarded_bytes += len(rest) - keep
            return rest[-keep:]
        return rest

    def _chunk(self, chunk: bytes) -> list[tuple[int, Message]]:
        found = self._try(chunk)
        if found is not None:
            return [found]
        for length in self._encoded_lengths:
            if length < len(chunk):
                found = self._try(chunk[-length:])
                if found is not None:
                    self.discarded_bytes += len(chunk) - length
                    return [found]
        self.corrupted += 1
        return []

    def _try(self, encoded: bytes) -> tuple[int, Message] | None:
        """Silent attempt (the caller counts): bad COBS, link CRC, unknown id, length, CRC -> None."""
        try:
            raw = cobs.decode(encoded)
        except cobs.DecodeError:
            return None
        body, link_crc = raw[:-_LINK_CRC_BYTES], raw[-_LINK_CRC_BYTES:]
        if len(raw) <= _ID_BYTES + _LINK_CRC_BYTES or crc16(body) != int.from_bytes(link_crc, "little"):
            return None
        can_id = int.from_bytes(body[:_ID_BYTES], "little")
        cls = self._types.get(can_id)
        if cls is None or len(body) != _ID_BYTES + cls.size():
            return None
        try:
            return can_id, cls.decode(body[_ID_BYTES:])
        except CorruptMessage:
            return None


# --- CAN FD: one message per frame, zero padded -------------------------------------------

class CanFdFraming(Framing):
    kind = "canfd"

    def encode(self, msg: Message, can_id: int | None = None) -> list[Frame]:
        data = msg.encode()
        padded = data + bytes(canfd_length(len(data)) - len(data))
        return [Frame(msg.CAN_ID if can_id is None else can_id, padded, True)]

    def decoder(self) -> CanFdDecoder:
        return CanFdDecoder()


class CanFdDecoder(Decoder):
    def feed_tagged(self, frame: Frame) -> list[tuple[int, Message]]:
        message = self._decode(frame.arbitration_id, frame.data)
        return [] if message is None else [(frame.arbitration_id, message)]


# --- classic CAN: 7-byte segments behind a (counter << 4 | index) header ------------------

class ClassicCanFraming(Framing):
    kind = "can"

    def __init__(self) -> None:
        self._counters: dict[int, int] = {}   # per CAN id transfer counter, mod 16

    def encode(self, msg: Message, can_id: int | None = None) -> list[Frame]:
        can_id = msg.CAN_ID if can_id is None else can_id
        counter = self._counters.get(can_id, 0)
        self._counters[can_id] = (counter + 1) % 16
        data = msg.encode()
        data += bytes(can_segments(len(data)) * CAN_SEGMENT_PAYLOAD - len(data))
        return [Frame(can_id, bytes([counter << 4 | i]) + data[i * 7:(i + 1) * 7])
                for i in range(len(data) // CAN_SEGMENT_PAYLOAD)]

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

    def feed_tagged(self, frame: Frame) -> list[tuple[int, Message]]:
        cls = self._types.get(frame.arbitration_id)
        if cls is None or len(frame.data) != 8:
            self.corrupted += 1
            return []
        transfer = self._step(frame.arbitration_id, frame.data[0] >> 4, frame.data[0] & 0x0F)
        if transfer is None:
            return []
        transfer.data += frame.data[1:]
        transfer.next_index += 1
        if transfer.next_index < can_segments(cls.size()):
            return []
        transfer.state = "done"
        message = self._decode(frame.arbitration_id, bytes(transfer.data))
        return [] if message is None else [(frame.arbitration_id, message)]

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
