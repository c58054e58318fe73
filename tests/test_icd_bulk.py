"""icd.bulk against the single-message codec: the same bytes both ways, for every message type."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings

from icd.bulk import crc_fill, crc_ok, decode_records, encode_records, from_record, message_dtype, to_records
from icd.framing import make_framing
from icd.messages import ALL_MESSAGES, CorruptMessage, ImuMessage, ImuPull
from icd_strategies import any_message


@pytest.mark.parametrize("cls", ALL_MESSAGES + (ImuMessage,))
def test_dtype_is_the_wire_layout(cls):
    assert message_dtype(cls).itemsize == cls.size()
    assert message_dtype(cls).names[-1] == "crc"


@settings(max_examples=200)
@given(any_message)
def test_records_round_trip_byte_for_byte(msg):
    cls = type(msg)
    records = to_records(cls, [msg, msg])
    assert encode_records(records) == [msg.encode()] * 2
    assert from_record(cls, records[1]) == msg
    blank = records.copy()
    blank["crc"] = 0
    assert encode_records(crc_fill(blank)) == [msg.encode()] * 2
    assert crc_ok(records).all() and not crc_ok(blank[:0]).any()


def test_imu_pull_records_expose_the_embedded_message():
    imu = ImuMessage(7, 0xFF, 2, 54321, (1, 2, 65535, 4), (5, 6, 7, 8))
    good = ImuPull(3, 10_000.01, imu.encode())
    bad = ImuPull(4, 10_000.02, imu.encode()[:-1] + b"\x00")      # embedded CRC broken
    records = to_records(ImuPull, [good, bad])
    assert records["imu"]["gyro"].tolist() == [[1, 2, 65535, 4]] * 2
    assert records["imu"]["time_tag"].tolist() == [54321, 54321]
    assert crc_ok(records["imu"]).tolist() == [True, False]
    with pytest.raises(CorruptMessage):
        from_record(ImuMessage, records["imu"][1])


@pytest.mark.parametrize("kind", ["serial", "canfd", "can"])
def test_bulk_framing_matches_single_frames_and_decodes_back(kind):
    msgs = [ImuPull(k, 10_000 + 0.01 * k, ImuMessage(k, 0xFF, 2, 2500 * k % 65536, (k,) * 4, (0,) * 4).encode())
            for k in range(30)]
    ids, frames, counts = make_framing(kind).encode_many([m.CAN_ID for m in msgs], [m.encode() for m in msgs])
    single = make_framing(kind)
    assert frames == [f.data for m in msgs for f in single.encode(m)]
    assert sum(counts) == len(frames) == len(ids)
    decoded = make_framing(kind).decoder().feed_many(ids, frames)
    assert decode_records(ImuPull, [data for _, data in decoded]).tobytes() == to_records(ImuPull, msgs).tobytes()
    assert np.all([can_id == ImuPull.CAN_ID for can_id, _ in decoded])
