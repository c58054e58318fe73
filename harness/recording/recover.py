"""`hil recover`: finish a recording whose writer was killed, so that every standard reader opens it.

A SIGKILLed harness leaves an MCAP without its summary and footer: the `mcap` library's
make_reader and Foxglove then see no messages. Everything up to the last complete chunk is still
there; it is streamed (StreamReader) into a new file written by the `mcap` Writer, which adds the
indexes, summary and footer. Schemas, channels, messages (in the order recorded) and metadata are
copied unchanged; a "recovery" metadata record says what was done.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer


@dataclass
class Recovered:
    path: Path
    messages: int
    was_complete: bool          # the source already had its footer (copied all the same)


def recover(source: str | Path, target: str | Path) -> Recovered:
    """Copy what source holds up to its first incomplete record into target, a finished MCAP."""
    source, target = Path(source), Path(target)
    if source.resolve() == target.resolve():
        raise ValueError(f"{target}: recover writes a new file; give another --out")
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    messages, complete = 0, False
    with open(source, "rb") as src, open(target, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        started = False
        try:
            for record in StreamReader(src, skip_magic=False).records:
                if isinstance(record, Header):
                    writer.start(record.profile, record.library)
                    started = True
                elif isinstance(record, Schema):
                    schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                elif isinstance(record, Channel):
                    channels[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                                  schemas.get(record.schema_id, 0), record.metadata)
                elif isinstance(record, Message):
                    writer.add_message(channels[record.channel_id], record.log_time, record.data,
                                       record.publish_time, record.sequence)
                    messages += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Footer):
                    complete = True
        except (McapError, EOFError, struct.error, ValueError):
            pass                                   # cut short: everything before is kept
        if not started:
            raise ValueError(f"{source}: not an MCAP recording (no header)")
        writer.add_metadata("recovery", {"source": str(source), "messages": str(messages),
                                         "source_complete": str(complete).lower()})
        writer.finish()
    return Recovered(target, messages, complete)
