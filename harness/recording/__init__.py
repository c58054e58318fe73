"""Run recordings: the MCAP layout (layout, blocks, json_rows), the writer and the streaming reader."""
from harness.recording.batch import RecordBatch, batches
from harness.recording.reader import Event, NotARunRecording, RunReader, recorded_link
from harness.recording.records import FAULTS, Frames, SecondRecord
from harness.recording.writer import RunRecorder

__all__ = ["Event", "FAULTS", "Frames", "NotARunRecording", "RecordBatch", "RunReader", "RunRecorder", "SecondRecord",
           "batches", "recorded_link"]
