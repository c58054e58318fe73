"""What every link framing shares: Frame, the Framing and Decoder interfaces, Received (a batch of
decoded messages as arrays) and the CAN length helpers. The framings are in icd.framing."""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .messages import Message, message_types_by_id

CANFD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
CAN_SEGMENT_PAYLOAD = 7            # classic CAN: 1 header byte + 7 data bytes per frame
SERIAL_DELIMITER = b"\x00"


@dataclass(frozen=True)
class Frame:
    """One link frame: a CAN frame (id + data) or, on serial, a chunk of bytes (id None)."""
    arbitration_id: int | None
    data: bytes
    is_fd: bool = False


@dataclass(frozen=True)
class Received:
    """The messages a decoder completed from one batch of frames, in order (Decoder.feed_batch)."""
    frame: np.ndarray          # (n,) int: the item of the batch that completed each message
    can_id: np.ndarray         # (n,) int
    messages: list[bytes]      # encoded messages, CRC included, each checked

    @classmethod
    def of(cls, found: Sequence[tuple[int, int, bytes]]) -> Received:
        """From feed_indexed's (frame, CAN id, message) triples."""
        frame = np.fromiter((k for k, _, _ in found), np.intp, len(found))
        can_id = np.fromiter((can_id for _, can_id, _ in found), np.intp, len(found))
        return cls(frame, can_id, [message for _, _, message in found])

    def __len__(self) -> int:
        return len(self.messages)

    def pairs(self) -> list[tuple[int, bytes]]:
        """(CAN id, message) of each, as Decoder.feed_many returns them."""
        return list(zip(self.can_id.tolist(), self.messages))

    def indexed(self) -> list[tuple[int, int, bytes]]:
        """(frame, CAN id, message) of each, as Decoder.feed_indexed returns them."""
        return list(zip(self.frame.tolist(), self.can_id.tolist(), self.messages))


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
        self.duplicates = 0         # classic CAN: whole transfers repeated (others pass repeats on as they come)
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

    def feed_batch(self, can_ids: Sequence[int], datas: Sequence[bytes]) -> Received:
        """feed_indexed's messages as arrays (the serial decoder builds them without per-message tuples)."""
        return Received.of(self.feed_indexed(can_ids, datas))

    @abstractmethod
    def feed_indexed(self, can_ids: Sequence[int], datas: Sequence[bytes]) -> list[tuple[int, int, bytes]]:
        """Like feed_many, each message with the index of the frame (item of datas) that completed it."""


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
