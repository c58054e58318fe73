"""Serial framing: COBS(u16 CAN id + message + u16 link CRC) + 0x00 (docs/ICD.md section 4.1).

The decoder takes a batch of reads in bulk: one split at the delimiters, one COBS decode and one
crc_hqx per frame (C calls driven by map), then every check of every frame in a few numpy calls
(icd.serial_checks). Any frame that fails them goes through the reference path, one chunk at a
time (`_try`, then the tail search of `_search`), so what is accepted, rejected and counted is
exactly what the per-frame decoder does; small batches take the reference path directly.
"""
from __future__ import annotations

from binascii import crc_hqx
from typing import Sequence

import numpy as np
from cobs.cobs import DecodeError, decode as cobs_decode, encode as cobs_encode

from .crc import INIT
from .framing_base import SERIAL_DELIMITER, Decoder, Framing, Received
from .serial_checks import ID_BYTES, LINK_CRC_BYTES, U16, LinkChecks

class SerialFraming(Framing):
    kind = "serial"

    def __init__(self) -> None:
        checks = LinkChecks.get()        # per message type's id: header bytes, CRC register after them
        self._head, self._register = checks.head, checks.register

    def encode_many(self, can_ids: Sequence[int], messages: Sequence[bytes]) -> tuple[list[int], list[bytes], list[int]]:
        try:
            frames = _frames(can_ids, messages, self._head, self._register)
        except KeyError:                 # an id without a message type (tests, fault injection)
            head = {i: U16.pack(i) for i in set(can_ids)}
            frames = _frames(can_ids, messages, head, {i: crc_hqx(h, INIT) for i, h in head.items()})
        return [-1] * len(frames), frames, [1] * len(frames)

    def decoder(self) -> SerialDecoder:
        return SerialDecoder()


def _frames(can_ids: Sequence[int], messages: Sequence[bytes], head: dict[int, bytes],
            register: dict[int, int]) -> list[bytes]:
    """A plain loop over the C calls (crc_hqx, COBS): measured faster than map() chains and than
    a numpy COBS at a second's ~100 frames. The link CRC runs on from the header's register."""
    frames, pack = [], U16.pack
    for can_id, message in zip(can_ids, messages):
        frames.append(cobs_encode(head[can_id] + message + pack(crc_hqx(message, register[can_id]))) + SERIAL_DELIMITER)
    return frames


def _cobs_decode_each(chunks: list[bytes]) -> list[bytes]:
    """COBS-decoded chunks; b"" (never a valid frame) for those that do not decode."""
    try:
        return list(map(cobs_decode, chunks))
    except DecodeError:
        out = []
        for chunk in chunks:
            try:
                out.append(cobs_decode(chunk))
            except DecodeError:
                out.append(b"")
        return out


class SerialDecoder(Decoder):
    """Splits the byte stream at 0x00. A chunk that fails whole is searched for a valid frame at
    its tail (garbage ahead of a frame merges with it): COBS adds exactly one byte below 254, so
    each message size gives one candidate suffix. Without a delimiter only the last max-frame
    bytes are kept (trimmed after each item of a batch, as if the items came one at a time)."""

    bulk_min = 8        # chunks in a batch from which the numpy checks are used (a perf choice only)

    def __init__(self) -> None:
        super().__init__()
        self._encoded_lengths = sorted({s + ID_BYTES + LINK_CRC_BYTES + 1 for s in self._sizes.values()},
                                       reverse=True)
        self._checks = LinkChecks.get()
        self._buffer = b""

    def feed_indexed(self, can_ids: Sequence[int], datas: Sequence[bytes]) -> list[tuple[int, int, bytes]]:
        return self.feed_batch(can_ids, datas).indexed()

    def feed_batch(self, can_ids: Sequence[int], datas: Sequence[bytes]) -> Received:
        buffered = len(self._buffer)
        chunks = (self._buffer + (datas[0] if len(datas) == 1 else b"".join(datas))).split(SERIAL_DELIMITER)
        self._buffer = self._trim(chunks.pop())
        if not chunks:
            return Received.of([])
        frame, trimmed = self._positions(chunks, datas, buffered)
        if len(chunks) < self.bulk_min:
            return self._each(chunks, frame, trimmed, None, None)
        raws = _cobs_decode_each(chunks)
        ok, ids = self._checks.frames_ok(raws)
        if ok.all():
            return Received(frame, ids, [raw[ID_BYTES:-LINK_CRC_BYTES] for raw in raws])
        return self._each(chunks, frame, trimmed, ok.tolist(), (ids, raws))

    def _positions(self, chunks: list[bytes], datas: Sequence[bytes],
                   buffered: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Per chunk: the item of datas holding its delimiter, and the bytes the per-item trim
        would have dropped from it (None: none can, the batch being one item)."""
        if len(datas) == 1:
            return np.zeros(len(chunks), np.intp), None
        lengths = np.fromiter(map(len, chunks), np.intp, len(chunks))
        items = np.fromiter(map(len, datas), np.intp, len(datas))
        if not buffered and len(items) == len(lengths) and np.array_equal(items, lengths + 1):
            return np.arange(len(lengths)), None                # each item one whole frame
        ends = np.cumsum(lengths + 1) - 1                       # each delimiter, in the stream
        bounds = buffered + np.cumsum(items)
        frame = np.searchsorted(bounds, ends, side="right")
        item_start = np.concatenate([[0], bounds])[frame]
        before = item_start - (ends - lengths)                  # chunk bytes from earlier items
        return frame, np.maximum(before - self._encoded_lengths[0], 0)

    def _each(self, chunks: list[bytes], frame: np.ndarray, trimmed: np.ndarray | None,
              ok: list[bool] | None, checked: tuple[np.ndarray, list[bytes]] | None) -> Received:
        """Chunk by chunk, in order: checked ones as they are, the others the reference way."""
        out = []
        for j, chunk in enumerate(chunks):
            if not chunk:
                continue
            if ok is not None and ok[j]:
                ids, raws = checked
                out.append((int(frame[j]), int(ids[j]), raws[j][ID_BYTES:-LINK_CRC_BYTES]))
                continue
            cut = 0 if trimmed is None else int(trimmed[j])
            self.discarded_bytes += cut
            found = self._try(chunk[cut:]) or self._search(chunk[cut:])
            if found is not None:
                out.append((int(frame[j]), *found))
        return Received.of(out)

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
        n = len(raw) - LINK_CRC_BYTES
        if n <= ID_BYTES or crc_hqx(raw[:n], INIT) != raw[n] | raw[n + 1] << 8:
            return None
        can_id = raw[0] | raw[1] << 8
        if self._sizes.get(can_id) != n - ID_BYTES or \
                crc_hqx(raw[ID_BYTES:n - 2], INIT) != raw[n - 2] | raw[n - 1] << 8:
            return None
        return can_id, raw[ID_BYTES:n]
