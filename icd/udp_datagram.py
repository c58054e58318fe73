"""python-can's udp_multicast datagram (can.interfaces.udp_multicast.utils.pack_message: a msgpack
map of a Message's fields, in that function's key order) for the frames the bench sends: standard
id, data frame, channel None, timestamp 0. Built from pre-packed pieces, which is a few times
cheaper than a dict through msgpack.packb; byte-identical to pack_message (a test checks), so any
python-can udp_multicast node reads it. Read back with msgpack alone: no can.Message is built."""
from __future__ import annotations

import msgpack

MAX_STANDARD_ID = 0x7FF
_INT = [msgpack.packb(i) for i in range(MAX_STANDARD_ID + 1)]          # ids and DLCs
_BOOL = (msgpack.packb(False), msgpack.packb(True))
_INT_BYTE = [bytes([n]) for n in range(256)]           # bin 8 lengths


def _pairs(*pairs) -> bytes:
    return b"".join(msgpack.packb(k) + msgpack.packb(v) for k, v in pairs)


_HEAD = b"\x8b" + _pairs(("timestamp", 0.0)) + msgpack.packb("arbitration_id")   # a map of 11 fields
_MIDDLE = _pairs(("is_extended_id", False), ("is_remote_frame", False), ("is_error_frame", False),
                 ("channel", None)) + msgpack.packb("dlc")
_DATA = msgpack.packb("data") + b"\xc4"                                   # bin 8: one length byte
_FD = msgpack.packb("is_fd")
_BRS = msgpack.packb("bitrate_switch")
_TAIL = _pairs(("error_state_indicator", False))


def pack_datagram(can_id: int, data: bytes, is_fd: bool) -> bytes:
    """The datagram of a standard-id data frame (bit-rate switch with FD, as the bench sends)."""
    n, flag = len(data), _BOOL[is_fd]
    return b"".join((_HEAD, _INT[can_id], _MIDDLE, _INT[n], _DATA, _INT_BYTE[n], data, _FD, flag, _BRS, flag, _TAIL))


def unpack_datagram(datagram: bytes) -> tuple[int, bytes, bool] | None:
    """(id, data, is_fd) of a data frame; None for an error or remote frame, or a datagram that is
    not a python-can frame map (half the cost of unpack_message, which builds a can.Message)."""
    try:
        fields = msgpack.unpackb(datagram, raw=False)
        if fields.get("is_error_frame") or fields.get("is_remote_frame"):
            return None
        return int(fields["arbitration_id"]), bytes(fields["data"]), bool(fields.get("is_fd"))
    except (ValueError, KeyError, TypeError, AttributeError, msgpack.UnpackException):
        return None
