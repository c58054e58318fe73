"""Link throughput: messages and frames per second for each framing over its transports.

    python bench/link_throughput.py [--seconds N]

serial over a pty and over socket:// (loopback); canfd and classic can over python-can
`virtual` (one process) and `udp_multicast` (two processes, inside `unshare -rn` with only lo).
Each run is lockstep like the FSW protocol: 100 ImuPulls + Sync, then wait for the peer's Ack.
Prints figures; asserts nothing.
"""
from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import serial  # noqa: E402

from icd.framing import make_framing  # noqa: E402
from icd.messages import Ack, ImuPull, Stop, Sync  # noqa: E402
from icd.transport import (CanTransport, Endpoint, SerialTransport, downlink_ids,  # noqa: E402
                           open_can_bus, open_pty_pair, uplink_ids)

PULLS_PER_SECOND = 100
UDP_GROUP = "239.74.163.2"


def peer_loop(endpoint: Endpoint) -> None:
    """The FSW side: count pulls, answer each Sync with Ack, stop on Stop."""
    while True:
        for m in endpoint.recv(1.0):
            if isinstance(m, Sync):
                endpoint.send(Ack(m.second))
            elif isinstance(m, Stop):
                endpoint.send(Ack(m.second))
                return


def drive(endpoint: Endpoint, seconds: int) -> dict:
    """The harness side: lockstep seconds; returns rates and how many Syncs went unanswered."""
    frames = lost = 0
    start = time.perf_counter()
    for n in range(seconds):
        for k in range(PULLS_PER_SECOND):
            frames += len(endpoint.send(ImuPull(n * PULLS_PER_SECOND + k, n + 0.01 * k, bytes(24))))
        frames += len(endpoint.send(Sync(n)))
        lost += not _wait_ack(endpoint, n)
    elapsed = time.perf_counter() - start
    endpoint.send(Stop(seconds))
    _wait_ack(endpoint, seconds)
    messages = seconds * (PULLS_PER_SECOND + 1)
    return {"msg_per_s": round(messages / elapsed), "frames_per_s": round(frames / elapsed),
            "sim_s_per_wall_s": round(seconds / elapsed, 1), "unanswered_syncs": lost}


def _wait_ack(endpoint: Endpoint, second: int, timeout: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if Ack(second) in endpoint.recv(0.2):
            return True
    return False


def _threaded(harness: Endpoint, peer: Endpoint, seconds: int) -> dict:
    thread = threading.Thread(target=peer_loop, args=(peer,), daemon=True)
    thread.start()
    result = drive(harness, seconds)
    thread.join(5)
    harness.close()
    peer.close()
    return result


def bench_pty(seconds: int) -> dict:
    master, slave = open_pty_pair()
    peer = Endpoint(SerialTransport(serial.serial_for_url(slave, timeout=0)), make_framing("serial"))
    return _threaded(Endpoint(SerialTransport(master), make_framing("serial")), peer, seconds)


class _AcceptedSocketPort:
    """The server end of the socket:// link, with the port calls SerialTransport makes."""

    def __init__(self, conn: socket.socket):
        self.conn, self.timeout = conn, 0

    def fileno(self) -> int:
        return self.conn.fileno()

    def read(self, size: int) -> bytes:
        return self.conn.recv(size)

    def write(self, data: bytes) -> None:
        self.conn.sendall(data)

    def close(self) -> None:
        self.conn.close()


def bench_socket(seconds: int) -> dict:
    server = socket.create_server(("127.0.0.1", 0))
    client = serial.serial_for_url(f"socket://127.0.0.1:{server.getsockname()[1]}", timeout=0)
    conn, _ = server.accept()
    result = _threaded(Endpoint(SerialTransport(client), make_framing("serial")),
                       Endpoint(SerialTransport(_AcceptedSocketPort(conn)), make_framing("serial")), seconds)
    server.close()
    return result


def bench_virtual(kind: str, seconds: int) -> dict:
    channel = f"bench-{uuid.uuid4().hex}"
    ends = [Endpoint(CanTransport(open_can_bus(kind == "canfd", interface="virtual", channel=channel)),
                     make_framing(kind)) for _ in range(2)]
    return _threaded(ends[0], ends[1], seconds)


def _udp_endpoint(kind: str, harness: bool) -> Endpoint:
    """Each side keeps only the other side's ids: udp_multicast loops our own frames back."""
    bus = open_can_bus(kind == "canfd", interface="udp_multicast", channel=UDP_GROUP)
    return Endpoint(CanTransport(bus, receive_ids=uplink_ids() if harness else downlink_ids()),
                    make_framing(kind))


def _netns_setup() -> None:
    for cmd in ("ip link set lo up", "ip link set lo multicast on", "ip route add 224.0.0.0/4 dev lo"):
        subprocess.run(cmd.split(), check=True)
    out = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True, check=True).stdout
    links = [line.split(":")[1].strip() for line in out.splitlines()]
    if links != ["lo"]:
        raise SystemExit(f"refusing to send multicast: interfaces {links}")


def udp_inside_netns(kind: str, seconds: int) -> dict:
    """Runs inside the namespace: the peer is a second process."""
    _netns_setup()
    harness = _udp_endpoint(kind, harness=True)
    peer = subprocess.Popen([sys.executable, __file__, "--udp-peer", kind])
    time.sleep(0.5)                         # let the peer join the group
    result = drive(harness, seconds)
    harness.close()
    peer.wait(10)
    return result


def bench_udp(kind: str, seconds: int) -> dict:
    cmd = ["unshare", "-rn", sys.executable, __file__, "--udp-harness", kind, "--seconds", str(seconds)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        return {"error": (proc.stderr.strip().splitlines() or ["unshare failed"])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=int, default=20, help="major frames per run")
    parser.add_argument("--udp-harness", help=argparse.SUPPRESS)
    parser.add_argument("--udp-peer", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.udp_peer:
        peer = _udp_endpoint(args.udp_peer, harness=False)
        peer_loop(peer)
        peer.close()
        return
    if args.udp_harness:
        print(json.dumps(udp_inside_netns(args.udp_harness, args.seconds)))
        return
    runs = [("serial", "pty", lambda: bench_pty(args.seconds)),
            ("serial", "socket://", lambda: bench_socket(args.seconds)),
            ("canfd", "virtual", lambda: bench_virtual("canfd", args.seconds)),
            ("can", "virtual", lambda: bench_virtual("can", args.seconds)),
            ("canfd", "udp_multicast", lambda: bench_udp("canfd", args.seconds)),
            ("can", "udp_multicast", lambda: bench_udp("can", args.seconds))]
    print(f"{'framing':8} {'transport':14} result ({args.seconds} lockstep seconds of {PULLS_PER_SECOND} pulls)")
    for kind, transport, run in runs:
        print(f"{kind:8} {transport:14} {run()}")


if __name__ == "__main__":
    main()
