"""The serial framing's bulk paths against the per-frame code they replace (copied here as the
reference): encode_many byte for byte, the decoder's output, counters and buffer on garbage,
truncation, corruption and frames split at arbitrary byte boundaries across reads; icd.crc rows
and the serial checks' CRC algebra against crc_hqx."""
from __future__ import annotations

import binascii
import struct

import numpy as np
from cobs.cobs import DecodeError, decode as cobs_decode, encode as cobs_encode
from hypothesis import given, settings, strategies as st

from icd import crc
from icd.bulk import crc_fill, empty, from_record
from icd.framing import SerialDecoder, make_framing
from icd.messages import ALL_MESSAGES, TRACKER_CAN_IDS, TrackerMessage, message_types_by_id
from icd.serial_checks import LinkChecks
from icd_strategies import any_message

_U16 = struct.Struct("<H")
KNOWN_IDS = sorted(message_types_by_id()) + list(TRACKER_CAN_IDS.values())


def reference_encode(can_ids, messages) -> list[bytes]:
    """The per-frame encoder as it was."""
    out = []
    for can_id, message in zip(can_ids, messages):
        body = _U16.pack(can_id) + message
        out.append(cobs_encode(body + _U16.pack(binascii.crc_hqx(body, 0xFFFF))) + b"\x00")
    return out


class ReferenceDecoder(SerialDecoder):
    """The per-frame decoder as it was (only its counters and sizes inherited): item by item,
    split, trim, try then search."""

    def feed_indexed(self, can_ids, datas):
        out = []
        for k, data in enumerate(datas):
            *chunks, rest = (self._buffer + data).split(b"\x00")
            self._buffer = self._trim(rest)
            for chunk in chunks:
                if chunk:
                    found = self._try(chunk) or self._search(chunk)
                    if found is not None:
                        out.append((k, *found))
        return out

    def _trim(self, rest):
        keep = self._encoded_lengths[0]
        if len(rest) > keep:
            self.discarded_bytes += len(rest) - keep
            return rest[-keep:]
        return rest

    def _search(self, chunk):
        for length in self._encoded_lengths:
            if length < len(chunk):
                found = self._try(chunk[-length:])
                if found is not None:
                    self.discarded_bytes += len(chunk) - length
                    return found
        self.corrupted += 1
        return None

    def _try(self, encoded):
        try:
            raw = cobs_decode(encoded)
        except DecodeError:
            return None
        n = len(raw) - 2
        if n <= 2 or binascii.crc_hqx(raw[:n], 0xFFFF) != raw[n] | raw[n + 1] << 8:
            return None
        can_id = raw[0] | raw[1] << 8
        if self._sizes.get(can_id) != n - 2 or binascii.crc_hqx(raw[2:n - 2], 0xFFFF) != raw[n - 2] | raw[n - 1] << 8:
            return None
        return can_id, raw[2:n]


def reference_raw_ok(raw: bytes) -> bool:
    sizes = {i: cls.size() for i, cls in message_types_by_id().items()}
    n = len(raw) - 2
    if n <= 2 or binascii.crc_hqx(raw[:n], 0xFFFF) != int.from_bytes(raw[n:], "little"):
        return False
    can_id = int.from_bytes(raw[:2], "little")
    return sizes.get(can_id) == n - 2 and \
        binascii.crc_hqx(raw[2:n - 2], 0xFFFF) == int.from_bytes(raw[n - 2:n], "little")


def flip(data: bytes, bit: int) -> bytes:
    out = bytearray(data)
    out[bit // 8 % len(out)] ^= 1 << (bit % 8)
    return bytes(out)


can_ids = st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0xFFFF))
frame_of = any_message.flatmap(lambda m: st.tuples(st.just(m), st.sampled_from(
    [None, *TRACKER_CAN_IDS.values()] if isinstance(m, TrackerMessage) else [None])))
any_frame_of = st.tuples(any_message, st.sampled_from([None, *KNOWN_IDS]))   # some on the wrong id
stream_items = st.lists(st.one_of(
    st.tuples(st.just("msg"), any_frame_of),
    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=150)),
    st.tuples(st.just("corrupt"), any_frame_of, st.integers(0, 10_000)),
    st.tuples(st.just("truncated"), any_frame_of, st.integers(1, 60)),
    st.tuples(st.just("bad message"), any_frame_of, st.integers(0, 10_000)),
    st.tuples(st.just("zeros"), st.integers(1, 3)),
), max_size=40)


def build_stream(items) -> bytes:
    framing, out = make_framing("serial"), b""
    for item in items:
        if item[0] == "zeros":
            out += bytes(item[1])
            continue
        if item[0] == "garbage":
            out += item[1]
            continue
        msg, can_id = item[1]
        frame = framing.encode(msg, can_id)[0].data
        if item[0] == "bad message":            # framed with a good link CRC: only the message CRC fails
            frame = framing.encode_many([msg.CAN_ID if can_id is None else can_id], [flip(msg.encode(), item[2])])[1][0]
        elif item[0] == "corrupt":
            frame = flip(frame, item[2])
        elif item[0] == "truncated":
            frame = frame[:item[2] % len(frame)]
        out += frame
    return out


def cut(stream: bytes, cuts: list[int]) -> list[bytes]:
    pieces, at = [], 0
    for length in cuts:
        pieces.append(stream[at:at + length])
        at += length
    return pieces + [stream[at:]]


def state(decoder) -> tuple:
    return decoder.corrupted, decoder.discarded_bytes, decoder._buffer


@settings(max_examples=300, deadline=None)
@given(items=stream_items, cuts=st.lists(st.integers(0, 90), max_size=40),
       calls=st.lists(st.integers(1, 6), max_size=20))
def test_bulk_decoder_is_the_per_frame_decoder(items, cuts, calls):
    """Reads grouped into calls of several items: the bulk path (always on), the per-chunk path
    (never bulk) and the old decoder give the same messages, frame indices, counters and buffer."""
    pieces = cut(build_stream(items), cuts)
    bulk, chunked, reference = SerialDecoder(), SerialDecoder(), ReferenceDecoder()
    bulk.bulk_min, chunked.bulk_min = 0, 1 << 30
    at = 0
    for size in calls + [len(pieces)]:
        batch, at = pieces[at:at + size], at + size
        expected = reference.feed_indexed([-1] * len(batch), batch)
        assert bulk.feed_indexed([-1] * len(batch), batch) == expected
        assert chunked.feed_indexed([-1] * len(batch), batch) == expected
        assert state(bulk) == state(chunked) == state(reference)


@settings(max_examples=100, deadline=None)
@given(msgs=st.lists(frame_of, min_size=1, max_size=60), cuts=st.lists(st.integers(1, 200), max_size=20))
def test_bulk_decoder_delivers_every_clean_frame(msgs, cuts):
    """Independent truth: whole frames, cut anywhere across reads, all arrive, in order."""
    framing = make_framing("serial")
    stream = b"".join(framing.encode(m, i)[0].data for m, i in msgs)
    decoder = SerialDecoder()
    decoder.bulk_min = 0
    got = [item for piece in cut(stream, cuts) for item in decoder.feed_many([-1], [piece])]
    assert got == [(m.CAN_ID if i is None else i, m.encode()) for m, i in msgs]
    assert state(decoder) == (0, 0, b"")


def test_one_frame_per_item_and_batch_arrays():
    """The harness's pattern: each item one whole frame; feed_batch's arrays match feed_indexed."""
    framing = make_framing("serial")
    msgs = [ALL_MESSAGES[k % len(ALL_MESSAGES)] for k in range(40)]
    frames = [framing.encode(_sample(cls))[0].data for cls in msgs]
    frames[7] = flip(frames[7], 30)
    batch = SerialDecoder().feed_batch([-1] * len(frames), frames)
    reference = ReferenceDecoder().feed_indexed([-1] * len(frames), frames)
    assert batch.indexed() == reference and len(batch) == 39
    assert batch.pairs() == [(i, m) for _, i, m in reference]


def _sample(cls):
    return from_record(cls, crc_fill(empty(cls, 1))[0])


@settings(max_examples=200, deadline=None)
@given(items=st.lists(st.tuples(any_frame_of, st.integers(-1, 600), st.booleans()), min_size=1, max_size=30),
       noise=st.lists(st.binary(max_size=70), max_size=5))
def test_frame_checks_are_the_per_frame_checks(items, noise):
    """LinkChecks.frames_ok on decoded frames: clean, one bit flipped anywhere (the message's own
    CRC failing under a good link CRC, too) and random bytes."""
    raws = []
    for (msg, can_id), bit, in_message in items:
        can_id = msg.CAN_ID if can_id is None else can_id
        message = msg.encode()
        if in_message and bit >= 0:             # a corrupt message framed with a good link CRC
            message, bit = flip(message, bit), -1
        body = _U16.pack(can_id) + message
        raw = body + _U16.pack(binascii.crc_hqx(body, 0xFFFF))
        raws.append(raw if bit < 0 else flip(raw, bit))
    raws += noise
    ok, ids = LinkChecks.get().frames_ok(raws)
    assert ok.tolist() == [reference_raw_ok(r) for r in raws]
    accepted = [r for r, good in zip(raws, ok) if good]
    assert [i for i, good in zip(ids.tolist(), ok) if good] == [int.from_bytes(r[:2], "little") for r in accepted]


@settings(max_examples=200, deadline=None)
@given(pairs=st.lists(st.tuples(can_ids, st.binary(max_size=70)), max_size=30))
def test_encode_many_is_byte_identical(pairs):
    ids, messages = [i for i, _ in pairs], [m for _, m in pairs]
    frame_ids, frames, counts = make_framing("serial").encode_many(ids, messages)
    assert frames == reference_encode(ids, messages)
    assert frame_ids == [-1] * len(pairs) and counts == [1] * len(pairs)


@settings(max_examples=200, deadline=None)
@given(n=st.integers(0, 40), length=st.integers(0, 80), init=st.sampled_from([0xFFFF, 0, 0x1D0F]), data=st.data())
def test_crc_rows_is_crc_hqx(n, length, init, data):
    raw = data.draw(st.binary(min_size=n * length, max_size=n * length))
    matrix = np.frombuffer(raw, np.uint8).reshape(n, length)
    got = crc.rows(matrix, init)
    assert got.dtype == np.uint16
    assert got.tolist() == [binascii.crc_hqx(raw[i * length:(i + 1) * length], init) for i in range(n)]
