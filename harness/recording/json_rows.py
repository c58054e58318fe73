"""The low-rate channels of a recording: JSON rows with JSON schemas that Foxglove opens.

One row per message for the per-second ICD messages (SYNC, ACK, FSW_SECOND, FSW_ATTITUDE, ...),
one per second for /truth/second, one per event. ICD messages are rendered with a %-template per
message type (several times faster than json.dumps) and read back into the same message objects
(floats round-trip exactly through repr; NaN and inf are written as null and read back as NaN).
Scaled integer fields (FSW_ATTITUDE's Q30 quaternion) are written in physical units, the integer
times its power-of-two LSB, which is exact both ways; the frames keep the wire integers.
"""
from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass

from icd.messages import Message

_JSON_TYPES = {"int": "integer", "float": "number", "bool": "boolean", "str": "string"}


@dataclass(frozen=True)
class Col:
    """One field of a row: kind is int | float | bool | str; count > 1 makes it an array."""
    name: str
    kind: str
    count: int = 1
    doc: str = ""


def object_schema(title: str, cols: tuple[Col, ...], extra: dict | None = None) -> bytes:
    """JSON schema ("type": "object", every column required) of a row layout."""
    props = dict(extra or {})
    for c in cols:
        item = {"type": [_JSON_TYPES[c.kind], "null"]}
        if c.doc:
            item["description"] = c.doc
        props[c.name] = item if c.count == 1 else {"type": "array", "items": item,
                                                   "minItems": c.count, "maxItems": c.count}
    return json.dumps({"title": title, "type": "object", "properties": props,
                       "required": [c.name for c in cols]}).encode()


EVENT_COLS = (Col("kind", "str"), Col("met", "float"))   # plus a free "details" object
EVENT_EXTRA = {"details": {"type": "object", "description": "event-specific fields"}}
SECOND_COLS = (Col("second", "int"), Col("messages", "int", doc="IMU messages in this second"),
               Col("stale", "int"), Col("skipped", "int"),
               Col("gyro_bias_deg_h", "float", 4),
               Col("bias_body_deg_h", "float", 3, "body-frame gyro bias truth (true axes, working gyros), deg/h"),
               Col("ast2_rel_misalignment_arcsec", "float", 3, "AST2-vs-AST1 true misalignment, AST2 axes"),
               Col("pull_dt_min_ms", "float", doc="smallest true message step between consecutive pulls "
                   "this second, in 10 ms message periods (0 = stale, 20 = one skipped; null: the run's first pull)"),
               Col("pull_dt_max_ms", "float", doc="largest true message step between consecutive pulls, ms"),
               Col("rate", "float", 3, "true body rate x, y, z at the end of the second, rad/s"))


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


class Raw(str):
    """A preformatted JSON number: %r of it gives its text unquoted."""
    def __repr__(self) -> str:
        return str(self)


def _slot(code: str) -> str:
    if code.endswith("s"):
        return '"%s"'
    return "%r" if code in "fd" else "%d"


def scaled(f) -> bool:
    """An integer field carried in physical units (its LSB a power of two, so exact both ways)."""
    return f.code not in "fdx" and not f.code.endswith("s") and f.scale != 1.0 and math.frexp(f.scale)[0] == 0.5


class MessageEncoder:
    """One icd message class <-> JSON row of its fields in layout order (bytes as base64;
    HELLO also carries its name as "text")."""

    def __init__(self, cls: type[Message]):
        self.cls = cls
        parts, self._fields, self._floats, self._bytes, self._scaled, at = [], [], [], [], [], 0
        for f in cls.LAYOUT:
            if f.code == "x":
                continue
            slot = "%r" if scaled(f) else _slot(f.code)
            many = f.count > 1 and not f.code.endswith("s")
            parts.append(f'"{f.name}":' + ("[" + ",".join([slot] * f.count) + "]" if many else slot))
            self._fields.append((f.name, many, f.code, f.scale if scaled(f) else None))
            width = f.count if many else 1
            if f.code in "fd":
                self._floats += range(at, at + width)
            elif f.code.endswith("s"):
                self._bytes.append(at)
            elif scaled(f):
                self._scaled += ((i, f.scale) for i in range(at, at + width))
            at += width
        self.template = "{" + ",".join(parts)

    def encode(self, message: Message) -> bytes:
        flat = []
        for name, many, _, _ in self._fields:
            if many:
                flat.extend(getattr(message, name))
            else:
                flat.append(getattr(message, name))
        if self._floats:
            total = sum(map(flat.__getitem__, self._floats))      # finite iff every value is (or overflow)
            if type(total) is not float or not math.isfinite(total):
                for i in self._floats:                         # NaN/inf -> null, numpy scalars -> float
                    if type(flat[i]) is not float or not math.isfinite(flat[i]):
                        flat[i] = Raw(num(flat[i]))
        for i in self._bytes:
            flat[i] = _b64(flat[i])
        for i, scale in self._scaled:
            flat[i] = float(flat[i]) * scale
        row = self.template % tuple(flat)
        raw_name = getattr(message, "name", None)
        if isinstance(raw_name, bytes):
            row += ',"text":' + json.dumps(raw_name.rstrip(b"\0").decode("ascii", "replace"))
        return (row + "}").encode()

    def decode(self, data: bytes) -> Message:
        row = json.loads(data)
        values = []
        for name, many, code, scale in self._fields:
            value = row[name]
            if code.endswith("s"):
                values.append(base64.b64decode(value))
            elif scale is not None:
                values.append(tuple(_unscale(v, scale) for v in value) if many else _unscale(value, scale))
            elif code in "fd":
                values.append(tuple(_float(v) for v in value) if many else _float(value))
            else:
                values.append(tuple(value) if many else value)
        return self.cls(*values)


def _float(value) -> float:
    return math.nan if value is None else float(value)


def _unscale(value, scale: float) -> int:
    """A scaled field back to its wire integer; a JSON integer is one already (recordings made
    before scaled fields were written in physical units)."""
    return value if isinstance(value, int) else int(round(value / scale))


def _field_schema(f) -> dict:
    if f.code.endswith("s"):
        return {"type": "string", "contentEncoding": "base64", "description": f.doc}
    kind = "number" if f.code in "fd" or scaled(f) else "integer"
    doc = f"{f.doc} (physical units: the wire integer x {f.scale!r})" if scaled(f) else f.doc
    item = {"type": [kind, "null"], "description": doc}
    return item if f.count == 1 else {"type": "array", "items": item, "minItems": f.count, "maxItems": f.count}


def message_schema(cls: type[Message]) -> bytes:
    props = {f.name: _field_schema(f) for f in cls.LAYOUT if f.code != "x"}
    required = list(props)
    if "name" in props:
        props["text"] = {"type": "string", "description": "name as ASCII"}
    return json.dumps({"title": cls.NAME, "type": "object", "properties": props, "required": required}).encode()
