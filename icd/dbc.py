"""The CAN FD DBC of the bench, generated from the LAYOUT tables of icd/messages.py.

`python -m icd.dbc` rewrites icd/messenger_hil.dbc (committed; tests check it is current).
Signals are little-endian at their byte offsets; the embedded S-SIRU message of IMU_PULL is
unfolded into imu_* signals; HELLO's name is 24 8-bit signals; every message ends in `crc`, which
on CAN covers the frame's id too (docs/ICD.md 4.2); `imu_crc` is the S-SIRU message's own.
"""
from __future__ import annotations

import struct
import sys
from collections import OrderedDict
from pathlib import Path

import cantools
from cantools.database.can import Database, Message as DbcMessage, Node, Signal
from cantools.database.can.formats.dbc import DbcSpecifics
from cantools.database.can.formats.dbc.dbc_attribute import DbcAttribute
from cantools.database.can.formats.dbc.dbc_attribute_definition import DbcAttributeDefinition
from cantools.database.conversion import BaseConversion

from .framing import canfd_length
from .messages import ALL_MESSAGES, DOWNLINK, TRACKER_CAN_IDS, Field, ImuMessage, Message, TrackerMessage

DBC_PATH = Path(__file__).with_name("messenger_hil.dbc")
HARNESS, FSW = "HIL_HARNESS", "FSW"
_SIGNED = set("bhiq")


def field_signals(f: Field, offset: int, prefix: str = "") -> list[Signal]:
    """The signals of one layout field starting at byte `offset`."""
    if f.code == "x":
        return []
    if f.code.endswith("s"):
        return _bytes_signals(f, offset, prefix)
    size = struct.calcsize("<" + f.code)
    names = [f.name] if f.count == 1 else [f"{f.name}_{i}" for i in range(f.count)]
    return [_signal(prefix + name, offset + i * size, size, f) for i, name in enumerate(names)]


def _bytes_signals(f: Field, offset: int, prefix: str) -> list[Signal]:
    if f.name == "imu" and f.code == "24s":       # IMU_PULL carries a whole SSIRU_IMU message
        return layout_signals(ImuMessage, offset, prefix + "imu_")
    n = struct.calcsize("<" + f.code)
    return [_signal(f"{prefix}{f.name}_{i}", offset + i, 1, Field(f.name, "B", doc=f.doc)) for i in range(n)]


def _signal(name: str, offset: int, size: int, f: Field) -> Signal:
    is_float = f.code in "fd"
    conversion = BaseConversion.factory(scale=f.scale, offset=0, is_float=is_float)
    return Signal(name, start=offset * 8, length=size * 8, byte_order="little_endian",
                  is_signed=f.code in _SIGNED, conversion=conversion, unit=f.unit or None,
                  comment=f.doc or None)


MESSAGE_CRC_DOC = "CRC-16/CCITT-FALSE over the preceding bytes"
FRAME_CRC_DOC = ("CRC-16/CCITT-FALSE over the CAN id (2 bytes, little-endian) and the preceding bytes: "
                 "the message CRC XOR a per-id constant (docs/ICD.md 4.2)")


def layout_signals(cls: type[Message], offset: int = 0, prefix: str = "",
                   crc_doc: str = MESSAGE_CRC_DOC) -> list[Signal]:
    """All signals of a message, CRC included, from its LAYOUT."""
    signals = []
    for f in cls.LAYOUT:
        signals += field_signals(f, offset, prefix)
        offset += struct.calcsize("<" + (f.code if f.code.endswith(("s", "x")) else f.code * f.count))
    crc = Field("crc", "H", doc=crc_doc)
    return signals + [_signal(prefix + "crc", offset, 2, crc)]


def _frames(cls: type[Message]) -> list[tuple[str, int]]:
    if cls is TrackerMessage:
        return [(name.upper(), can_id) for name, can_id in TRACKER_CAN_IDS.items()]
    return [(cls.NAME, cls.CAN_ID)]


def build_database() -> Database:
    messages = []
    for cls in ALL_MESSAGES:
        sender = HARNESS if cls in DOWNLINK else FSW
        for name, can_id in _frames(cls):
            messages.append(DbcMessage(
                frame_id=can_id, name=name, length=canfd_length(cls.size()),
                signals=layout_signals(cls, crc_doc=FRAME_CRC_DOC), senders=[sender], is_fd=True,
                comment=(cls.__doc__ or "").strip()))
    db = Database(messages=messages, nodes=[Node(HARNESS), Node(FSW)], version="1.0",
                  dbc_specifics=_canfd_specifics())
    db.refresh()
    return db


def _canfd_specifics() -> DbcSpecifics:
    """BusType = "CAN FD" makes cantools write VFrameFormat StandardCAN_FD per message."""
    bus_type = DbcAttributeDefinition("BusType", default_value="", kind=None, type_name="STRING")
    return DbcSpecifics(attributes=OrderedDict(BusType=DbcAttribute("CAN FD", bus_type)),
                        attribute_definitions=OrderedDict(BusType=bus_type))


def dbc_text() -> str:
    """The DBC with LF line ends (cantools writes CRLF), so the committed file diffs cleanly."""
    return build_database().as_dbc_string().replace("\r\n", "\n")


def main(argv: list[str]) -> int:
    path = Path(argv[0]) if argv else DBC_PATH
    path.write_text(dbc_text())
    db = cantools.database.load_file(path)
    print(f"wrote {path}: {len(db.messages)} messages")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
