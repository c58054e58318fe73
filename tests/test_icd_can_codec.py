"""The CAN framings' faster encode/decode loops against plain reference loops written from
docs/ICD.md 4.2/4.3 (the CRC field carries the check over id and body: icd_strategies.can_wire)."""
from __future__ import annotations

import binascii

from hypothesis import given, settings, strategies as st

from icd.framing import CANFD_LENGTHS, make_framing
from icd.messages import message_types_by_id
from icd_strategies import can_wire

SIZES = {i: cls.size() for i, cls in message_types_by_id().items()}
can_ids = st.one_of(st.sampled_from(sorted(SIZES)), st.integers(0, 0x7FF))


def reference_canfd_encode(can_ids, messages: list[bytes]) -> list[bytes]:
    return [can_wire(i, m) + bytes(next(n for n in CANFD_LENGTHS if n >= len(m)) - len(m))
            for i, m in zip(can_ids, messages)]


def reference_canfd_decode(can_ids, datas) -> tuple[list, int]:
    """Accepted: the id's size fits and the CRC field is the CRC over id + body; delivered: the
    body with its own CRC (what the message had before it was sent)."""
    out, corrupted = [], 0
    for k, (can_id, data) in enumerate(zip(can_ids, datas)):
        size = SIZES.get(can_id)
        if size is None or len(data) < size or binascii.crc_hqx(can_id.to_bytes(2, "little") + data[:size - 2],
                                                               0xFFFF) != int.from_bytes(data[size - 2:size], "little"):
            corrupted += 1
        else:
            body = data[:size - 2]
            out.append((k, can_id, body + binascii.crc_hqx(body, 0xFFFF).to_bytes(2, "little")))
    return out, corrupted


def reference_can_encode(counters: dict, can_ids, messages) -> tuple[list, list, list]:
    ids, frames, counts = [], [], []
    for can_id, data in zip(can_ids, messages):
        counter = counters.get(can_id, 0)
        counters[can_id] = (counter + 1) % 16
        data = can_wire(can_id, data)
        data += bytes(-(-len(data) // 7) * 7 - len(data))
        n = len(data) // 7
        frames += [bytes([counter << 4 | i]) + data[i * 7:(i + 1) * 7] for i in range(n)]
        ids += [can_id] * n
        counts.append(n)
    return ids, frames, counts


@settings(max_examples=200, deadline=None)
@given(pairs=st.lists(st.tuples(can_ids, st.binary(max_size=64)), max_size=30))
def test_canfd_encode_is_byte_identical(pairs):
    ids, messages = [i for i, _ in pairs], [m for _, m in pairs]
    assert make_framing("canfd").encode_many(ids, messages) == (ids, reference_canfd_encode(ids, messages), [1] * len(ids))


@settings(max_examples=200, deadline=None)
@given(frames=st.lists(st.tuples(can_ids, st.binary(max_size=64), st.booleans()), max_size=30))
def test_canfd_decode_is_the_reference(frames):
    """Random frames, and well-formed ones (valid CRC, padded) for a known id."""
    ids, datas = [], []
    for can_id, data, well_formed in frames:
        if well_formed and can_id in SIZES:
            body = (data * SIZES[can_id])[:SIZES[can_id] - 2]
            data = reference_canfd_encode([can_id], [body + binascii.crc_hqx(body, 0xFFFF).to_bytes(2, "little")])[0]
        ids.append(can_id)
        datas.append(data)
    decoder = make_framing("canfd").decoder()
    expected, corrupted = reference_canfd_decode(ids, datas)
    assert decoder.feed_indexed(ids, datas) == expected
    assert decoder.corrupted == corrupted


@settings(max_examples=200, deadline=None)
@given(batches=st.lists(st.lists(st.tuples(st.sampled_from([0x100, 0x110, 0x7F1]), st.binary(max_size=70)),
                                 max_size=20), max_size=4))
def test_can_encode_is_byte_identical(batches):
    """Segments, headers and the per-id transfer counters, across several calls."""
    framing, counters = make_framing("can"), {}
    for pairs in batches:
        ids, messages = [i for i, _ in pairs], [m for _, m in pairs]
        assert framing.encode_many(ids, messages) == reference_can_encode(counters, ids, messages)
