"""Bulk encoding of S-SIRU messages: numpy fills the records (icd.bulk), binascii the CRCs.

Byte-identical to icd.messages.ImuMessage.encode() (checked in tests/test_ssiru.py).
"""
from __future__ import annotations

import numpy as np
from icd.bulk import crc_fill, empty
from icd.messages import ImuMessage


def encode_imu(seq, status, mode, time_tag, gyro, accel) -> np.ndarray:
    """ImuMessage records, CRCs set (all arguments are arrays of the same length)."""
    records = empty(ImuMessage, len(time_tag))
    records["seq"], records["status"], records["mode"] = seq, status, mode
    records["time_tag"], records["gyro"], records["accel"] = time_tag, gyro, accel
    return crc_fill(records)
