"""Many UDP datagrams to one address in one sendmmsg(2) call (Linux), which Python's socket module
lacks. Why: on classic CAN over udp_multicast each side sends ~1,180 datagrams a simulated
second, and one `sendto` per datagram was a third of both processes' CPU (docs/PERFORMANCE.md).

The datagrams are joined into one buffer; the mmsghdr and iovec arrays (LP64 Linux layout) are
numpy records over it, every message naming the same destination. `send()` returns False where
sendmmsg is not available (the caller then sends one datagram at a time)."""
from __future__ import annotations

import ctypes
import errno
import functools
import select
import socket
import struct

import numpy as np

IOVEC = np.dtype([("base", "u8"), ("len", "u8")])
MMSGHDR = np.dtype([("name", "u8"), ("namelen", "u4"), ("pad0", "u4"), ("iov", "u8"), ("iovlen", "u8"),
                    ("control", "u8"), ("controllen", "u8"), ("flags", "i4"), ("pad1", "u4"),
                    ("len", "u4"), ("pad2", "u4")])


@functools.cache
def _sendmmsg():
    """libc's sendmmsg, from the process's own symbols (no library search), or None."""
    if ctypes.sizeof(ctypes.c_void_p) != 8 or MMSGHDR.itemsize != 64:
        return None                      # the layout above is LP64's
    try:
        fn = ctypes.CDLL(None, use_errno=True).sendmmsg
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int]
    fn.restype = ctypes.c_int
    return fn


def sockaddr(family: int, destination: tuple) -> bytes:
    """The C sockaddr of (host, port[, flowinfo, scope_id]) for AF_INET or AF_INET6."""
    host, port = destination[0], destination[1]
    if family == socket.AF_INET6:
        flowinfo, scope = (destination[2], destination[3]) if len(destination) == 4 else (0, 0)
        return (struct.pack("=H", socket.AF_INET6) + struct.pack("!HI", port, flowinfo)
                + socket.inet_pton(socket.AF_INET6, host) + struct.pack("=I", scope))
    return struct.pack("=H", socket.AF_INET) + struct.pack("!H", port) + socket.inet_pton(socket.AF_INET, host) + bytes(8)


class BatchSender:
    """sendmmsg of datagrams from one socket to one destination."""

    def __init__(self, sock: socket.socket, destination: tuple) -> None:
        self.sock = sock
        name = sockaddr(sock.family, destination)
        self._name, self._namelen = ctypes.create_string_buffer(name, len(name)), len(name)
        self._call = _sendmmsg()
        self.available = self._call is not None

    def send(self, datagrams: list[bytes]) -> bool:
        """Every datagram sent, in order (False: sendmmsg unavailable, nothing sent)."""
        if not self.available:
            return False
        if not datagrams:
            return True
        lengths = np.fromiter(map(len, datagrams), np.uint64, len(datagrams))
        data = np.frombuffer(b"".join(datagrams), np.uint8)       # read only: sendmmsg only reads it
        iov = np.zeros(len(datagrams), IOVEC)
        np.cumsum(lengths[:-1], out=iov["base"][1:])              # each datagram's offset in data
        iov["base"] += data.ctypes.data
        iov["len"] = lengths
        hdr = np.zeros(len(datagrams), MMSGHDR)
        hdr["name"], hdr["namelen"] = ctypes.addressof(self._name), self._namelen
        hdr["iov"] = iov.ctypes.data + IOVEC.itemsize * np.arange(len(datagrams), dtype=np.uint64)
        hdr["iovlen"] = 1
        sent, fd = 0, self.sock.fileno()
        while sent < len(datagrams):
            n = self._call(fd, hdr.ctypes.data + sent * MMSGHDR.itemsize, len(datagrams) - sent, 0)
            if n >= 0:
                sent += n
                continue
            err = ctypes.get_errno()
            if err in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ENOBUFS):   # a full send buffer: wait for room
                select.select([], [self.sock], [], 0.1)
            elif err != errno.EINTR:
                raise OSError(err, f"sendmmsg: {errno.errorcode.get(err, err)}")
        return True
