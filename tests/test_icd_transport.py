"""Transports end to end: pty pair, socket:// on loopback, python-can virtual, udp_multicast
between two processes in a private network namespace, SocketCAN vcan (skipped without one)."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st
import serial

from icd.framing import Frame, make_framing
from icd.messages import Ack, Hello, ImuPull, Sync, TRACKER_CAN_IDS, TrackerMessage
from icd.transport import (CanTransport, Endpoint, LinkConfigError, SerialTransport, open_can_bus,
                           open_endpoint_from_env, open_pty_pair)

ROOT = Path(__file__).resolve().parents[1]
# bytes a cooked tty would translate, echo or swallow (CR, LF, ^C, XON, XOFF, DEL, ^D, ^Z)
TTY_HOSTILE = b"\r\n\x03\x11\x13\x7f\x04\x1a" + bytes(16)


def pulls(n: int) -> list[ImuPull]:
    return [ImuPull(i, 100 + 0.01 * i, bytes([i % 256, 0x0D, 0x0A, 0x11]) * 6) for i in range(n)]


def recv_n(endpoint: Endpoint, n: int, timeout: float = 5.0) -> list:
    """Up to n messages within timeout seconds (a deadline, not a count of reads: a read may return
    one small TCP segment's worth, and a loaded host delivers those one by one)."""
    got: list = []
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        got += endpoint.recv(0.05)
    return got


def exchange(harness: Endpoint, fsw: Endpoint, n: int = 300) -> None:
    """Downlink n pulls + one carrying tty-hostile bytes + Sync; uplink an Ack."""
    sent = pulls(n) + [ImuPull(n, 1.0, TTY_HOSTILE), Sync(7)]
    for msg in sent:
        harness.send(msg)
    assert recv_n(fsw, len(sent)) == sent
    fsw.send(Ack(7))
    assert recv_n(harness, 1) == [Ack(7)]
    assert harness.corrupted == fsw.corrupted == 0


# --- serial -------------------------------------------------------------------------------

def test_pty_pair_with_pyserial_slave():
    master, slave_path = open_pty_pair()
    harness = Endpoint(SerialTransport(master), make_framing("serial"))
    fsw = open_endpoint_from_env({"HIL_LINK": "serial", "HIL_SERIAL_URL": slave_path})
    try:
        exchange(harness, fsw)
    finally:
        fsw.close()
        harness.close()


def test_pty_both_ends_send_large_batches_without_deadlock():
    """Both ends write far more than the pty holds at once: the FSW end (a pyserial port, written
    with os calls) blocks until the harness end (non-blocking, pumping) reads; all arrives."""
    master, slave_path = open_pty_pair()
    harness = Endpoint(SerialTransport(master, nonblocking=True), make_framing("serial"))
    fsw = open_endpoint_from_env({"HIL_LINK": "serial", "HIL_SERIAL_URL": slave_path})
    assert fsw.transport._os_io
    down, up = pulls(3000), [Ack(i) for i in range(12000)]        # ~140 kB and ~130 kB
    got_down: list = []

    def fsw_side() -> None:                                         # answers first, then reads
        fsw.send_many([m.CAN_ID for m in up], [m.encode() for m in up])
        got_down.extend(recv_n(fsw, len(down), timeout=20))

    peer = threading.Thread(target=fsw_side, daemon=True)
    try:
        harness.send_many([m.CAN_ID for m in down], [m.encode() for m in down])
        peer.start()
        got_up: list = []
        for _ in range(400):
            got_up += [m for _, m in harness.recv_tagged(0.05)]
            if len(got_up) == len(up) and not harness.transport.pending and not peer.is_alive():
                break
        assert got_up == up and got_down == down
    finally:
        fsw.close()
        harness.close()


def test_pty_recv_times_out_empty():
    master, _ = open_pty_pair()
    transport = SerialTransport(master)
    assert transport.recv(0.05) == []
    transport.close()


def _tcp_read(conn: socket.socket, count: int) -> list:
    decoder, got = make_framing("serial").decoder(), []
    conn.settimeout(5)
    while len(got) < count:
        got += decoder.feed(Frame(None, conn.recv(4096)))
    return got


def _tcp_peer(server: socket.socket, result: dict) -> None:
    """The loopback peer: waits for Hello (pyserial's socket:// flushes input while opening),
    then sends frames in odd-sized pieces and decodes the answer."""
    conn, _ = server.accept()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    with conn:
        result["hello"] = _tcp_read(conn, 1)
        data = b"".join(f.data for m in pulls(200) + [Sync(3)] for f in make_framing("serial").encode(m))
        for i in range(0, len(data), 37):
            conn.sendall(data[i:i + 37])
        result["got"] = _tcp_read(conn, 1)


def test_socket_url_on_loopback():
    server = socket.create_server(("127.0.0.1", 0))
    result: dict = {}
    peer = threading.Thread(target=_tcp_peer, args=(server, result), daemon=True)
    peer.start()
    url = f"socket://127.0.0.1:{server.getsockname()[1]}"
    fsw = open_endpoint_from_env({"HIL_LINK": "serial", "HIL_SERIAL_URL": url})
    hello = Hello(b"socket test".ljust(24, b"\0"))
    try:
        fsw.send(hello)
        assert recv_n(fsw, 201) == pulls(200) + [Sync(3)]
        fsw.send(Ack(3))
        peer.join(5)
        assert result == {"hello": [hello], "got": [Ack(3)]}
    finally:
        fsw.close()
        server.close()


# --- python-can virtual -------------------------------------------------------------------

@pytest.mark.parametrize("fd", [True, False], ids=["canfd", "can"])
def test_virtual_bus(fd, monkeypatch):
    channel = f"icd-{uuid.uuid4().hex}"
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    harness = Endpoint(CanTransport(open_can_bus(fd, interface="virtual", channel=channel)),
                       make_framing("canfd" if fd else "can"))
    fsw = open_endpoint_from_env({"HIL_LINK": "can", "HIL_CAN_FD": "1" if fd else "0",
                                  "CAN_CONFIG": json.dumps({"interface": "virtual"}), "CAN_CHANNEL": channel})
    try:
        exchange(harness, fsw, n=100)
        t = TrackerMessage(1, 1, 9.0, (1, 2, 3, 4), (5, 6, 7))
        frames = harness.send(t, TRACKER_CAN_IDS["ast2"])
        assert all(f.is_fd == fd and len(f.data) == (48 if fd else 8) for f in frames)
        assert fsw.recv_tagged(1.0) == [(0x111, t)]
        harness.send(Ack(1))              # an uplink id: the FSW side keeps downlink ids only
        assert fsw.transport.recv(0.1) == []
    finally:
        fsw.close()
        harness.close()


# --- configuration errors -----------------------------------------------------------------

@pytest.mark.parametrize("env, variable", [
    ({}, "HIL_LINK"),
    ({"HIL_LINK": "usb"}, "HIL_LINK"),
    ({"HIL_LINK": "serial"}, "HIL_SERIAL_URL"),
    ({"HIL_LINK": "serial", "HIL_SERIAL_URL": "/nonexistent/tty"}, "HIL_SERIAL_URL"),
    ({"HIL_LINK": "can", "HIL_CAN_FD": "yes"}, "HIL_CAN_FD"),
    ({"HIL_LINK": "can", "CAN_CONFIG": "{oops"}, "CAN_CONFIG"),
    ({"HIL_LINK": "can", "CAN_INTERFACE": "virtual", "CAN_BITRATE": "fast"}, "CAN_BITRATE"),
    ({"HIL_LINK": "can"}, "CAN_INTERFACE"),
])
def test_misconfiguration_names_the_variable(env, variable, monkeypatch, tmp_path):
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))       # no ~/can.conf either
    monkeypatch.chdir(tmp_path)
    with pytest.raises(LinkConfigError, match=variable):
        open_endpoint_from_env(env)


# --- udp_multicast between two processes, inside `unshare -rn` --------------------------

NETNS_DRIVER = r'''
import json, subprocess, sys, time
kind, role = sys.argv[1], sys.argv[2]
if role == "harness":   # the child ("fsw") shares the namespace set up here
    for cmd in ("ip link set lo up", "ip link set lo multicast on", "ip route add 224.0.0.0/4 dev lo"):
        subprocess.run(cmd.split(), check=True)
links = [l.split(":")[1].strip() for l in subprocess.run(["ip", "-o", "link"], capture_output=True,
         text=True, check=True).stdout.splitlines()]
if links != ["lo"]:
    print(json.dumps({"error": f"interfaces {links}"})); sys.exit(3)
from icd.framing import make_framing
from icd.messages import Hello, ImuPull, Sync, Stop, Ack, FswSample
from icd.transport import CanTransport, Endpoint, downlink_ids, open_can_bus, uplink_ids
bus = open_can_bus(kind == "canfd", interface="udp_multicast", channel="239.74.163.2")
# udp_multicast loops our own frames back: keep only the other side's ids
ep = Endpoint(CanTransport(bus, receive_ids=downlink_ids() if role == "fsw" else uplink_ids()), make_framing(kind))
def wait(cls, timeout=5.0):
    for _ in range(int(timeout / 0.05)):
        for m in ep.recv(0.05):
            if isinstance(m, cls):
                return m
    raise SystemExit(f"{role}: no {cls.__name__}")
if role == "fsw":
    ep.send(Hello(b"echo".ljust(24, b"\0")))
    seen, idle = [], 0
    while idle < 10:              # an orphaned peer gives up after 10 s of silence
        got = ep.recv(1.0)
        idle = 0 if got else idle + 1
        for m in got:
            if isinstance(m, ImuPull):
                seen.append(m)
            elif isinstance(m, Sync):
                for p in seen:
                    ep.send(FswSample(p.pull_seq, 1, 0, p.met, 0.01, (0.0, 0.0, 0.0)))
                ep.send(Ack(m.second)); seen = []
            elif isinstance(m, Stop):
                ep.send(Ack(m.second)); ep.close(); sys.exit(0)
else:
    child = subprocess.Popen([sys.executable, "-c", sys.argv[3], kind, "fsw"])
    wait(Hello)
    echoed = 0
    for second in range(5):       # full seconds: 600 classic segments, more than the socket buffer
        for k in range(100):
            ep.send(ImuPull(second * 100 + k, second + 0.01 * k, bytes(24)))
        ep.send(Sync(second))
        samples, deadline = [], time.monotonic() + 5.0
        while True:               # classic CAN: a recv may hold only part of a transfer
            got = ep.recv(0.5)
            samples += [m for m in got if isinstance(m, FswSample)]
            if Ack(second) in got:
                break
            if time.monotonic() > deadline:
                raise SystemExit("harness: timeout")
        echoed += sum(s.pull_seq // 100 == second for s in samples)
    ep.send(Stop(5)); wait(Ack); ep.close()
    print(json.dumps({"echoed": echoed, "corrupted": ep.corrupted, "child_rc": child.wait(5), "links": links}))
'''


def unshare_available() -> bool:
    try:
        return subprocess.run(["unshare", "-rn", "true"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.mark.skipif(not unshare_available(), reason="unshare -rn (user + network namespace) not permitted")
@pytest.mark.parametrize("kind", ["canfd", "can"])
def test_udp_multicast_two_processes_in_private_netns(kind):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(["unshare", "-rn", sys.executable, "-c", NETNS_DRIVER, kind, "harness", NETNS_DRIVER],
                          capture_output=True, text=True, timeout=60, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result == {"echoed": 500, "corrupted": 0, "child_rc": 0, "links": ["lo"]}


# --- SocketCAN ----------------------------------------------------------------------------

@pytest.mark.vcan
@pytest.mark.skipif(not Path("/sys/class/net/vcan0").exists(), reason="no SocketCAN vcan0 interface")
def test_socketcan_vcan_fd():
    harness = Endpoint(CanTransport(open_can_bus(True, interface="socketcan", channel="vcan0")),
                       make_framing("canfd"))
    fsw = open_endpoint_from_env({"HIL_LINK": "can", "HIL_CAN_FD": "1",
                                  "CAN_INTERFACE": "socketcan", "CAN_CHANNEL": "vcan0"})
    try:
        exchange(harness, fsw, n=50)
    finally:
        fsw.close()
        harness.close()


def test_serial_transport_without_fileno_uses_timeouts():
    port = serial.serial_for_url("loop://", timeout=0)
    transport = SerialTransport(port)
    assert transport._fd is None
    endpoint = Endpoint(transport, make_framing("serial"))
    endpoint.send(Sync(1))
    assert recv_n(endpoint, 1) == [Sync(1)]
    assert transport.recv(0.02) == []
    endpoint.close()


def test_can_pacing_keeps_receiving(monkeypatch):
    """A paced send takes at least (frames - burst) / rate, and frames arriving meanwhile are kept."""
    import time
    channel = f"icd-{uuid.uuid4().hex}"
    paced = CanTransport(open_can_bus(False, interface="virtual", channel=channel), max_rate=2000, burst=10)
    other = CanTransport(open_can_bus(False, interface="virtual", channel=channel))
    try:
        other.send(make_framing("can").encode(Ack(1)))
        start = time.monotonic()
        paced.send(make_framing("can").encode(Sync(0)) * 210)
        assert time.monotonic() - start >= (210 - 10) / 2000
        assert paced.recv(0.1) == make_framing("can").encode(Ack(1))
        assert len(other.recv(0.5)) == 210
    finally:
        paced.close()
        other.close()


def test_kernel_id_filter_keeps_only_the_given_ids_of_python_can_datagrams():
    """icd.udp_filter on a loopback UDP socket: datagrams as python-can's udp_multicast packs them;
    only the kept ids arrive, and a datagram of another layout is let through."""
    import can
    from can.interfaces.udp_multicast.utils import pack_message, unpack_message
    from icd.udp_filter import attach_id_filter

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert attach_id_filter(rx, {0x200, 0x210, 0x7F1})
        for can_id in (0x100, 0x200, 0x110, 0x210, 0x7F0, 0x7F1):
            tx.sendto(pack_message(can.Message(arbitration_id=can_id, data=bytes(8), is_extended_id=False)),
                      rx.getsockname())
        tx.sendto(b"not msgpack at all, long enough to reach the id offset....", rx.getsockname())
        rx.settimeout(0.5)
        got = [rx.recv(4096) for _ in range(4)]
        assert [unpack_message(d).arbitration_id for d in got[:3]] == [0x200, 0x210, 0x7F1]
        assert got[3].startswith(b"not msgpack")
        rx.settimeout(0.1)
        with pytest.raises(socket.timeout):
            rx.recv(4096)
    finally:
        rx.close()
        tx.close()


@pytest.mark.parametrize("family, host", [(socket.AF_INET, "127.0.0.1"), (socket.AF_INET6, "::1")])
def test_a_sendmmsg_batch_delivers_every_datagram_in_order_byte_for_byte(family, host):
    """icd.udp_mmsg on loopback UDP: up to 1,500 datagrams of 1-97 bytes (more than a classic-CAN
    second; as many as the receive buffer holds) in one call arrive as sent; a timeout-mode socket
    (non-blocking fd, as python-can's) included."""
    from icd.transport import DATAGRAM_COST
    from icd.udp_mmsg import BatchSender
    rx, tx = socket.socket(family, socket.SOCK_DGRAM), socket.socket(family, socket.SOCK_DGRAM)
    try:
        rx.bind((host, 0))
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)       # the kernel caps it at rmem_max
        tx.settimeout(1.0)
        room = rx.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // DATAGRAM_COST - 10
        sent = [os.urandom(1 + k % 97) for k in range(min(1500, room))]
        sender = BatchSender(tx, rx.getsockname())
        if not sender.available:
            pytest.skip("no sendmmsg on this platform (the transport sends one datagram at a time)")
        assert sender.send(sent) and sender.send([])
        rx.settimeout(0.5)
        assert [rx.recv(4096) for _ in sent] == sent
    finally:
        rx.close()
        tx.close()


@given(can_id=st.integers(0, 0x7FF), data=st.binary(max_size=64), is_fd=st.booleans())
def test_udp_datagrams_are_python_can_s_own_bytes(can_id, data, is_fd):
    """icd.udp_datagram packs what python-can's udp_multicast pack_message packs for the same frame,
    and reads back what unpack_message reads, from the bench's datagrams and from python-can's."""
    from can.interfaces.udp_multicast.utils import pack_message, unpack_message
    from icd.udp_datagram import pack_datagram, unpack_datagram
    frame = can.Message(arbitration_id=can_id, data=data, is_extended_id=False, is_fd=is_fd,
                        bitrate_switch=is_fd, check=False)
    assert pack_datagram(can_id, data, is_fd) == pack_message(frame)
    theirs = can.Message(timestamp=1.5e9, arbitration_id=can_id, data=data, is_extended_id=False, is_fd=is_fd,
                         channel="can0", check=False)
    read = unpack_message(pack_message(theirs))
    assert unpack_datagram(pack_message(theirs)) == (read.arbitration_id, bytes(read.data), read.is_fd)


def test_udp_datagrams_that_are_no_data_frame_are_skipped():
    from can.interfaces.udp_multicast.utils import pack_message
    from icd.udp_datagram import unpack_datagram
    assert unpack_datagram(pack_message(can.Message(arbitration_id=1, is_error_frame=True))) is None
    assert unpack_datagram(pack_message(can.Message(arbitration_id=1, is_remote_frame=True))) is None
    assert unpack_datagram(b"\x93\x01\x02") is None and unpack_datagram(b"") is None
