"""A small recording read back whole, for assertions (the product reads recordings streamed)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from harness.recording import Event, Frames, RecordBatch, RunReader
from icd.messages import Message


@dataclass
class Run:
    batch: RecordBatch           # every record: concatenated truth, samples, pulls, faults
    events: list[Event]
    complete: bool
    metadata: dict[str, str]

    def frames(self, direction: str) -> Frames:
        return Frames.concat([getattr(r, direction) for r in self.batch.records])

    def messages(self, cls: type[Message]) -> list:
        return self.batch.of_type(cls)

    def event_kinds(self) -> list[str]:
        return [e.kind for e in self.events]


def load(path: str | Path) -> Run:
    reader = RunReader(path)
    records = list(reader.records())
    return Run(RecordBatch(records), reader.events, reader.complete, reader.metadata)
