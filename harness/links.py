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
from cobs.cobs import decode as cobs_decode, encode as cobs_encode

from harness import netns
from harness.profile import FaultsSection
from icd.framing import CAN_SEGMENT_PAYLOAD, SERIAL_DELIMITER, make_framing
from icd.messages import DOWNLINK, TRACKER_CAN_IDS, UPLINK, TrackerMessage
from icd.serial_checks import ID_BYTES
from icd.transport import CanTransport, Endpoint, SerialTransport, open_can_bus, open_pty_pair

UDP_MULTICAST = "udp_multicast"
UDP_MULTICAST_GROUP = "239.74.163.2"   # python-can's IPv4 default group; the IPv6 one received nothing
FAULT_STREAM = 0xFA17                  # RNG stream of the injector, apart from the scenario's
CAN_FRAME_BYTES = 8                    # classic CAN data field (icd.framing: header + segment)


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
DECISION_ORDER = ("drop", "corrupt", "duplicate", "garbage")   # cumulative thresholds of the one draw
DETAIL_SCALE = float(1 << 53)   # a uniform draw -> the integer that seeds a faulted message's details


@dataclass
class DownlinkFaults:
    """Drops, corrupts, duplicates or prefixes garbage to downlink data messages, never Sync/Stop.

    The decision is made per logical message, from the run's seed alone, so every link sees the same
    messages faulted: each data message takes two uniform draws whatever the link or the batching
    (the first picks at most one fault, the second seeds its details: byte, bit, garbage). Then it is
    realised in the link's framing, on the message's whole transfer (all its classic-CAN segments):
    a corrupted message fails exactly one check, a dropped one is missing from the sequence, a
    duplicate arrives twice. Corruption flips one bit of the message itself (never the id, padding,
    a segment header or a serial delimiter), so the same message bit is wrong on every link.
    Garbage is junk between frames on a byte stream: serial only. A CAN controller hands software
    whole frames or nothing, so on CAN the message just goes out clean (nothing else recorded).
    """
    faults: FaultsSection
    kind: str
    seed: int
    rng: np.random.Generator = field(init=False)
    active: bool = field(init=False)      # any fault at all: else the session sends untouched
    counts: dict[str, int] = field(default_factory=lambda: dict(corrupt=0, drop=0, duplicate=0, garbage=0))

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng([self.seed, FAULT_STREAM])
        f = self.faults
        self._thresholds = np.cumsum([f.drop_probability, f.corrupt_probability, f.duplicate_probability,
                                      f.garbage_probability])
        self.active = bool(self._thresholds[-1] > 0)

    def decide(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next n data messages' faults (FAULT_CODES) and detail seeds: two draws per message,
        row by row, so n messages at once or one at a time draw the same."""
        draw = self.rng.random((n, 2))
        which = np.searchsorted(self._thresholds, draw[:, 0], side="right")    # len(order): none
        codes = np.array([FAULT_CODES[name] for name in DECISION_ORDER] + [0])[which]
        return codes, (draw[:, 1] * DETAIL_SCALE).astype(np.int64)

    def realise(self, code: int, detail: int, message: bytes, ids: list[int],
                frames: list[bytes]) -> tuple[list[int], list[bytes], list[int]]:
        """One message's frames as injected: (ids, bytes, fault codes); a dropped frame stays in
        the list (fault 2) and is recorded but not sent."""
        n = len(frames)
        if code == FAULT_CODES["drop"]:
            self.counts["drop"] += 1
            return ids, frames, [code] * n
        if code == FAULT_CODES["duplicate"]:       # a clean second copy of the whole transfer
            self.counts["duplicate"] += 1
            return ids + ids, frames + frames, [0] * n + [code] * n
        rng = np.random.default_rng([self.seed, FAULT_STREAM, detail])
        if code == FAULT_CODES["corrupt"]:
            self.counts["corrupt"] += 1
            frame, at, bit = self._located(len(message), int(rng.integers(len(message) * 8)))
            out, codes = list(frames), [0] * n
            out[frame], codes[frame] = self._flipped(frames[frame], at, bit), code
            return ids, out, codes
        if code == FAULT_CODES["garbage"] and self.kind == "serial":
            self.counts["garbage"] += 1
            return [-1] + ids, [_garbage(rng)] + frames, [code] + [0] * n
        return ids, frames, [0] * n

    def _located(self, size: int, message_bit: int) -> tuple[int, int, int]:
        """(frame, byte offset in it, bit) carrying bit `message_bit` of the message."""
        byte, bit = divmod(message_bit, 8)
        if self.kind == "can":                     # behind each segment's header byte
            segment, offset = divmod(byte, CAN_SEGMENT_PAYLOAD)
            return segment, CAN_FRAME_BYTES - CAN_SEGMENT_PAYLOAD + offset, bit
        return 0, byte, bit                        # serial: of the decoded frame, after the id

    def _flipped(self, frame: bytes, at: int, bit: int) -> bytes:
        if self.kind != "serial":
            data = bytearray(frame)
            data[at] ^= 1 << bit
            return bytes(data)
        # serial: flip the bit under COBS (the link CRC kept), then stuff again: one frame that
        # fails its link check, whatever byte value the flip makes
        raw = bytearray(cobs_decode(frame[:-len(SERIAL_DELIMITER)]))
        raw[ID_BYTES + at] ^= 1 << bit
        return cobs_encode(bytes(raw)) + SERIAL_DELIMITER


def _garbage(rng: np.random.Generator) -> bytes:
    """1-16 non-zero bytes: they merge with the next frame, which must still be recovered."""
    n = int(rng.integers(1, 17))
    return bytes(rng.integers(1, 256, n, dtype=np.uint8))
