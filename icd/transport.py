"""Link transports (serial byte streams, python-can buses) and the Endpoint every FSW uses.

The FSW side calls `open_endpoint_from_env()`; the harness builds its side from
`open_pty_pair()` / `serial.serial_for_url()` / `open_can_bus()`. Environment: docs/ICD.md.
"""
from __future__ import annotations

import fcntl
import json
import os
import select
import socket
import stat
import struct
import termios
import time
import tty
from abc import ABC, abstractmethod
from collections.abc import Collection, Mapping, Sequence

import can
import serial
from serial.urlhandler import protocol_socket as serial_socket

from .errors import HilError
from .framing import Frame, Framing, Received, make_framing
from .messages import DOWNLINK, TRACKER_CAN_IDS, UPLINK, Message
from .udp_datagram import pack_datagram, unpack_datagram
from .udp_filter import attach_id_filter
from .udp_mmsg import BatchSender

READ_BLOCK = 65536          # socket:// reports in_waiting as 0/1: always ask for a large block
DEFAULT_BAUDRATE = 115_200  # ignored by ptys and sockets; real ports take HIL_SERIAL_BAUD


class LinkConfigError(HilError, ValueError):
    """The link environment is missing or wrong; the message names the variable."""


class Transport(ABC):
    """Frames in and out. The *_many calls move a batch in one go (one write on serial); frames
    are (CAN id, bytes) pairs in parallel lists, the id -1 on serial."""

    def send(self, frames: list[Frame]) -> None:
        self.send_many([-1 if f.arbitration_id is None else f.arbitration_id for f in frames],
                       [f.data for f in frames], any(f.is_fd for f in frames))

    def recv(self, timeout: float) -> list[Frame]:
        """Wait up to timeout for the first frame, then return everything already available."""
        ids, datas = self.recv_many(timeout)
        return [Frame(None if i < 0 else i, d, self.is_fd) for i, d in zip(ids, datas)]

    is_fd = False

    @abstractmethod
    def send_many(self, can_ids: Sequence[int], datas: Sequence[bytes], is_fd: bool = False) -> None: ...

    @abstractmethod
    def recv_many(self, timeout: float) -> tuple[list[int], list[bytes]]: ...

    @property
    def pending(self) -> int:
        """Bytes or frames accepted by send_many and not yet handed to the OS (non-blocking sends)."""
        return 0

    @abstractmethod
    def close(self) -> None: ...


# --- serial -------------------------------------------------------------------------------

class PtyPort:
    """The master end of a pty with the pyserial calls SerialTransport uses."""

    def __init__(self, master_fd: int, slave_fd: int | None = None, timeout: float | None = None):
        self._fd, self._slave_fd = master_fd, slave_fd
        self.timeout = timeout
        self.is_open = True

    def fileno(self) -> int:
        return self._fd

    @property
    def in_waiting(self) -> int:
        buf = fcntl.ioctl(self._fd, termios.FIONREAD, b"\0\0\0\0")
        return struct.unpack("i", buf)[0]

    def read(self, size: int = 1) -> bytes:
        """pyserial semantics: up to size bytes, waiting at most `timeout` (None: forever)."""
        out = bytearray()
        deadline = None if self.timeout is None else time.monotonic() + self.timeout
        while len(out) < size:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not select.select([self._fd], [], [], left)[0]:
                break
            try:
                out += os.read(self._fd, size - len(out))
            except OSError:       # EIO: nobody holds the slave open any more
                break
            if deadline is not None and time.monotonic() >= deadline:
                break
        return bytes(out)

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            view = view[os.write(self._fd, view):]
        return len(data)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            os.close(self._fd)
            if self._slave_fd is not None:
                os.close(self._slave_fd)


def open_pty_pair() -> tuple[PtyPort, str]:
    """A raw pty: the harness keeps the master (PtyPort), the FSW opens the returned slave path.
    Both ends are set raw, or the line discipline echoes and translates bytes. The slave fd
    stays open in the PtyPort so the master never reads EIO before the FSW opens the path."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    return PtyPort(master, slave), os.ttyname(slave)


_PLAIN_FD_PORTS = (serial.Serial, serial_socket.Serial, PtyPort)   # read/write: os.read/os.write on fileno()


def _disable_nagle(fd: int) -> None:
    """socket:// leaves Nagle on, which stalls a lockstep exchange of small frames by ~40 ms."""
    if not stat.S_ISSOCK(os.fstat(fd).st_mode):
        return
    sock = socket.socket(fileno=os.dup(fd))
    try:
        if sock.type == socket.SOCK_STREAM and sock.family in (socket.AF_INET, socket.AF_INET6):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    finally:
        sock.close()


class SerialTransport(Transport):
    """A byte stream: any pyserial port (device, `socket://`, `loop://`) or a PtyPort.
    Sends each batch's bytes in one write; receives whatever bytes arrived as one chunk.

    nonblocking=True (the harness): send_many never blocks; what the OS does not take yet waits in
    `pending` and goes out during later send_many/recv_many calls, which also read. A peer that
    blocks writing to us while we block writing to it cannot then deadlock the link.
    Otherwise (the FSW) send_many blocks until the OS took everything; ports whose reads and writes
    are plain fd I/O (a pyserial device or socket://, a PtyPort) are read and written with os calls,
    without pyserial's per-call selects and timeouts; any other port through its own read/write."""

    def __init__(self, port, nonblocking: bool = False):
        self.port = port
        try:
            self._fd: int | None = port.fileno()
        except (AttributeError, OSError, serial.SerialException):
            self._fd = None
        if self._fd is not None:
            port.timeout = 0      # select() does the waiting; reads never block
            _disable_nagle(self._fd)
        self._nonblocking = nonblocking and self._fd is not None
        if self._nonblocking:
            os.set_blocking(self._fd, False)
        self._os_io = self._fd is not None and type(port) in _PLAIN_FD_PORTS
        self._out = bytearray()

    @property
    def pending(self) -> int:
        return len(self._out)

    def send_many(self, can_ids: Sequence[int], datas: Sequence[bytes], is_fd: bool = False) -> None:
        data = b"".join(datas)
        if self._nonblocking:
            self._out += data
            self._write_some()
        elif self._os_io:
            self._write_all(data)
        else:
            self.port.write(data)

    def _write_all(self, data: bytes) -> None:
        """Blocking: pyserial opens its fds non-blocking, so wait for room whenever it runs out."""
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self._fd, view):]
            except BlockingIOError:
                select.select([], [self._fd], [])

    def _write_some(self) -> None:
        while self._out:
            try:
                written = os.write(self._fd, self._out)
            except BlockingIOError:
                return
            del self._out[:written]

    def recv_many(self, timeout: float) -> tuple[list[int], list[bytes]]:
        if self._fd is None:
            data = self._read_without_fd(timeout)
            return ([-1], [data]) if data else ([], [])
        deadline = time.monotonic() + max(timeout, 0.0)
        while True:
            writable = [self._fd] if self._out else []
            readable, can_write, _ = select.select([self._fd], writable, [], max(0.0, deadline - time.monotonic()))
            if can_write:
                self._write_some()
            if readable:
                data = self._read()
                return ([-1], [data]) if data else ([], [])
            if time.monotonic() >= deadline:
                return [], []

    def _read(self) -> bytes:
        try:
            return os.read(self._fd, READ_BLOCK) if self._nonblocking or self._os_io else self.port.read(READ_BLOCK)
        except BlockingIOError:
            return b""
        except OSError:           # EIO: nobody holds the pty slave open any more
            return b""

    def _read_without_fd(self, timeout: float) -> bytes:
        self.port.timeout = timeout
        first = self.port.read(1)
        if not first:
            return b""
        self.port.timeout = 0
        return first + self.port.read(READ_BLOCK)

    def close(self) -> None:
        self.port.close()


# --- CAN ----------------------------------------------------------------------------------

UDP_MULTICAST_MAX_RATE = 20_000.0   # frames/s: delivery measured complete and in order up to this
UDP_RECEIVE_BUFFER = 8 << 20        # bytes asked for a udp_multicast socket (the kernel caps it at rmem_max)
DATAGRAM_COST = 1280                # receive-buffer bytes one CAN frame's datagram takes (measured)
UNPACED_DATAGRAMS = 4000            # a buffer holding this many needs no pacing (classic CAN: ~650 per second)


class _TokenBucket:
    def __init__(self, rate: float, burst: int):
        self.rate, self.burst = rate, burst
        self.tokens, self.last = float(burst), time.monotonic()

    def take(self) -> float:
        """Take one token; returns how long to wait before using it."""
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate) - 1.0
        self.last = now
        return max(0.0, -self.tokens / self.rate)


class _UdpBulk:
    """A udp_multicast bus in bulk, on its own socket (the bus's, our handle), below python-can's
    per-frame layers but in its wire format (icd.udp_datagram). Drained: read without blocking
    (MSG_DONTWAIT) until empty, each datagram's msgpack map read for id and data only (no Message
    built). Sent: one sendto per frame to the bus's group. With receive_ids, a kernel filter
    (icd.udp_filter) drops the other ids (the process's own frames)."""

    def __init__(self, bus: can.BusABC, receive_ids: Collection[int] | None) -> None:
        self.bus = bus
        self.sock = socket.socket(fileno=os.dup(bus.fileno()))    # the same socket, our own handle
        self.fd = bus.protocol == can.CanProtocol.CAN_FD
        self.kernel_filter = bool(receive_ids) and attach_id_filter(self.sock, receive_ids)
        self.destination = bus._multicast._send_destination       # the group and port the bus sends to
        self._batch = BatchSender(self.sock, self.destination)

    def send(self, can_id: int, data: bytes, is_fd: bool) -> None:
        self.sock.sendto(pack_datagram(can_id, data, is_fd), self.destination)

    def send_many(self, can_ids: Sequence[int], datas: Sequence[bytes], is_fd: bool) -> None:
        """In order, in one sendmmsg where the platform has it."""
        datagrams = [pack_datagram(can_id, data, is_fd) for can_id, data in zip(can_ids, datas)]
        if not self._batch.send(datagrams):
            for datagram in datagrams:
                self.sock.sendto(datagram, self.destination)

    def wait(self, timeout: float) -> bool:
        return bool(select.select([self.sock], [], [], max(timeout, 0.0))[0])

    def read(self) -> list[tuple[int, bytes]]:
        """(id, data) of each data frame queued; a classic bus ignores FD frames, as python-can does."""
        out = []
        while True:
            try:
                datagram = self.sock.recv(4096, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return out
            frame = unpack_datagram(datagram)
            if frame is not None and (self.fd or not frame[2]):
                out.append(frame[:2])

    def close(self) -> None:
        self.sock.close()


def udp_receive_capacity(bus: can.BusABC) -> int | None:
    """udp_multicast: enlarge the socket's receive buffer; the frames it then holds (None: not udp)."""
    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if type(bus).__name__ != "UdpMulticastBus" or not isinstance(sock, socket.socket):
        return None
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER)
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // DATAGRAM_COST


class CanTransport(Transport):
    """A python-can bus. FD frames are sent with bit-rate switching.

    `receive_ids` keeps only those CAN ids: udp_multicast loops a process's own frames back
    to it. udp_multicast has no flow control: its receive buffer is enlarged (both ends do it),
    and only where it still holds fewer than UNPACED_DATAGRAMS frames is sending paced, at
    `max_rate` frames/s in bursts of `burst` (the waits are spent receiving, so the buffer keeps
    draining); the harness's lockstep bounds what is in flight otherwise."""

    def __init__(self, bus: can.BusABC, max_rate: float | None = None, burst: int = 64,
                 receive_ids: Collection[int] | None = None):
        self.bus = bus
        self.receive_ids = None if receive_ids is None else frozenset(receive_ids)
        capacity = udp_receive_capacity(bus)
        if max_rate is None and capacity is not None and capacity < UNPACED_DATAGRAMS:
            max_rate = UDP_MULTICAST_MAX_RATE
        self._pace = _TokenBucket(max_rate, burst) if max_rate else None
        self.capacity = capacity                 # frames the receive buffer holds (None: not udp_multicast)
        self._udp = _UdpBulk(bus, self.receive_ids) if capacity is not None else None
        self._ids: list[int] = []
        self._datas: list[bytes] = []

    @property
    def is_fd(self) -> bool:
        return self.bus.protocol == can.CanProtocol.CAN_FD

    def send_many(self, can_ids: Sequence[int], datas: Sequence[bytes], is_fd: bool = False) -> None:
        if self._udp is not None and self._pace is None:
            self._udp.send_many(can_ids, datas, is_fd)
            return
        if self._udp is not None:
            send = self._udp.send
        else:
            def send(can_id: int, data: bytes, fd: bool) -> None:
                self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False, is_fd=fd,
                                          bitrate_switch=fd, check=False))
        for can_id, data in zip(can_ids, datas):
            if self._pace is not None:
                self._receive_for(self._pace.take())
            send(can_id, data, is_fd)

    def _receive_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            self._receive(left)

    def recv_many(self, timeout: float) -> tuple[list[int], list[bytes]]:
        deadline = time.monotonic() + max(timeout, 0.0)
        while not self._ids:       # filtered-out frames do not end the wait
            self._receive(max(0.0, deadline - time.monotonic()))
            if time.monotonic() >= deadline:
                break
        self._receive(0.0)
        out, self._ids, self._datas = (self._ids, self._datas), [], []
        return out

    def _receive(self, timeout: float) -> None:
        """Wait up to timeout for a frame, then take everything queued, filtered."""
        if self._udp is not None:
            messages = self._udp.read() if self._udp.wait(timeout) else []
        else:
            messages, msg = [], self.bus.recv(timeout)
            while msg is not None:
                messages.append(msg)
                msg = self.bus.recv(0.0)
            messages = [(m.arbitration_id, bytes(m.data)) for m in messages
                        if not (m.is_error_frame or m.is_remote_frame)]
        keep = self.receive_ids
        for can_id, data in messages:
            if keep is None or can_id in keep:
                self._ids.append(can_id)
                self._datas.append(data)

    def close(self) -> None:
        if self._udp is not None:
            self._udp.close()
        self.bus.shutdown()


def downlink_ids() -> frozenset[int]:
    """CAN ids the harness sends (what an FSW receives), both trackers included."""
    return frozenset({cls.CAN_ID for cls in DOWNLINK} | set(TRACKER_CAN_IDS.values()))


def uplink_ids() -> frozenset[int]:
    return frozenset(cls.CAN_ID for cls in UPLINK)


# --- endpoint -----------------------------------------------------------------------------

class Endpoint:
    """One side of the link: messages in and out through a framing and a transport."""

    def __init__(self, transport: Transport, framing: Framing):
        self.transport, self.framing = transport, framing
        self.decoder = framing.decoder()

    def send(self, msg: Message, can_id: int | None = None) -> list[Frame]:
        """Send msg (on can_id, e.g. TRACKER_CAN_IDS["ast2"]); returns the frames sent."""
        frames = self.framing.encode(msg, can_id)
        self.transport.send(frames)
        return frames

    def send_many(self, can_ids: Sequence[int], messages: Sequence[bytes]) -> tuple[list[int], list[bytes], list[int]]:
        """Send encoded messages in one batch; returns the framing's (ids, frames, frames per message)."""
        framed = self.framing.encode_many(can_ids, messages)
        self.transport.send_many(framed[0], framed[1], self.framing.is_fd)
        return framed

    def send_frames(self, frames: list[Frame]) -> None:
        self.transport.send(frames)

    def recv_many(self, timeout: float) -> list[tuple[int, bytes]]:
        """(CAN id, encoded message) of every checked message received within timeout."""
        ids, datas = self.transport.recv_many(timeout)
        return self.decoder.feed_many(ids, datas) if datas else []

    def recv_batch(self, timeout: float) -> Received:
        """recv_many as a Received (arrays of frame index and CAN id, the messages)."""
        ids, datas = self.transport.recv_many(timeout)
        return self.decoder.feed_batch(ids, datas) if datas else Received.of([])

    def recv_with_frames(self, timeout: float) -> list[tuple[Frame, list[Message]]]:
        return [(f, self.decoder.feed(f)) for f in self.transport.recv(timeout)]

    def recv(self, timeout: float) -> list[Message]:
        return [m for _, m in self.recv_tagged(timeout)]

    def recv_tagged(self, timeout: float) -> list[tuple[int, Message]]:
        """Messages with the CAN id they came on (AST1 vs AST2 trackers)."""
        types = self.decoder._types
        return [(can_id, types[can_id].decode(data)) for can_id, data in self.recv_many(timeout)]

    @property
    def corrupted(self) -> int:
        return self.decoder.corrupted

    @property
    def discarded_bytes(self) -> int:
        return self.decoder.discarded_bytes

    def close(self) -> None:
        self.transport.close()


def _env_can_config(env: Mapping[str, str]) -> dict:
    """python-can's environment configuration (CAN_CONFIG JSON, then CAN_INTERFACE/CHANNEL/BITRATE)."""
    try:
        config = json.loads(env.get("CAN_CONFIG") or "{}")
    except json.JSONDecodeError as exc:
        raise LinkConfigError(f"CAN_CONFIG is not valid JSON: {exc}") from None
    if not isinstance(config, dict):
        raise LinkConfigError("CAN_CONFIG must be a JSON object")
    for key, var in (("interface", "CAN_INTERFACE"), ("channel", "CAN_CHANNEL"), ("bitrate", "CAN_BITRATE")):
        if env.get(var):
            config[key] = env[var]
    if "bitrate" in config:
        try:
            config["bitrate"] = int(config["bitrate"])
        except ValueError:
            raise LinkConfigError(f"CAN_BITRATE must be an integer, got {config['bitrate']!r}") from None
    return config


def open_can_bus(fd: bool, env: Mapping[str, str] | None = None, **overrides) -> can.BusABC:
    """can.Bus(fd=...) configured the python-can way (arguments > environment > config file)."""
    config = {**_env_can_config(os.environ if env is None else env), **overrides}
    try:
        return can.Bus(fd=fd, **config)
    except can.CanInterfaceNotImplementedError as exc:
        raise LinkConfigError(f"no usable CAN interface ({exc}): set CAN_INTERFACE (and CAN_CHANNEL) "
                              "or a python-can config file") from exc


def _flag(env: Mapping[str, str], name: str, default: str) -> bool:
    value = env.get(name, default)
    if value not in ("0", "1"):
        raise LinkConfigError(f"{name} must be 0 or 1, got {value!r}")
    return value == "1"


def open_endpoint_from_env(env: Mapping[str, str] = os.environ) -> Endpoint:
    """The FSW's link: HIL_LINK=serial (HIL_SERIAL_URL) or can (HIL_CAN_FD + python-can's CAN_*)."""
    link = env.get("HIL_LINK")
    if link == "serial":
        url = env.get("HIL_SERIAL_URL")
        if not url:
            raise LinkConfigError("HIL_SERIAL_URL is not set (device path or pyserial URL)")
        try:
            baud = int(env.get("HIL_SERIAL_BAUD", DEFAULT_BAUDRATE))
            port = serial.serial_for_url(url, baudrate=baud, timeout=0)
        except ValueError as exc:
            raise LinkConfigError(f"HIL_SERIAL_BAUD / HIL_SERIAL_URL={url!r}: {exc}") from None
        except serial.SerialException as exc:
            raise LinkConfigError(f"HIL_SERIAL_URL={url!r} cannot be opened: {exc}") from None
        return Endpoint(SerialTransport(port), make_framing("serial"))
    if link == "can":
        fd = _flag(env, "HIL_CAN_FD", "1")
        transport = CanTransport(open_can_bus(fd, env), receive_ids=downlink_ids())
        return Endpoint(transport, make_framing("canfd" if fd else "can"))
    raise LinkConfigError(f"HIL_LINK must be 'serial' or 'can', got {link!r}")
