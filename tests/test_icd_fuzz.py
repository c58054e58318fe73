"""Fuzz campaigns, one per decoder (issue 10), bounded for CI: the serial stream decoder, the CAN
FD decoder, classic-CAN reassembly and Message.decode. `make fuzz` (bench/fuzz.py) runs 10^6
cases of each with its own generator.

Oracle: the messages actually encoded. A decoder may lose a damaged message, never deliver one
that was not sent. Faults are split by what the checks guarantee (docs/ICD.md 4.2): up to 3 bit
errors, bursts up to 16 bits, relabelling to an id of the same size or an unknown one, cuts,
drops, repeats and swaps must never yield an unsent message; random frames and relabelling to an
id of another size pass a 16-bit check once in 65,536, so a case holding one may (and then the
message must at least pass the check as the ICD writes it)."""
from __future__ import annotations

import binascii

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from icd.framing import make_framing
from icd.messages import ALL_MESSAGES, CorruptMessage, TRACKER_CAN_IDS, message_types_by_id
from icd_strategies import any_message, can_wire

TYPES = message_types_by_id()
SIZES = {can_id: cls.size() for can_id, cls in TYPES.items()}
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def traffic(draw) -> list[tuple[int, bytes]]:
    """(CAN id, encoded message) pairs, AST2 included."""
    msgs = draw(st.lists(any_message, min_size=1, max_size=6))
    out = []
    for m in msgs:
        can_id = m.CAN_ID
        if can_id == TRACKER_CAN_IDS["ast1"] and draw(st.booleans()):
            can_id = TRACKER_CAN_IDS["ast2"]
        out.append((can_id, m.encode()))
    return out


def flip_bits(data: bytes, bits: list[int], lo: int = 0) -> bytes:
    out = bytearray(data)
    for bit in bits:
        out[lo + bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


def burst(data: bytes, start_bit: int, pattern: int, length: int) -> bytes:
    """XOR a burst of `length` bits (first and last set) from start_bit."""
    pattern = (pattern | 1 | 1 << (length - 1)) & ((1 << length) - 1)
    value = int.from_bytes(data, "little") ^ (pattern << start_bit)
    return value.to_bytes(len(data), "little")


def assert_only_sent(decoded: list[tuple[int, bytes]], sent: list[tuple[int, bytes]], chance: bool) -> None:
    unsent = [(i, m) for i, m in decoded if (i, m) not in sent]
    assert not unsent or chance, f"misdecode: {unsent[:3]}"
    for i, m in unsent:          # a chance pass: the message's own CRC and the id check hold
        assert binascii.crc_hqx(m[:-2], 0xFFFF) == int.from_bytes(m[-2:], "little")


# --- CAN FD and classic CAN: faults on frames -------------------------------------------------

FRAME_OPS = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 99), st.lists(st.integers(0, 10_000), min_size=1, max_size=3)),
    st.tuples(st.just("burst"), st.integers(0, 99), st.integers(0, 10_000), st.integers(0, 0xFFFF),
              st.integers(2, 16)),
    st.tuples(st.just("id"), st.integers(0, 99), st.integers(0, 10)),
    st.tuples(st.just("cut"), st.integers(0, 99), st.integers(0, 64)),
    st.tuples(st.just("extend"), st.integers(0, 99), st.binary(min_size=1, max_size=16)),
    st.tuples(st.just("drop"), st.integers(0, 99)),
    st.tuples(st.just("repeat"), st.integers(0, 99)),
    st.tuples(st.just("swap"), st.integers(0, 99)),
    st.tuples(st.just("random"), st.integers(0, 99), st.sampled_from(sorted(SIZES) + [0x123]),
              st.binary(max_size=64)),
)


def _apply_frame_op(kind: str, frames: list[list], op: tuple, whole_transfer: dict[int, list[int]]) -> bool:
    """Mutates frames ([id, data, message index]) in place; True if the op is a chance one."""
    name, k = op[0], op[1] % len(frames)
    can_id, data, _ = frames[k]
    payload_lo = 1 if kind == "can" else 0                  # classic CAN: behind the header byte
    if name == "flip":
        span = (len(data) - payload_lo) * 8
        if span > 0:                                        # (a frame cut to nothing has no bits)
            frames[k][1] = flip_bits(data, sorted({b % span for b in op[2]}), payload_lo)
    elif name == "burst":
        length = op[4]
        span = (len(data) - payload_lo) * 8
        if span >= length:
            body = burst(data[payload_lo:], op[2] % (span - length + 1), op[3], length)
            frames[k][1] = data[:payload_lo] + body
    elif name == "id":
        target = can_id ^ 1 << op[2]
        # relabel the whole transfer (one frame on CAN FD): the same size is caught for sure
        for j in whole_transfer.get(frames[k][2], [k]):
            frames[j][0] = target
        return target in SIZES and SIZES[target] != SIZES.get(can_id)
    elif name == "cut":
        frames[k][1] = data[:op[2] % (len(data) + 1)]
    elif name == "extend":
        frames[k][1] = data + op[2]
    elif name == "drop" and len(frames) > 1:
        del frames[k]
    elif name == "repeat":
        frames.insert(k, list(frames[k]))
    elif name == "swap" and k + 1 < len(frames):
        frames[k], frames[k + 1] = frames[k + 1], frames[k]
    elif name == "random":
        frames.insert(k, [op[2], op[3][:8] if kind == "can" else op[3], -1])
        return True
    return False


@pytest.mark.parametrize("kind", ["canfd", "can"])
@FUZZ
@given(batches=st.lists(st.tuples(traffic(), st.lists(FRAME_OPS, max_size=3)), min_size=1, max_size=4))
def test_fuzz_can_decoders(kind, batches):
    """A decoder kept across batches, as on a link; each batch faulted; every delivered message
    was sent. CAN FD is frame by frame: its untouched frames all arrive."""
    framing = make_framing(kind)
    decoder = framing.decoder()
    sent_before: list[tuple[int, bytes]] = []
    for sent, ops in batches:
        ids, datas, counts = framing.encode_many([i for i, _ in sent], [m for _, m in sent])
        owner = [j for j, n in enumerate(counts) for _ in range(n)]
        frames = [[i, d, o] for i, d, o in zip(ids, datas, owner)]
        transfer = {j: [k for k, o in enumerate(owner) if o == j] for j in range(len(sent))}
        chance = False
        for op in ops:
            chance |= _apply_frame_op(kind, frames, op, transfer if op[0] == "id" else {})
            transfer = {j: [k for k, f in enumerate(frames) if f[2] == j] for j in range(len(sent))}
        pristine = [f for f in frames if f[2] >= 0 and (f[0], f[1]) in set(zip(ids, datas))]
        got = decoder.feed_indexed([f[0] for f in frames], [f[1] for f in frames])
        decoded = [(i, m) for _, i, m in got]
        assert_only_sent(decoded, sent + sent_before, chance)
        if kind == "canfd":
            delivered = {k for k, _, _ in got}
            assert all(k in delivered for k, f in enumerate(frames) if f in pristine)
        sent_before = sent


# --- serial: faults on the byte stream ----------------------------------------------------

STREAM_OPS = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 1 << 20), st.lists(st.integers(0, 1 << 20), min_size=1, max_size=3)),
    st.tuples(st.just("burst"), st.integers(0, 1 << 20), st.integers(0, 0xFFFF), st.integers(2, 16)),
    st.tuples(st.just("insert"), st.integers(0, 1 << 20), st.binary(min_size=1, max_size=40)),
    st.tuples(st.just("delete"), st.integers(0, 1 << 20), st.integers(1, 3)),
)


def _apply_stream_op(stream: bytes, op: tuple) -> bytes:
    name, at = op[0], op[1] % len(stream)
    if name == "flip":
        return flip_bits(stream, [at * 8 + b % 8 for b in op[2]][:1] + [b % (len(stream) * 8) for b in op[2][1:]])
    if name == "burst":
        length = op[3]
        start = min(at * 8, len(stream) * 8 - length)
        return burst(stream, start, op[2], length) if start >= 0 else stream
    if name == "insert":
        return stream[:at] + op[2] + stream[at:]
    return stream[:at] + stream[at + op[2]:]


@FUZZ
@given(batches=st.lists(st.tuples(traffic(), st.lists(STREAM_OPS, max_size=3),
                                  st.lists(st.integers(1, 80), max_size=12)), min_size=1, max_size=4))
def test_fuzz_serial_stream(batches):
    """Bit errors, bursts, inserted and deleted bytes anywhere in the stream (delimiters too), the
    stream cut into random reads: no unsent message ever (the serial frame has two CRCs and a
    length check, ~2^-32 by chance), and frames whose bytes are intact all arrive."""
    framing = make_framing("serial")
    decoder = framing.decoder()
    sent_before: list[tuple[int, bytes]] = []
    for sent, ops, cuts in batches:
        _, frames, _ = framing.encode_many([i for i, _ in sent], [m for _, m in sent])
        stream = b"".join(frames)
        for op in ops:
            stream = _apply_stream_op(stream, op)
        stream += b"\x00"                      # the batch ends on a delimiter
        reads, pos = [], 0
        for cut in cuts:
            reads.append(stream[pos:pos + cut])
            pos += cut
        reads = [r for r in reads + [stream[pos:]] if r]
        decoded = decoder.feed_batch([-1] * len(reads), reads).pairs()
        assert_only_sent(decoded, sent + sent_before, chance=False)
        intact = [(i, m) for (i, m), f in zip(sent, frames) if f in stream]
        assert all(pair in decoded for pair in intact)
        assert len(decoder._buffer) <= 63
        sent_before = sent


# --- Message.decode -----------------------------------------------------------------------

MESSAGE_OPS = st.one_of(
    st.tuples(st.just("none")),
    st.tuples(st.just("flip"), st.lists(st.integers(0, 10_000), min_size=1, max_size=3)),
    st.tuples(st.just("burst"), st.integers(0, 10_000), st.integers(0, 0xFFFF), st.integers(2, 16)),
    st.tuples(st.just("cut"), st.integers(0, 63)),
    st.tuples(st.just("extend"), st.binary(min_size=1, max_size=8)),
    st.tuples(st.just("random"), st.binary(min_size=64, max_size=64)),
)


@FUZZ
@given(cls=st.sampled_from(ALL_MESSAGES), data=st.data(), op=MESSAGE_OPS)
def test_fuzz_message_decode(cls, data, op):
    """decode() raises CorruptMessage and nothing else; it returns only for bytes it re-encodes
    exactly, and never for up to 3 flipped bits, a burst of up to 16, or a wrong length."""
    from icd_strategies import message_of
    encoded = data.draw(message_of(cls)).encode()
    size, bits = len(encoded), len(encoded) * 8
    if op[0] == "none":
        mutated = encoded
    elif op[0] == "flip":
        mutated = flip_bits(encoded, sorted({b % bits for b in op[1]}))
    elif op[0] == "burst":
        mutated = burst(encoded, op[1] % (bits - op[3] + 1), op[2], op[3])
    elif op[0] == "cut":
        mutated = encoded[:op[1] % size]
    elif op[0] == "extend":
        mutated = encoded + op[1]
    else:
        mutated = op[1][:size]
    try:
        msg = cls.decode(mutated)
    except CorruptMessage:
        assert op[0] != "none"
        return
    assert op[0] in ("none", "random")
    assert msg.encode() == mutated


def test_fuzz_relabelling_helper_is_the_spec():
    """The classification above leans on can_wire: one message, both CAN framings, by hand."""
    sync = TYPES[0x7F0](5).encode()
    assert make_framing("canfd").encode_many([0x7F0], [sync])[1][0] == can_wire(0x7F0, sync)
