"""A kernel acceptance filter for python-can's udp_multicast bus, like a CAN controller's.

udp_multicast hands every process every frame on the group, its own included; each end wants
only the other's ids, and filtering them in Python costs a receive and a decode per frame. A
classic BPF socket filter drops the rest in the kernel instead. It reads the frame's arbitration
id where python-can's msgpack encoding (pack_message) puts it: the filter is attached only after
a probe frame packed by the installed python-can shows the id there; any datagram without the
expected marker is let through, so the Python-side filter stays the authority.
"""
from __future__ import annotations

import ctypes
import socket
import struct
from collections.abc import Collection

import can
from can.interfaces.udp_multicast.utils import pack_message

SO_ATTACH_FILTER = 26            # Linux
UDP_HEADER = 8                   # a UDP socket filter sees the datagram from its UDP header on
_PROBE_ID = 0x123
_UINT16 = 0xCD                   # msgpack marker of an unsigned 16-bit integer (big-endian follows)
_LD_B, _LD_H, _JEQ, _RET = 0x30, 0x28, 0x15, 0x06     # BPF_LD|B|ABS, BPF_LD|H|ABS, BPF_JMP|JEQ|K, BPF_RET|K
_ACCEPT, _DROP = 0xFFFF_FFFF, 0


def _id_offset() -> int | None:
    """Where pack_message puts a 16-bit arbitration id (its marker byte), None if not found once."""
    probe = pack_message(can.Message(arbitration_id=_PROBE_ID, data=b"", is_extended_id=False))
    pattern = bytes([_UINT16]) + _PROBE_ID.to_bytes(2, "big")
    return probe.index(pattern) if probe.count(pattern) == 1 else None


def program(ids: Collection[int], offset: int) -> list[tuple[int, int, int, int]]:
    """(code, jt, jf, k) instructions: keep a datagram whose id is in ids or whose marker differs."""
    at = UDP_HEADER + offset
    ids = sorted(ids)
    prog = [(_LD_B, 0, 0, at), (_JEQ, 1, 0, _UINT16), (_RET, 0, 0, _ACCEPT), (_LD_H, 0, 0, at + 1)]
    prog += [(_JEQ, len(ids) - i, 0, can_id) for i, can_id in enumerate(ids)]
    return prog + [(_RET, 0, 0, _DROP), (_RET, 0, 0, _ACCEPT)]


def attach_id_filter(sock: socket.socket, ids: Collection[int]) -> bool:
    """Attach the filter for these (11-bit, >= 128) ids; False (nothing attached) if it cannot be."""
    offset = _id_offset()
    if offset is None or not ids or min(ids) < 0x80 or max(ids) > 0xFFFF:
        return False
    code = b"".join(struct.pack("HBBI", *ins) for ins in program(ids, offset))
    buffer = ctypes.create_string_buffer(code)
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, struct.pack("HL", len(code) // 8, ctypes.addressof(buffer)))
    except OSError:
        return False
    return True
