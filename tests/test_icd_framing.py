"""Framings: wire bytes by hand, resynchronisation, CAN FD padding, classic CAN segmentation."""
from __future__ import annotations

import binascii

import pytest
from hypothesis import given, settings, strategies as st

from icd.framing import Frame, make_framing
from icd.messages import (ALL_MESSAGES, Ack, Cycle, FswAttitude, FswAttitudeCov, FswControl, FswSample, FswSecond,
                          GroundCommand, Hello, ImuPull, Stop, SunSensorMessage, Sync, ThrusterCommand,
                          TRACKER_CAN_IDS, TrackerMessage, WheelCommand, WheelTach)
from icd_strategies import any_message, can_wire, message_of


def feed_all(decoder, frames):
    return [m for f in frames for m in decoder.feed(f)]


def flip(data: bytes, bit: int) -> bytes:
    out = bytearray(data)
    out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


@pytest.mark.parametrize("kind", ["serial", "canfd", "can"])
@settings(max_examples=60, deadline=None)
@given(msgs=st.lists(any_message, max_size=8))
def test_round_trip_every_framing(kind, msgs):
    framing = make_framing(kind)
    frames = [f for m in msgs for f in framing.encode(m)]
    decoder = framing.decoder()
    assert feed_all(decoder, frames) == msgs
    assert decoder.corrupted == 0


# --- serial -------------------------------------------------------------------------------

def test_serial_wire_bytes_by_hand():
    # Sync(1) on id 0x7F0: f0 07 | 01 00 00 00 | message crc | link crc over all of it;
    # each COBS code byte gives the distance to the next zero
    crc = binascii.crc_hqx(b"\x01\x00\x00\x00", 0xFFFF).to_bytes(2, "little")
    link = binascii.crc_hqx(b"\xf0\x07\x01\x00\x00\x00" + crc, 0xFFFF).to_bytes(2, "little")
    assert 0 not in crc + link
    (frame,) = make_framing("serial").encode(Sync(1))
    assert frame.arbitration_id is None
    assert frame.data == b"\x04\xf0\x07\x01\x01\x01\x05" + crc + link + b"\x00"


def test_serial_id_flip_between_trackers_is_caught():
    # AST1 0x110 and AST2 0x111 differ in one bit and have the same size: the link CRC must catch it
    framing = make_framing("serial")
    from cobs import cobs
    raw = bytearray(cobs.decode(framing.encode(TrackerMessage(1, 1, 2.0, (0, 0, 0, 1), (1, 2, 3)))[0].data[:-1]))
    raw[0] ^= 0x01
    decoder = framing.decoder()
    assert decoder.feed(Frame(None, cobs.encode(bytes(raw)) + b"\x00")) == []
    assert decoder.corrupted == 1


def test_serial_tracker_id_travels_in_header():
    framing = make_framing("serial")
    msg = TrackerMessage(1, 1, 2.0, (0, 0, 0, 1 << 30), (1, 2, 3))
    decoder = framing.decoder()
    got = decoder.feed_tagged(framing.encode(msg, TRACKER_CAN_IDS["ast2"])[0])
    assert got == [(0x111, msg)]


@settings(max_examples=150, deadline=None)
@given(items=st.lists(st.one_of(
    st.tuples(st.just("msg"), any_message),
    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=80)),
    st.tuples(st.just("corrupt"), any_message, st.integers(0, 10_000)),
), max_size=12), cuts=st.lists(st.integers(1, 60), max_size=30))
def test_serial_resynchronises_and_never_decodes_corruption(items, cuts):
    framing = make_framing("serial")
    stream, expected = b"", []
    for item in items:
        if item[0] == "msg":
            stream += framing.encode(item[1])[0].data
            expected.append(item[1])
        elif item[0] == "garbage":
            stream += item[1]
        else:
            data = framing.encode(item[1])[0].data
            stream += flip(data, item[2] % (len(data) * 8))
    stream += b"\x00"       # garbage at the very end must not hold back the last frame
    decoder, chunks, pos = framing.decoder(), [], 0
    for cut in cuts:
        chunks.append(stream[pos:pos + cut])
        pos += cut
    chunks.append(stream[pos:])
    assert feed_all(decoder, [Frame(None, c) for c in chunks]) == expected


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.NAME)
@settings(max_examples=5, deadline=None)
@given(data=st.data())
def test_serial_every_bit_flip_of_a_frame_is_rejected(cls, data):
    framing = make_framing("serial")
    good = Sync(99)
    frame = framing.encode(data.draw(message_of(cls)))[0].data
    tail = framing.encode(good)[0].data
    for bit in range(len(frame) * 8):
        decoder = framing.decoder()
        assert decoder.feed(Frame(None, flip(frame, bit) + tail)) == [good]
        # a flipped delimiter merges the frame into the next one: skipped bytes, not data
        assert decoder.corrupted >= 1 or decoder.discarded_bytes == len(frame)


def test_serial_counters():
    framing = make_framing("serial")
    frame = framing.encode(Ack(5))[0].data
    decoder = framing.decoder()
    assert decoder.feed(Frame(None, b"\x55" * 10 + frame)) == [Ack(5)]
    assert (decoder.corrupted, decoder.discarded_bytes) == (0, 10)
    assert decoder.feed(Frame(None, b"\x11\x22\x00\x33" + frame)) == [Ack(5)]
    assert (decoder.corrupted, decoder.discarded_bytes) == (1, 11)
    bad = bytearray(frame)
    bad[3] ^= 0x01 if bad[3] != 0x01 else 0x02           # stays non-zero: one broken frame
    assert decoder.feed(Frame(None, bytes(bad) + frame)) == [Ack(5)]
    assert decoder.corrupted == 2


def test_serial_long_garbage_is_bounded_and_skipped():
    framing = make_framing("serial")
    decoder = framing.decoder()
    assert decoder.feed(Frame(None, b"\xAA" * 5000)) == []
    assert decoder.feed(Frame(None, framing.encode(Stop(3))[0].data)) == [Stop(3)]
    assert decoder.discarded_bytes == 5000


def test_serial_unknown_id_is_corrupted():
    from cobs import cobs
    decoder = make_framing("serial").decoder()
    body = Sync(1).encode()
    assert decoder.feed(Frame(None, cobs.encode(b"\x23\x01" + body) + b"\x00")) == []
    assert decoder.corrupted == 1


# --- CAN FD -------------------------------------------------------------------------------

# message sizes (CRC included) and the CAN FD data length each is padded to, worked by hand
FD_LENGTHS = {ImuPull: (38, 48), TrackerMessage: (34, 48), Sync: (6, 6), Stop: (6, 6), Ack: (6, 6),
              Hello: (26, 32), FswSample: (32, 32), FswSecond: (36, 48),
              FswAttitude: (58, 64), FswAttitudeCov: (58, 64), SunSensorMessage: (8, 8), WheelTach: (28, 32),
              GroundCommand: (26, 32), Cycle: (7, 7), WheelCommand: (24, 24), ThrusterCommand: (24, 24),
              FswControl: (44, 48)}


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.NAME)
@settings(max_examples=10)
@given(data=st.data())
def test_canfd_padding(cls, data):
    size, padded = FD_LENGTHS[cls]
    msg = data.draw(message_of(cls))
    (frame,) = make_framing("canfd").encode(msg)
    assert (frame.arbitration_id, frame.is_fd, len(frame.data)) == (cls.CAN_ID, True, padded)
    assert frame.data[:size] == can_wire(cls.CAN_ID, msg.encode()) and frame.data[size:] == bytes(padded - size)


def test_canfd_checks():
    framing = make_framing("canfd")
    msg = ImuPull(1, 2.0, bytes(24))
    (frame,) = framing.encode(msg)
    decoder = framing.decoder()
    padding_flip = Frame(frame.arbitration_id, flip(frame.data, 40 * 8), True)
    assert decoder.feed(padding_flip) == [msg]                     # padding is not data
    for bit in range(38 * 8):
        assert decoder.feed(Frame(frame.arbitration_id, flip(frame.data, bit), True)) == []
    assert decoder.feed(Frame(0x123, frame.data, True)) == []       # unknown id
    assert decoder.feed(Frame(frame.arbitration_id, frame.data[:32], True)) == []   # short
    assert decoder.corrupted == 38 * 8 + 2


def test_canfd_both_trackers():
    framing = make_framing("canfd")
    msg = TrackerMessage(3, 1, 5.5, (1, 2, 3, 4), (5, 6, 7))
    decoder = framing.decoder()
    frames = framing.encode(msg, TRACKER_CAN_IDS["ast1"]) + framing.encode(msg, TRACKER_CAN_IDS["ast2"])
    assert [decoder.feed_tagged(f) for f in frames] == [[(0x110, msg)], [(0x111, msg)]]


# --- classic CAN --------------------------------------------------------------------------

def test_can_segment_headers_and_payload():
    framing = make_framing("can")
    msg = ImuPull(1, 2.0, bytes(range(24)))
    first, second = framing.encode(msg), framing.encode(msg)
    assert len(first) == 6                                  # ceil(38 / 7)
    assert [f.data[0] for f in first] == [0x00, 0x01, 0x02, 0x03, 0x04, 0x05]
    assert [f.data[0] for f in second] == [0x10, 0x11, 0x12, 0x13, 0x14, 0x15]
    assert all(len(f.data) == 8 and not f.is_fd and f.arbitration_id == 0x100 for f in first)
    assert b"".join(f.data[1:] for f in first) == can_wire(0x100, msg.encode()) + bytes(4)


def test_can_counter_wraps_mod_16_per_id():
    framing = make_framing("can")
    heads = [framing.encode(Ack(i))[0].data[0] for i in range(17)]
    assert heads == [(i % 16) << 4 for i in range(17)]
    assert framing.encode(Sync(0))[0].data[0] == 0x00      # another id, its own counter


def _pull(i: int) -> ImuPull:
    return ImuPull(i, i * 0.01, bytes([i % 256]) * 24)


@pytest.mark.parametrize("fault", ["drop", "duplicate", "swap"])
def test_can_broken_transfer_is_discarded_and_counted(fault):
    framing = make_framing("can")
    a, b, c = framing.encode(_pull(1)), framing.encode(_pull(2)), framing.encode(_pull(3))
    if fault == "drop":
        del b[2]
    elif fault == "duplicate":
        b.insert(3, b[2])
    else:
        b[2], b[3] = b[3], b[2]
    decoder = framing.decoder()
    assert feed_all(decoder, a + b + c) == [_pull(1), _pull(3)]
    assert decoder.corrupted == 1


def test_can_repeated_single_frame_and_crc_failure():
    framing = make_framing("can")
    decoder = framing.decoder()
    (ack,) = framing.encode(Ack(9))
    assert feed_all(decoder, [ack, ack]) == [Ack(9), Ack(9)]        # a duplicate transfer (issue 10)
    assert (decoder.corrupted, decoder.duplicates) == (0, 1)
    frames = framing.encode(_pull(4))
    frames[1] = Frame(frames[1].arbitration_id, flip(frames[1].data, 20))
    assert feed_all(decoder, frames) == []
    assert decoder.corrupted == 1
    assert feed_all(decoder, [Frame(0x100, bytes(7)), Frame(0x555, bytes(8))]) == []
    assert decoder.corrupted == 3


def test_can_interleaved_ids_reassemble():
    framing = make_framing("can")
    t = TrackerMessage(1, 1, 1.0, (1, 2, 3, 4), (1, 1, 1))
    a1, a2 = framing.encode(t, 0x110), framing.encode(t, 0x111)
    mixed = [f for pair in zip(a1, a2) for f in pair]
    decoder = framing.decoder()
    assert [tm for f in mixed for tm in decoder.feed_tagged(f)] == [(0x110, t), (0x111, t)]


@settings(max_examples=200, deadline=None)
@given(n=st.integers(1, 40), faults=st.lists(st.tuples(
    st.sampled_from(["drop", "duplicate", "swap"]), st.integers(0, 10_000)), max_size=8))
def test_can_faults_property(n, faults):
    """Under drops, duplicates and swaps: only sent messages, in order, twice only if duplicated
    (a whole transfer again is a duplicate transfer); untouched ones all arrive."""
    framing = make_framing("can")
    sent = [_pull(i) for i in range(n)]
    frames = [(i, f) for i, m in enumerate(sent) for f in framing.encode(m)]
    touched = set()
    for kind, where in faults:
        k = where % len(frames)
        if kind == "drop" and len(frames) > 1:
            touched.add(frames.pop(k)[0])
        elif kind == "duplicate":
            frames.insert(k, frames[k])
            touched.add(frames[k][0])
        elif kind == "swap" and k + 1 < len(frames):
            frames[k], frames[k + 1] = frames[k + 1], frames[k]
            touched.update((frames[k][0], frames[k + 1][0]))
    got = feed_all(framing.decoder(), [f for _, f in frames])
    positions = [sent.index(m) for m in got]
    assert positions == sorted(positions)
    assert all(p in touched for p in positions if positions.count(p) > 1)
    assert set(range(n)) - touched <= set(positions)


def test_serial_keeps_the_longest_frame_without_a_delimiter():
    """docs/ICD.md 4.1: without a delimiter only the last 63 bytes are kept: FSW_ATTITUDE's 58
    message bytes + 2 id + 2 link CRC + 1 COBS code byte, worked by hand. A frame that starts
    behind any amount of delimiter-free garbage is still found, and every garbage byte is counted."""
    import re
    from pathlib import Path
    text = (Path(__file__).resolve().parents[1] / "docs" / "ICD.md").read_text()
    kept = int(re.search(r"Without a delimiter only the last\s+(\d+) bytes", text).group(1))
    assert kept == 58 + 2 + 2 + 1 == len(make_framing("serial").encode(FswAttitude(1, 7, 0, 1, 0, 2.0, (0, 0, 0, 1),
                                                                                     (1.0, 2.0, 3.0), (4.0, 5.0, 6.0)))[0].data) - 1
    framing = make_framing("serial")
    decoder = framing.decoder()
    assert decoder.feed(Frame(None, b"\x5a" * 1000)) == []
    assert decoder.discarded_bytes == 1000 - kept
    msg = FswAttitudeCov(3, (1.0,) * 6, (0.5,) * 3, 2.0, (0.25,) * 3)
    assert decoder.feed(framing.encode(msg)[0]) == [msg]
    assert (decoder.discarded_bytes, decoder.corrupted) == (1000, 0)
