"""A recorded run read back into numpy: one Table of columns per topic, plus the metadata.

Works on any run MCAP, including one whose writer was killed (no footer). Rows of a channel
are decoded in bulk when they share the first row's layout (the recorder writes fixed key
orders): the rows are joined and split on quotes, every row's keys are checked, string values
cut out, and all numbers parsed by numpy in one call. Anything else (free-form event details,
escaped strings, a null where an object was) goes through json.
Nested objects become dotted columns ("imu_message.time_tag"), except free-form ones (event
"details"), which stay one dict per row; arrays become (n, k) columns.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.mcap_scan import ChannelData, scan_mcap

FREE_FORM = {"details"}     # objects kept whole (one dict per row): event details vary by kind
PROFILE_KEYS = {"toml": "profile_text", "path": "profile_path", "name": "profile_name"}


@dataclass
class Table:
    topic: str
    log_time: np.ndarray          # MET, s
    publish_time: np.ndarray      # wall, s since the epoch
    columns: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.log_time)

    def __getitem__(self, name: str) -> np.ndarray:
        """A column; an absent topic (empty table) reads as empty columns."""
        if name not in self.columns and len(self) == 0:
            return np.zeros(0)
        return self.columns[name]

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def get(self, name: str, default=None):
        return self.columns.get(name, default)

    @classmethod
    def empty(cls, topic: str) -> "Table":
        return cls(topic, np.zeros(0), np.zeros(0), {})


@dataclass
class RunData:
    path: str
    tables: dict[str, Table]
    records: dict[str, dict[str, str]]     # MCAP metadata records by name
    complete: bool                         # the file has its footer (recorder closed)

    @property
    def metadata(self) -> dict[str, str]:
        """The run arguments as the runner passed them (profile_text etc. included)."""
        flat = dict(self.records.get("run", {}))
        for key, value in self.records.get("profile", {}).items():
            flat[PROFILE_KEYS.get(key, "profile_" + key)] = value
        return flat

    @property
    def versions(self) -> dict[str, str]:
        return dict(self.records.get("versions", {}))

    def table(self, topic: str) -> Table:
        return self.tables.get(topic) or Table.empty(topic)

    def has(self, topic: str) -> bool:
        return len(self.table(topic)) > 0


# --- columnar fast path -------------------------------------------------------------------

_STR = object()    # marks a string leaf


def _layout(obj: dict, prefix: str = "") -> tuple[list, list] | None:
    """Quoted tokens of a row in order (key bytes, or None where a string value sits) and its
    leaves (column, first value); None if the row has a shape the fast path does not handle."""
    tokens, leaves = [], []
    for key, value in obj.items():
        tokens.append(key.encode())
        name = prefix + key
        if isinstance(value, str):
            tokens.append(None)
            leaves.append((name, _STR))
        elif isinstance(value, dict):
            if key in FREE_FORM:
                return None
            sub = _layout(value, name + ".")
            if sub is None:
                return None
            tokens.extend(sub[0])
            leaves.extend(sub[1])
        elif isinstance(value, list):
            if not all(v is None or isinstance(v, (int, float)) for v in value):
                return None
            leaves.append((name, value))
        else:
            leaves.append((name, value))
    return tokens, leaves


def _split_rows(data: list[bytes], tokens: list) -> tuple[list[bytes], dict[int, list[bytes]]] | None:
    """Split the joined rows on quotes; check every row has the first row's keys in order;
    cut out the string values (replaced by a dummy 0 so the numbers stay in step)."""
    blob = b",".join(data)
    if b"\\" in blob:                   # escaped characters: let json handle it
        return None
    parts, per, n = blob.split(b'"'), len(tokens), len(data)
    if len(parts) != 2 * per * n + 1:
        return None
    quoted = parts[1::2]
    strings = {}
    for q, token in enumerate(tokens):
        if token is not None:
            if quoted[q::per] != [token] * n:
                return None
        else:
            strings[q] = quoted[q::per]
            parts[2 * q::2 * per] = [b":0"] * n
    return parts[0::2], strings


def _numbers(outside: list[bytes], n: int, width: int) -> np.ndarray | None:
    text = (b"".join(outside).translate(None, b"{}[]:")
            .replace(b"true", b"1").replace(b"false", b"0").replace(b"null", b"nan"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            flat = np.fromstring(text.decode(), sep=",") if width else np.zeros(0)
        except (ValueError, DeprecationWarning):
            return None
    return flat.reshape(n, width) if flat.size == width * n else None


def _fast_columns(data: list[bytes], first: dict) -> dict[str, np.ndarray] | None:
    layout = _layout(first)
    if layout is None:
        return None
    tokens, leaves = layout
    split = _split_rows(data, tokens)
    if split is None:
        return None
    outside, strings = split
    width = sum(len(v) if isinstance(v, list) else 1 for _, v in leaves)
    flat = _numbers(outside, len(data), width)
    if flat is None:
        return None
    string_cols = iter(strings.values())
    columns, at = {}, 0
    for name, value in leaves:
        k = len(value) if isinstance(value, list) else 1
        if value is _STR:
            col = np.empty(len(data), dtype=object)
            col[:] = [b.decode() for b in next(string_cols)]
            columns[name] = col
        else:
            columns[name] = _typed(flat[:, at:at + k] if isinstance(value, list) else flat[:, at], value)
        at += k
    return columns


def _typed(col: np.ndarray, sample) -> np.ndarray:
    if isinstance(sample, bool):
        return col.astype(bool)
    if isinstance(sample, int) and np.all(np.isfinite(col)) and np.all(col == np.round(col)):
        return col.astype(np.int64)
    return col


# --- json path ----------------------------------------------------------------------------

def _flatten(row: dict, prefix: str, out: dict) -> None:
    for key, value in row.items():
        if isinstance(value, dict) and key not in FREE_FORM:
            _flatten(value, prefix + key + ".", out)
        else:
            out[prefix + key] = value


def _json_column(values: list) -> np.ndarray:
    kinds = {type(v) for v in values}
    if kinds == {type(None)}:
        return np.full(len(values), np.nan)
    if kinds <= {int, bool} and kinds:
        return np.array(values, dtype=bool if kinds == {bool} else np.int64)
    if kinds <= {int, float, type(None)} and kinds - {type(None)}:
        return np.array([np.nan if v is None else v for v in values], dtype=float)
    if list in kinds and kinds <= {list, type(None)}:
        width = {len(v) for v in values if v is not None}
        if len(width) == 1:
            blank = [None] * width.pop()
            try:
                return np.array([[np.nan if x is None else x for x in (blank if v is None else v)]
                                 for v in values], dtype=float)
            except (ValueError, TypeError):
                pass
    col = np.empty(len(values), dtype=object)
    col[:] = values
    return col


def _json_columns(data: list[bytes]) -> dict[str, np.ndarray]:
    rows = json.loads(b"[" + b",".join(data) + b"]")
    flat = []
    for row in rows:
        out: dict = {}
        _flatten(row, "", out)
        flat.append(out)
    names = list(dict.fromkeys(k for row in flat for k in row))
    return {name: _json_column([row.get(name) for row in flat]) for name in names}


def _table(ch: ChannelData) -> Table:
    log_time = np.array(ch.log_time, dtype=np.int64) / 1e9
    publish_time = np.array(ch.publish_time, dtype=np.int64) / 1e9
    first = json.loads(ch.data[0]) if ch.data else {}
    columns = (_fast_columns(ch.data, first) if isinstance(first, dict) else None)
    if columns is None:
        columns = _json_columns(ch.data)
    return Table(ch.topic, log_time, publish_time, columns)


def _merge(a: Table, b: Table) -> Table:
    """Two channels on one topic: concatenate the columns both have."""
    names = [n for n in a.columns if n in b.columns]
    return Table(a.topic, np.concatenate([a.log_time, b.log_time]),
                 np.concatenate([a.publish_time, b.publish_time]),
                 {n: np.concatenate([a[n], b[n]]) for n in names})


def load_run(path: str | Path) -> RunData:
    scan = scan_mcap(path)
    tables: dict[str, Table] = {}
    for ch in scan.channels.values():
        if not ch.data:
            continue
        table = _table(ch)
        tables[ch.topic] = _merge(tables[ch.topic], table) if ch.topic in tables else table
    return RunData(str(path), tables, scan.metadata, scan.has_footer)
