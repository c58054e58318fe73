"""Bulk encoding of S-SIRU messages: numpy packs the fields, binascii the CRCs.

Byte-identical to icd.messages.ImuMessage.encode() (checked in tests/test_ssiru.py).
"""
from __future__ import annotations

import binascii

import numpy as np
from icd.messages import ImuMessage

_BODY = np.dtype([("seq", "u1"), ("status", "u1"), ("mode", "u1"), ("spare", "u1"),
                  ("time_tag", "<u2"), ("gyro", "<u2", (4,)), ("accel", "<u2", (4,))])
assert _BODY.itemsize + 2 == ImuMessage.size()


def encode_imu(seq, status, mode, time_tag, gyro, accel) -> list[bytes]:
    """One encoded ImuMessage per row (all arguments are arrays of the same length)."""
    body = np.zeros(len(time_tag), _BODY)
    body["seq"], body["status"], body["mode"] = seq, status, mode
    body["time_tag"], body["gyro"], body["accel"] = time_tag, gyro, accel
    raw = body.tobytes()
    n = _BODY.itemsize
    out = []
    for i in range(len(body)):
        chunk = raw[i * n:(i + 1) * n]
        out.append(chunk + binascii.crc_hqx(chunk, 0xFFFF).to_bytes(2, "little"))
    return out
