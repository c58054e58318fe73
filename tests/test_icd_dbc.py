"""The committed DBC: current with the layouts, and cantools decodes bench frames to the field values."""
from __future__ import annotations

import binascii
import math

import cantools
import pytest
from hypothesis import given, settings, strategies as st

from icd.dbc import DBC_PATH, dbc_text
from icd.framing import make_framing
from icd.messages import (ACCEL_LSB_M_S, ALL_MESSAGES, GYRO_LSB_RAD, QUATERNION_LSB, FswAttitude, FswSample, FswSecond,
                          Hello, ImuMessage, ImuPull, SUN_ANGLE_LSB_RAD, SunSensorMessage, TrackerMessage)
from icd_strategies import message_of


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(DBC_PATH)


def test_committed_dbc_is_current():
    assert DBC_PATH.read_text() == dbc_text(), "run `python -m icd.dbc` and commit icd/messenger_hil.dbc"


def test_frames_are_canfd_with_padded_lengths(db):
    expected = {"IMU_PULL": (0x100, 48), "AST1": (0x110, 48), "AST2": (0x111, 48), "SYNC": (0x7F0, 6),
                "STOP": (0x7F3, 6), "ACK": (0x7F1, 6), "HELLO": (0x7F2, 32), "FSW_SAMPLE": (0x200, 32),
                "FSW_SECOND": (0x210, 48),
                "FSW_ATTITUDE": (0x220, 64), "FSW_ATT_COV": (0x221, 64),
                "SUN_SENSOR": (0x120, 8), "WHEEL_TACH": (0x130, 32), "GROUND_CMD": (0x150, 32), "CYCLE": (0x7F4, 7),
                "FSW_CONTROL": (0x230, 48), "WHEEL_CMD": (0x300, 24), "THRUSTER_CMD": (0x301, 24)}
    assert {m.name: (m.frame_id, m.length) for m in db.messages} == expected
    assert all(m.is_fd for m in db.messages)


def _physical(msg) -> dict[str, float]:
    """Field values with the physical LSBs applied, named as the DBC signals (written out by hand)."""
    if isinstance(msg, ImuPull):
        imu = msg.imu_message
        out = {"pull_seq": msg.pull_seq, "met": msg.met, "imu_seq": imu.seq, "imu_status": imu.status,
               "imu_mode": imu.mode, "imu_time_tag": imu.time_tag}
        out.update({f"imu_gyro_{i}": g * GYRO_LSB_RAD for i, g in enumerate(imu.gyro)})
        out.update({f"imu_accel_{i}": a * ACCEL_LSB_M_S for i, a in enumerate(imu.accel)})
        return out
    if isinstance(msg, TrackerMessage):
        out = {"seq": msg.seq, "status": msg.status, "tag_met": msg.tag_met}
        out.update({f"q_{i}": q * QUATERNION_LSB for i, q in enumerate(msg.q)})
        return out | {f"cov_{i}": c for i, c in enumerate(msg.cov)}
    if isinstance(msg, SunSensorMessage):
        return {"seq": msg.seq, "status": msg.status, "alpha": msg.alpha * SUN_ANGLE_LSB_RAD,
                "beta": msg.beta * SUN_ANGLE_LSB_RAD}
    if isinstance(msg, Hello):
        return {f"name_{i}": b for i, b in enumerate(msg.name)}
    if isinstance(msg, FswAttitude):
        out = {"second": msg.second, "status": msg.status, "flags": msg.flags, "accepted": msg.accepted,
               "rejected": msg.rejected, "epoch": msg.epoch}
        out.update({f"q_{i}": q * QUATERNION_LSB for i, q in enumerate(msg.q)})
        out.update({f"rate_{i}": r for i, r in enumerate(msg.rate)})
        return out | {f"bias_{i}": b for i, b in enumerate(msg.bias)}
    out = {}
    for name, value in msg.to_dict().items():
        if isinstance(value, tuple):
            out.update({f"{name}_{i}": v for i, v in enumerate(value)})
        else:
            out[name] = value
    return out


def _pull_with_valid_imu():
    return st.builds(lambda p, imu: ImuPull(p.pull_seq, p.met, imu.encode()), message_of(ImuPull),
                     message_of(ImuMessage))


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.NAME)
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_cantools_decodes_bench_frames(db, cls, data):
    msg = data.draw(_pull_with_valid_imu() if cls is ImuPull else message_of(cls))
    can_id = 0x111 if cls is TrackerMessage else cls.CAN_ID
    (frame,) = make_framing("canfd").encode(msg, can_id)
    decoded = db.decode_message(can_id, frame.data)
    for name, value in _physical(msg).items():
        assert math.isclose(decoded[name], value, rel_tol=1e-12, abs_tol=1e-300), name
    # the frame's crc covers the id (docs/ICD.md 4.2); the S-SIRU message inside IMU_PULL keeps its own
    body = msg.encode()[:-2]
    assert decoded["crc"] == binascii.crc_hqx(can_id.to_bytes(2, "little") + body, 0xFFFF)
    if isinstance(msg, ImuPull):
        assert decoded["imu_crc"] == int.from_bytes(msg.imu[-2:], "little")
    raw = db.decode_message(can_id, frame.data, scaling=False)
    assert db.encode_message(can_id, raw, scaling=False) == frame.data   # the signals cover every byte


def test_crc_comments_say_what_each_covers(db):
    pull = db.get_message_by_name("IMU_PULL")
    assert "CAN id" in pull.get_signal_by_name("crc").comment
    assert "CAN id" not in pull.get_signal_by_name("imu_crc").comment
    assert all("CAN id" in m.get_signal_by_name("crc").comment for m in db.messages)


def test_units(db):
    pull = db.get_message_by_name("IMU_PULL")
    assert pull.get_signal_by_name("imu_gyro_0").unit == "rad"
    assert pull.get_signal_by_name("met").unit == "s"
    assert db.get_message_by_name("FSW_SAMPLE").get_signal_by_name("rate_2").unit == "rad/s"
    assert db.get_message_by_name("FSW_SECOND").get_signal_by_name("drift_ppm").unit == "ppm"
    assert db.get_message_by_name("AST2").get_signal_by_name("q_3").is_signed
    assert FswSample.size() == 32 and FswSecond.size() == 36
