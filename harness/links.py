"""Harness side of the link: pty / pyserial URL / python-can bus, and downlink fault injection.

The harness opens its end before the FSW starts (nothing is missed) and hands the FSW its end
through the environment (HIL_LINK, HIL_SERIAL_URL, HIL_CAN_FD, CAN_*).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import can
import can.util
import numpy as np
import serial

from harness import netns
from harness.profile import FaultsSection
from icd.framing import make_framing
from icd.messages import DOWNLINK, TRACKER_CAN_IDS, UPLINK, TrackerMessage
from icd.transport import CanTransport, Endpoint, SerialTransport, open_can_bus, open_pty_pair

UDP_MULTICAST = "udp_multicast"
UDP_MULTICAST_GROUP = "239.74.163.2"   # python-can's IPv4 default group; the IPv6 one received nothing
FAULT_STREAM = 0xFA17                  # RNG stream of the injector, apart from the scenario's


@dataclass
class HarnessLink:
    """The harness's open end of the link and what the FSW needs to open the other end."""
    kind: str                 # framing kind: "serial" | "canfd" | "can"
    endpoint: Endpoint
    fsw_env: dict[str, str]
    fsw_serial_url: str = ""  # for "{serial_url}" in a custom FSW command
    description: str = ""

    def send_many(self, can_ids: list[int], datas: list[bytes]) -> None:
        """One batch of frames (serial: one non-blocking write; udp_multicast is paced by icd)."""
        self.endpoint.transport.send_many(can_ids, datas, self.endpoint.framing.is_fd)

    def close(self) -> None:
        self.endpoint.transport.close()


def open_serial_link(serial_url: str | None = None, fsw_serial_url: str = "") -> HarnessLink:
    """A pty pair by default (FSW gets the slave path); else a pyserial URL (real port, socket://)."""
    if serial_url is None:
        master, slave_path = open_pty_pair()
        transport, fsw_url, what = SerialTransport(master, nonblocking=True), slave_path, f"pty {slave_path}"
    else:
        port = serial.serial_for_url(serial_url, timeout=0)
        transport, fsw_url, what = SerialTransport(port, nonblocking=True), fsw_serial_url, f"serial {serial_url}"
    env = {"HIL_LINK": "serial", "HIL_SERIAL_URL": fsw_url}
    return HarnessLink("serial", Endpoint(transport, make_framing("serial")), env, fsw_url, what)


def configured_can_interface(interface: str | None) -> str | None:
    """The python-can interface in force: explicit argument, can.rc, CAN_INTERFACE/CAN_CONFIG, config file."""
    if interface:
        return interface
    for source in (can.rc, can.util.load_environment_config(), can.util.load_file_config()):
        found = source.get("interface") or source.get("bustype")
        if found:
            return found
    return None


def can_needs_private_netns(interface: str | None) -> bool:
    """No interface configured means udp_multicast, which runs only in a private namespace."""
    return configured_can_interface(interface) in (None, UDP_MULTICAST)


def open_can_link(fd: bool = True, interface: str | None = None, channel: str | None = None) -> HarnessLink:
    """A python-can bus configured the python-can way, explicit interface/channel winning."""
    overrides: dict[str, str] = {}
    if interface:
        overrides["interface"] = interface
    if channel:
        overrides["channel"] = channel
    if configured_can_interface(interface) in (None, UDP_MULTICAST):
        netns.require_private()           # lo only, or nothing is sent
        overrides.setdefault("interface", UDP_MULTICAST)
        overrides.setdefault("channel", UDP_MULTICAST_GROUP)
    bus = open_can_bus(fd, **overrides)
    # only FSW output: udp_multicast hands a sender its own frames back, and a real bus has other nodes
    bus.set_filters(_id_filters(UPLINK))
    env = {"HIL_LINK": "can", "HIL_CAN_FD": "1" if fd else "0", "CAN_CONFIG": _fsw_can_config()}
    env.update({f"CAN_{key.upper()}": str(value) for key, value in overrides.items()})
    kind = "canfd" if fd else "can"
    what = f"{kind} {overrides.get('interface', 'configured')} {overrides.get('channel', '')}".strip()
    transport = CanTransport(bus, receive_ids=frozenset(f["can_id"] for f in _id_filters(UPLINK)))
    return HarnessLink(kind, Endpoint(transport, make_framing(kind)), env, "", what)


def _id_filters(classes) -> list[dict]:
    ids = {cls.CAN_ID for cls in classes} | (set(TRACKER_CAN_IDS.values()) if TrackerMessage in classes else set())
    return [{"can_id": can_id, "can_mask": 0x7FF, "extended": False} for can_id in sorted(ids)]


def _fsw_can_config() -> str:
    """CAN_CONFIG for the FSW: the user's, plus filters that keep only harness frames, so its
    own frames echoed back by udp_multicast never reach its decoder."""
    try:
        config = json.loads(os.environ.get("CAN_CONFIG") or "{}")
    except json.JSONDecodeError:
        config = {}
    return json.dumps({**config, "can_filters": _id_filters(DOWNLINK)})


# --- downlink fault injection --------------------------------------------------------------

FAULT_CODES = {"": 0, "corrupt": 1, "drop": 2, "duplicate": 3, "garbage": 4}   # harness.recording.FAULTS


@dataclass
class DownlinkFaults:
    """Corrupts, drops, duplicates, or (serial) prefixes garbage to data messages, never Sync/Stop.

    Faults act on a message's whole transfer (all its classic-CAN segments), so each has one
    defined effect on the receiver: a corrupted message fails exactly one check, a dropped one is
    missing from the sequence, a duplicate arrives twice. Corruption flips one bit of the bytes
    that carry the message (never padding, never a segment header, never into a serial delimiter).
    """
    faults: FaultsSection
    kind: str
    seed: int
    rng: np.random.Generator = field(init=False)
    counts: dict[str, int] = field(default_factory=lambda: dict(corrupt=0, drop=0, duplicate=0, garbage=0))

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng([self.seed, FAULT_STREAM])

    @property
    def active(self) -> bool:
        f = self.faults
        return max(f.corrupt_probability, f.drop_probability, f.duplicate_probability,
                   f.garbage_probability) > 0

    def apply(self, size: int, ids: list[int], frames: list[bytes]) -> tuple[list[int], list[bytes], list[int]]:
        """The frames of one data message (of `size` bytes) as injected: (ids, bytes, fault codes);
        a dropped frame stays in the list (fault 2) and is recorded but not sent."""
        draw = self.rng.random(4)     # always four draws: the stream does not depend on outcomes
        f = self.faults
        if draw[1] < f.drop_probability:
            self.counts["drop"] += 1
            return ids, frames, [FAULT_CODES["drop"]] * len(frames)
        sent, codes = list(frames), [0] * len(frames)
        if draw[0] < f.corrupt_probability:
            self.counts["corrupt"] += 1
            i = int(self.rng.integers(len(frames)))
            sent[i], codes[i] = self._flip_bit(frames[i], i, size), FAULT_CODES["corrupt"]
        ids = list(ids)
        if draw[2] < f.duplicate_probability:       # a clean second copy of the whole transfer
            self.counts["duplicate"] += 1
            ids, sent, codes = ids + ids, sent + list(frames), codes + [FAULT_CODES["duplicate"]] * len(frames)
        frames = sent
        if draw[3] < f.garbage_probability and self.kind == "serial":
            self.counts["garbage"] += 1
            ids, frames, codes = [-1] + ids, [self._garbage()] + frames, [FAULT_CODES["garbage"]] + codes
        return ids, frames, codes

    def _flip_bit(self, frame: bytes, index: int, size: int) -> bytes:
        lo, hi = self._payload_span(len(frame), index, size)
        data = bytearray(frame)
        pos, bit = int(self.rng.integers(lo, hi)), int(self.rng.integers(8))
        if self.kind == "serial" and data[pos] == 1 << bit:
            bit = (bit + 1) % 8           # a zero byte would split the COBS frame in two
        data[pos] ^= 1 << bit
        return bytes(data)

    def _payload_span(self, length: int, index: int, size: int) -> tuple[int, int]:
        if self.kind == "serial":
            return 0, length - 1                       # all but the 0x00 delimiter
        if self.kind == "canfd":
            return 0, size                             # the message, not the padding
        return 1, 1 + min(7, size - 7 * index)         # classic: behind the header byte

    def _garbage(self) -> bytes:
        """1-16 non-zero bytes: they merge with the next frame, which must still be recovered."""
        n = int(self.rng.integers(1, 17))
        return bytes(self.rng.integers(1, 256, n, dtype=np.uint8))
