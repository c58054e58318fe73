"""CAN framings (issue 10): the frame's check covers the CAN id, and a duplicated classic-CAN
transfer is a duplicate, not a corruption.

Truth is written out here from docs/ICD.md 4.2/4.3: the CRC field of a message on CAN carries
CRC-16/CCITT-FALSE over the id's two little-endian bytes and the message bytes before the CRC.
"""
from __future__ import annotations

import binascii

import pytest
from hypothesis import given, settings, strategies as st

from icd.framing import Frame, make_framing
from icd.messages import (Ack, FswAttitude, FswAttitudeCov, ImuPull, Stop, Sync, TrackerMessage,
                          message_types_by_id)
from icd_strategies import message_of

TYPES = message_types_by_id()
SIZES = {can_id: cls.size() for can_id, cls in TYPES.items()}
# every ordered pair of distinct ids whose messages have the same size: a relabelled frame of
# one is a well-formed frame of the other unless the check covers the id
SAME_SIZE = sorted((a, b) for a in SIZES for b in SIZES if a != b and SIZES[a] == SIZES[b])


def wire_crc(can_id: int, message: bytes) -> bytes:
    return binascii.crc_hqx(can_id.to_bytes(2, "little") + message[:-2], 0xFFFF).to_bytes(2, "little")


def test_the_same_size_pairs_include_the_issue_s_examples():
    for pair in [(0x110, 0x111), (0x7F0, 0x7F1), (0x7F1, 0x7F3), (0x220, 0x221)]:
        assert pair in SAME_SIZE


@pytest.mark.parametrize("kind", ["canfd", "can"])
@pytest.mark.parametrize("pair", SAME_SIZE, ids=lambda p: f"{p[0]:#x}->{p[1]:#x}")
@settings(max_examples=10, deadline=None)
@given(data=st.data())
def test_a_relabelled_frame_is_rejected(kind, pair, data):
    """On udp_multicast nothing else checks the id: AST1 must not arrive as AST2, SYNC as ACK, ..."""
    sent, relabelled = pair
    msg = data.draw(message_of(TYPES[sent]))
    framing = make_framing(kind)
    frames = [Frame(relabelled, f.data, f.is_fd) for f in framing.encode(msg, sent)]
    decoder = framing.decoder()
    assert [m for f in frames for m in decoder.feed(f)] == []
    assert decoder.corrupted == 1


@pytest.mark.parametrize("kind", ["canfd", "can"])
@pytest.mark.parametrize("bit", range(11))
def test_every_id_bit_flip_of_sync_is_rejected(kind, bit):
    """SYNC(7) relabelled by one flipped bit of its 11-bit id: unknown ids and other sizes fail
    their own checks, ACK (one bit away, same size) must fail the id check."""
    framing = make_framing(kind)
    (frame,) = framing.encode(Sync(7))
    target = frame.arbitration_id ^ 1 << bit
    decoder = framing.decoder()
    assert decoder.feed(Frame(target, frame.data, frame.is_fd)) == []
    # classic CAN: the first segment of a longer message (HELLO) waits for the rest, uncounted
    waiting = kind == "can" and SIZES.get(target, 0) > 7
    assert decoder.corrupted == (0 if waiting else 1)


def test_canfd_wire_bytes_by_hand():
    # Sync(1) on 0x7F0: 01 00 00 00, then CRC over f0 07 01 00 00 00 in the CRC's place
    crc = binascii.crc_hqx(b"\xf0\x07\x01\x00\x00\x00", 0xFFFF).to_bytes(2, "little")
    assert crc != Sync(1).encode()[-2:]
    (frame,) = make_framing("canfd").encode(Sync(1))
    assert (frame.arbitration_id, frame.data) == (0x7F0, b"\x01\x00\x00\x00" + crc)


@pytest.mark.parametrize("cls", [ImuPull, TrackerMessage, FswAttitude, FswAttitudeCov], ids=lambda c: c.NAME)
@settings(max_examples=10, deadline=None)
@given(data=st.data())
def test_wire_carries_the_id_crc_and_delivers_the_message(cls, data):
    """CAN FD and classic CAN carry the same wire bytes; both deliver the message itself (its own
    CRC, as on serial), so recordings and FSW outputs do not depend on the link."""
    msg = data.draw(message_of(cls))
    can_id = 0x111 if cls is TrackerMessage else cls.CAN_ID
    encoded = msg.encode()
    wire = encoded[:-2] + wire_crc(can_id, encoded)
    (fd,) = make_framing("canfd").encode(msg, can_id)
    assert fd.data[:len(wire)] == wire and not any(fd.data[len(wire):])
    classic = make_framing("can").encode(msg, can_id)
    assert b"".join(f.data[1:] for f in classic)[:len(wire)] == wire
    for kind, frames in (("canfd", [fd]), ("can", classic)):
        decoder = make_framing(kind).decoder()
        assert [t for f in frames for t in decoder.feed_tagged(f)] == [(can_id, msg)]


@pytest.mark.parametrize("kind", ["canfd", "can"])
def test_a_bad_message_crc_stays_bad_on_the_wire(kind):
    """The encoder folds the id into the message's CRC, it does not recompute it: a message
    handed over with a wrong CRC (fault injection, a broken FSW) is still rejected."""
    framing = make_framing(kind)
    bad = bytearray(Ack(3).encode())
    bad[-1] ^= 0x40
    ids, frames, _ = framing.encode_many([Ack.CAN_ID], [bytes(bad)])
    decoder = framing.decoder()
    assert decoder.feed_many(ids, frames) == []
    assert decoder.corrupted == 1


# --- classic CAN: duplicated transfers ----------------------------------------------------

def _pull(i: int) -> ImuPull:
    return ImuPull(i, i * 0.01, bytes([i % 256]) * 24)


def test_can_duplicated_transfer_is_delivered_again_not_counted_corrupt():
    """The harness duplicates a whole transfer (harness.links.DownlinkFaults); serial and CAN FD
    deliver the copy, and the FSW's sequence check drops it. Classic CAN must do the same."""
    framing = make_framing("can")
    a, b = framing.encode(_pull(1)), framing.encode(_pull(2))
    decoder = framing.decoder()
    assert [m for f in a + a + b for m in decoder.feed(f)] == [_pull(1), _pull(1), _pull(2)]
    assert (decoder.corrupted, decoder.duplicates) == (0, 1)


def test_can_corrupted_transfer_then_its_clean_copy():
    """The injector's corrupt + duplicate: one corruption counted, the clean copy delivered."""
    framing = make_framing("can")
    a, b = framing.encode(_pull(1)), framing.encode(_pull(2))
    bad = list(a)
    bad[2] = Frame(a[2].arbitration_id, a[2].data[:3] + bytes([a[2].data[3] ^ 0x10]) + a[2].data[4:])
    decoder = framing.decoder()
    assert [m for f in bad + a + b for m in decoder.feed(f)] == [_pull(1), _pull(2)]
    assert (decoder.corrupted, decoder.duplicates) == (1, 1)


def test_can_repeated_single_frame_messages_are_duplicates():
    framing = make_framing("can")
    (ack,) = framing.encode(Ack(9))
    (stop,) = framing.encode(Stop(9))
    decoder = framing.decoder()
    assert [m for f in [ack, ack, stop, ack] for m in decoder.feed(f)] == [Ack(9), Ack(9), Stop(9), Ack(9)]
    assert (decoder.corrupted, decoder.duplicates) == (0, 2)


def test_can_a_repeated_segment_of_a_delivered_transfer_is_still_a_fault():
    """Only the whole transfer again, from its first segment, is a duplicate transfer."""
    framing = make_framing("can")
    a = framing.encode(_pull(1))
    decoder = framing.decoder()
    assert [m for f in a + a[3:] for m in decoder.feed(f)] == [_pull(1)]
    assert (decoder.corrupted, decoder.duplicates) == (1, 0)


def test_can_every_transfer_duplicated_counts_duplicates_only():
    """The injector's duplicate (harness.links.DownlinkFaults: a clean second copy of a message's
    whole transfer, right after it) on every message of several ids, counters wrapping: every
    message twice, no corruption counted, one duplicate per message."""
    framing = make_framing("can")
    sent = [(0x100, _pull(i)) for i in range(20)] + [(0x110 + i % 2, TrackerMessage(i, 1, i * 0.1, (1, 2, 3, 4),
                                                                                      (1, 1, 1))) for i in range(20)]
    ids, frames = [], []
    for can_id, msg in sent:
        i, f, _ = framing.encode_many([can_id], [msg.encode()])
        ids, frames = ids + i + i, frames + f + f
    decoder = framing.decoder()
    got = [(i, TYPES[i].decode(m)) for i, m in decoder.feed_many(ids, frames)]
    assert got == [pair for pair in sent for _ in range(2)]
    assert (decoder.corrupted, decoder.duplicates) == (0, 40)


def test_can_a_relabelled_copy_of_another_transfer_is_corrupt_not_duplicate():
    """Segment 0 with the counter of the id's last transfer starts a repeat, but only one that
    checks is a duplicate: AST1's next transfer relabelled as AST2 with AST2's last counter fails."""
    framing = make_framing("can")
    t = TrackerMessage(1, 1, 1.0, (1, 2, 3, 4), (1, 1, 1))
    u = TrackerMessage(2, 1, 1.1, (1, 2, 3, 4), (1, 1, 1))
    ast2 = framing.encode(t, 0x111)                         # AST2 counter 0
    framing.encode(t, 0x110)                                # AST1 counter 0 ...
    ast1 = framing.encode(u, 0x110)                         # ... then 1
    relabelled = [Frame(0x111, bytes([f.data[0] & 0x0F]) + f.data[1:]) for f in ast1]   # counter 0
    decoder = framing.decoder()
    assert [m for f in ast2 + relabelled for m in decoder.feed(f)] == [t]
    assert (decoder.corrupted, decoder.duplicates) == (1, 0)
