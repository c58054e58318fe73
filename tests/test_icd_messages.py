"""Message codec: round trips, CRC, and that every single-bit error is caught."""
from __future__ import annotations

import re
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

from icd.messages import (ALL_MESSAGES, CorruptMessage, ImuMessage, ImuPull, Sync, crc16,
                          message_types_by_id)
from icd_strategies import any_message, message_of

ICD_PAGE = Path(__file__).resolve().parents[1] / "docs" / "ICD.md"


def test_crc_is_ccitt_false():
    # the catalogue check value of CRC-16/CCITT-FALSE
    assert crc16(b"123456789") == 0x29B1


def test_sync_wire_bytes_by_hand():
    body = (4242).to_bytes(4, "little")
    assert Sync(4242).encode() == body + crc16(body).to_bytes(2, "little")


@settings(max_examples=300)
@given(any_message)
def test_round_trip(msg):
    assert type(msg).decode(msg.encode()) == msg


@given(message_of(ImuMessage))
def test_imu_message_round_trip_inside_pull(imu):
    pull = ImuPull(7, 12.34, imu.encode())
    assert ImuPull.decode(pull.encode()).imu_message == imu


@pytest.mark.parametrize("cls", ALL_MESSAGES + (ImuMessage,), ids=lambda c: c.NAME)
@settings(max_examples=10, deadline=None)
@given(data=st.data())
def test_every_single_bit_flip_is_detected(cls, data):
    msg = data.draw(message_of(cls))
    wire = bytearray(msg.encode())
    for bit in range(len(wire) * 8):
        wire[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(CorruptMessage):
            cls.decode(bytes(wire))
        wire[bit // 8] ^= 1 << (bit % 8)


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.NAME)
def test_wrong_length_is_rejected(cls):
    wire = bytes(cls.size() + 1)
    with pytest.raises(CorruptMessage):
        cls.decode(wire)
    with pytest.raises(CorruptMessage):
        cls.decode(wire[:-2])


def test_can_ids_are_unique_and_standard():
    ids = [cls.CAN_ID for cls in ALL_MESSAGES] + [0x111]
    assert len(set(ids)) == len(ids)
    assert all(0 <= i < 0x800 for i in ids)
    assert len(message_types_by_id()) == len(ids)


def test_icd_page_tables_match_layouts():
    """Each message heading in docs/ICD.md gives id and size; each field row its byte offset."""
    page = ICD_PAGE.read_text()
    for cls in ALL_MESSAGES + (ImuMessage,):
        head = re.search(rf"^### {cls.NAME} .*id (0x[0-9A-F]+).*?(\d+) bytes", page, re.M)
        assert head, f"{cls.NAME} missing from ICD.md"
        assert int(head.group(1), 16) == cls.CAN_ID and int(head.group(2)) == cls.size()
        section = page[head.end():].split("\n### ", 1)[0]
        offset = 0
        for f in cls.LAYOUT:
            width = struct.calcsize("<" + (f.code if f.code.endswith(("s", "x")) else f.code * f.count))
            assert re.search(rf"^\| {offset} \| `{f.name}` \|", section, re.M), (cls.NAME, f.name, offset)
            offset += width
        assert re.search(rf"^\| {offset} \| `crc` \|", section, re.M)
