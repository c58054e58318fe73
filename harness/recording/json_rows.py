"""Topic layouts of a run recording: JSON schemas Foxglove can open, and fast row encoders.

Rows are JSON objects with a fixed key order per topic (run_data's columnar fast path relies
on it). Numeric-only rows are rendered with one %-template per topic, which is several times
faster than json.dumps; non-finite floats are written as null so every row is strict JSON.
"""
from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass

import numpy as np

from icd.messages import ImuMessage, ImuPull, Message

_JSON_TYPES = {"int": "integer", "float": "number", "bool": "boolean", "str": "string"}


@dataclass(frozen=True)
class Col:
    """One field of a row: kind is int | float | bool | str; count > 1 makes it an array."""
    name: str
    kind: str
    count: int = 1
    doc: str = ""


def object_schema(title: str, cols: tuple[Col, ...], extra: dict | None = None) -> bytes:
    """JSON schema ("type": "object") of a row layout, as bytes for an MCAP Schema record."""
    props = dict(extra or {})
    for c in cols:
        item = {"type": [_JSON_TYPES[c.kind], "null"]}
        if c.doc:
            item["description"] = c.doc
        props[c.name] = item if c.count == 1 else {"type": "array", "items": item,
                                                   "minItems": c.count, "maxItems": c.count}
    return json.dumps({"title": title, "type": "object", "properties": props}).encode()


def _float_strings(col: np.ndarray) -> list:
    """Python floats (repr is shortest round-trip) or 'null' for NaN/inf."""
    values = col.astype(float)
    if np.isfinite(values).all():
        return values.tolist()
    return [repr(v) if math.isfinite(v) else "null" for v in values.tolist()]


class RowEncoder:
    """Encodes column arrays (one entry per row) of a numeric layout into JSON rows."""

    def __init__(self, cols: tuple[Col, ...]):
        if any(c.kind == "str" for c in cols):
            raise ValueError("RowEncoder handles numeric layouts only")
        self.cols = cols
        parts = []
        for c in cols:
            slot = "%d" if c.kind == "int" else "%s"
            value = slot if c.count == 1 else "[" + ",".join([slot] * c.count) + "]"
            parts.append(f'"{c.name}":{value}')
        self.template = "{" + ",".join(parts) + "}"

    def encode(self, columns: dict[str, np.ndarray]) -> list[bytes]:
        flat: list[list] = []
        for c in self.cols:
            col = np.asarray(columns[c.name])
            col = col.reshape(len(col), -1) if c.count > 1 else col.reshape(-1, 1)
            if col.shape[1] != c.count:
                raise ValueError(f"column {c.name}: {col.shape[1]} values per row, expected {c.count}")
            for j in range(c.count):
                flat.append(self._render(c.kind, col[:, j]))
        template = self.template
        return [(template % row).encode() for row in zip(*flat)]

    @staticmethod
    def _render(kind: str, col: np.ndarray) -> list:
        if kind == "int":
            return col.astype(np.int64).tolist()
        if kind == "bool":
            return np.where(col.astype(bool), "true", "false").tolist()
        return _float_strings(col)


# --- run topics -------------------------------------------------------------------------

FRAME_COLS = (
    Col("direction", "str", doc="down: harness -> FSW, up: FSW -> harness"),
    Col("link", "str"), Col("can_id", "int", doc="CAN arbitration id; null on serial"),
    Col("is_fd", "bool"), Col("length", "int"),
    Col("data", "str", doc="raw frame bytes, base64"),
    Col("met", "float", doc="MET, s"), Col("imu_clock", "float", doc="IMU clock, s"),
    Col("wall", "float", doc="wall clock, s since the epoch"),
    Col("fault", "str", doc="fault injected into this frame, empty if none"),
)
EVENT_COLS = (Col("kind", "str"), Col("met", "float"))   # plus a free "details" object
EVENT_EXTRA = {"details": {"type": "object", "description": "event-specific fields"}}
PACING_COLS = (Col("met", "float"), Col("wall_lag", "float", doc="wall behind schedule, s"),
               Col("fsw_latency", "float", doc="SYNC sent -> ACK received, s"))
PULL_COLS = (
    Col("second", "int"), Col("pull_seq", "int"), Col("met", "float", doc="pull MET, s"),
    Col("index", "int", doc="IMU message read"), Col("stale", "bool"),
    Col("skipped", "int", doc="messages missed before this one"),
    Col("sample_met", "float", doc="true sampling MET of the message read"),
    Col("time_tag", "int", doc="IMU time tag of the message read, counts"),
)
IMU_MESSAGE_COLS = (
    Col("index", "int"), Col("time_tag", "int"), Col("sample_met", "float"), Col("put_met", "float"),
    Col("read_by", "int", doc="first pull_seq that read it, -1 = skipped"),
    Col("body_angle", "float", 3, "integral of body rate, rad"),
    Col("imu_clock", "float", doc="IMU time at sampling, s (unwrapped)"),
    Col("rate", "float", 3, "true mean body rate since the previous message, rad/s"),
)
ATTITUDE_COLS = (Col("met", "float"), Col("q", "float", 4, "q_BI x, y, z, w"),
                 Col("rate", "float", 3, "true body rate, as SecondTruth.att_rate"))
TRACKER_COLS = (Col("name", "str"), Col("epoch_met", "float"), Col("tag_met", "float"),
                Col("q_true", "float", 4), Col("valid", "bool"))
SECOND_COLS = (Col("second", "int"), Col("messages", "int", doc="IMU messages in this second"),
               Col("stale", "int"), Col("skipped", "int"),
               Col("gyro_bias_deg_h", "float", 4),
               Col("bias_body_deg_h", "float", 3, "body-frame gyro bias truth (true axes, working gyros), deg/h"),
               Col("ast2_rel_misalignment_arcsec", "float", 3, "AST2-vs-AST1 true misalignment, AST2 axes"))


# --- icd messages -----------------------------------------------------------------------

def json_safe(value):
    """JSON-safe value: bytes -> base64, tuples -> lists, non-finite floats -> None."""
    if isinstance(value, (bytes, bytearray)):
        return base64.b64encode(value).decode()
    if isinstance(value, (tuple, list)):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def num(x) -> str:
    """A float as JSON: shortest round-trip repr, null if not finite."""
    x = float(x)
    return repr(x) if math.isfinite(x) else "null"


def _b64(value: bytes) -> str:
    return base64.b64encode(value).decode()


def _slot(code: str) -> tuple[str, object]:
    if code.endswith("s"):
        return '"%s"', _b64
    if code in "fd":
        return "%s", num
    return "%d", int


class MessageEncoder:
    """One icd message class -> JSON row of its fields, in layout order, bytes as base64.
    IMU_PULL also carries its IMU message decoded ("imu_message", null if it does not check);
    HELLO carries its name as text."""

    def __init__(self, cls: type[Message]):
        self.cls = cls
        parts, self._fields = [], []
        for f in cls.LAYOUT:
            if f.code == "x":
                continue
            slot, conv = _slot(f.code)
            many = f.count > 1 and not f.code.endswith("s")
            parts.append(f'"{f.name}":' + ("[" + ",".join([slot] * f.count) + "]" if many else slot))
            self._fields.append((f.name, conv, many))
        self.template = "{" + ",".join(parts)
        self._imu = MessageEncoder(ImuMessage) if cls is ImuPull else None

    def encode(self, message: Message) -> str:
        values = []
        for name, conv, many in self._fields:
            value = getattr(message, name)
            if many:
                values.extend(map(conv, value))
            else:
                values.append(conv(value))
        row = self.template % tuple(values)
        if self._imu is not None:
            try:
                row += ',"imu_message":' + self._imu.encode(message.imu_message)
            except ValueError:    # CorruptMessage: the raw bytes stay, the decode is null
                row += ',"imu_message":null'
        raw_name = getattr(message, "name", None)
        if isinstance(raw_name, bytes):
            row += ',"text":' + json.dumps(raw_name.rstrip(b"\0").decode("ascii", "replace"))
        return row + "}"


def _field_schema(f) -> dict:
    if f.code.endswith("s"):
        return {"type": "string", "contentEncoding": "base64", "description": f.doc}
    kind = "number" if f.code in "fd" else "integer"
    item = {"type": [kind, "null"], "description": f.doc}
    return item if f.count == 1 else {"type": "array", "items": item}


def message_schema(cls: type[Message]) -> bytes:
    props = {f.name: _field_schema(f) for f in cls.LAYOUT if f.code != "x"}
    if cls is ImuPull:
        props["imu_message"] = json.loads(message_schema(ImuMessage))
        props["imu_message"]["type"] = ["object", "null"]
    if "name" in props:
        props["text"] = {"type": "string", "description": "name as ASCII"}
    return json.dumps({"title": cls.NAME, "type": "object", "properties": props}).encode()
