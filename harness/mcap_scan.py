"""A minimal, fast MCAP record scanner: messages grouped by channel, metadata, footer presence.

Why not mcap.reader: its per-message objects cost ~3.5 us each, which alone would cap loading
below the 200k messages/s target. This walks the records of the MCAP spec directly (top level
and inside chunks), keeps each message's raw bytes per channel, and stops cleanly at the first
incomplete record, so a file whose writer was killed (no footer) yields every completed chunk.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import zstandard

MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_METADATA = 0x02, 0x04, 0x05, 0x06, 0x0C
_RECORD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<HIQQ")
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


@dataclass
class ChannelData:
    topic: str
    data: list[bytes] = field(default_factory=list)
    log_time: list[int] = field(default_factory=list)        # ns
    publish_time: list[int] = field(default_factory=list)    # ns


@dataclass
class Scan:
    channels: dict[int, ChannelData] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    has_footer: bool = False
    truncated: bool = False     # an incomplete or unreadable record ended the scan
    _appenders: dict = field(default_factory=dict, repr=False)   # channel id -> bound list appends

    def appender(self, cid: int) -> tuple:
        ch = self.channels.setdefault(cid, ChannelData(f"<channel {cid}>"))
        self._appenders[cid] = (ch.data.append, ch.log_time.append, ch.publish_time.append)
        return self._appenders[cid]


def _string(buf: bytes, off: int) -> tuple[str, int]:
    n = _U32.unpack_from(buf, off)[0]
    return buf[off + 4:off + 4 + n].decode(), off + 4 + n


def _string_map(buf: bytes, off: int) -> dict[str, str]:
    end = off + 4 + _U32.unpack_from(buf, off)[0]
    off += 4
    out = {}
    while off < end:
        key, off = _string(buf, off)
        out[key], off = _string(buf, off)
    return out


def _chunk_records(buf: bytes, body: int) -> bytes:
    usize = _U64.unpack_from(buf, body + 16)[0]
    compression, off = _string(buf, body + 28)
    n = _U64.unpack_from(buf, off)[0]
    data = buf[off + 8:off + 8 + n]
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.decompress(data)
    if compression:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    return data


def _walk(buf: bytes, off: int, end: int, scan: Scan) -> bool:
    """Scan records in buf[off:end]; False if an incomplete record was met."""
    unpack_record, unpack_message, channels = _RECORD.unpack_from, _MESSAGE.unpack_from, scan.channels
    appenders = scan._appenders
    while off + 9 <= end:
        op, length = unpack_record(buf, off)
        body, nxt = off + 9, off + 9 + length
        if nxt > end:
            return False
        if op == OP_MESSAGE:
            cid, _, log_time, publish_time = unpack_message(buf, body)
            add = appenders.get(cid) or scan.appender(cid)
            add[0](buf[body + 22:nxt])
            add[1](log_time)
            add[2](publish_time)
        elif op == OP_CHUNK:
            inner = _chunk_records(buf, body)
            _walk(inner, 0, len(inner), scan)
        elif op == OP_CHANNEL:
            cid = _U16.unpack_from(buf, body)[0]
            topic, _ = _string(buf, body + 4)
            known = channels.setdefault(cid, ChannelData(topic))
            known.topic = topic
        elif op == OP_METADATA:
            name, moff = _string(buf, body)
            scan.metadata[name] = _string_map(buf, moff)
        elif op == OP_FOOTER:
            scan.has_footer = True
        off = nxt
    return off == end


def scan_mcap(path: str | Path) -> Scan:
    buf = Path(path).read_bytes()
    if not buf.startswith(MAGIC):
        raise ValueError(f"{path}: not an MCAP file")
    scan = Scan()
    try:
        complete = _walk(buf, len(MAGIC), len(buf), scan)
    except (struct.error, zstandard.ZstdError, UnicodeDecodeError, ValueError):
        complete = False
    scan.truncated = not complete and not scan.has_footer
    return scan
