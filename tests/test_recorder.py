"""RunRecorder -> MCAP -> RunReader round trip, the documented block layout decoded independently,
standard readers, Foxglove-readable JSON channels, and what a killed recorder leaves."""
from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from mcap.reader import make_reader

from harness.recording import Frames, RunReader, RunRecorder, SecondRecord, writer
from harness.recording.blocks import ENCODING, BlockLayout
from harness.recording.layout import BLOCK_TOPICS, FRAMES
from icd.bulk import to_records
from icd.messages import Ack, FswAttitude, FswSample, FswSecond, Hello, ImuMessage, ImuPull, Sync, TrackerMessage
from synthetic_runs import META, START, Synthetic, records

ROOT = Path(__file__).resolve().parents[1]
IMU = ImuMessage(7, 0xFF, 2, 12_345, (1, 2, 65_535, 4), (5, 6, 7, 8))


def full_record(second: int) -> SecondRecord:
    """A record with every kind of content, the truth from synthetic_runs."""
    r = records(Synthetic(seconds=1))[0]
    r.second, r.truth.second = second, second
    r.down = Frames(np.array([-1, -1], np.int16), [b"\x02\x01\x00", b"\x05" * 40 + b"\x00"], np.array([1.5, 2.5]),
                    np.array([0.5, 1.5]), np.array([1.7e9, 1.7e9 + 1]), np.array([0, 1], np.uint8))
    r.pulls = to_records(ImuPull, [ImuPull(1, START + 0.01, IMU.encode()), ImuPull(2, START + 0.02, IMU.encode())])
    r.trackers = {"ast1": to_records(TrackerMessage, [TrackerMessage(3, 1, START + 0.1, (1, -2, 3, 1 << 30), (9, 8, 7))])}
    r.samples = to_records(FswSample, [FswSample(1, 0x31, 0, START + 0.0055, 0.01, (0.5, -0.25, 1e-3))])
    r.messages = [("/harness/sync", second + 1.0, Sync(second)), ("/fsw/hello", second + 1.0, Hello(b"b49".ljust(24, b"\0"))),
                  ("/fsw/second", second + 1.0, FswSecond(second, 99, 3, 1, 2, 3, 4, 5, math.nan, 200.0)),
                  ("/fsw/attitude", second + 1.0, FswAttitude(second, 7, 0, 1, 0, second + 1.0, (0, 0, 0, 1 << 30),
                                                              (0.0, 5e-4, 0.0), (0.1, -0.2, math.inf))),
                  ("/fsw/ack", second + 1.0, Ack(second))]
    return r


def assert_same(a: SecondRecord, b: SecondRecord) -> None:
    assert a.second == b.second
    for name in ("pulls", "samples"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes()
    assert {k: v.tobytes() for k, v in a.trackers.items()} == {k: v.tobytes() for k, v in b.trackers.items()}
    for direction in ("down", "up"):
        x, y = getattr(a, direction), getattr(b, direction)
        assert x.data == y.data and x.can_id.tolist() == y.can_id.tolist() and x.fault.tolist() == y.fault.tolist()
        for f in ("met", "imu_clock", "wall"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
    assert [(t, m) for t, _, m in a.messages if not isinstance(m, FswAttitude)] == \
        [(t, m) for t, _, m in b.messages if not isinstance(m, FswAttitude)]
    att_a, att_b = a.of_type(FswAttitude), b.of_type(FswAttitude)
    assert [m.bias[:2] for m in att_a] == [m.bias[:2] for m in att_b]       # inf is written as null: NaN back
    assert all(math.isnan(m.bias[2]) for m in att_b)
    for f in ("pull_seq", "pull_met", "pull_index", "msg_body_angle", "msg_sample_met", "att_q", "trk_epoch_met"):
        np.testing.assert_array_equal(getattr(a.truth, f), getattr(b.truth, f))
    assert a.truth.trk_name == b.truth.trk_name and a.truth.messages_in_second == b.truth.messages_in_second


def test_round_trip_every_field_and_the_metadata(tmp_path):
    path = tmp_path / "run.mcap"
    written = [full_record(START + k) for k in range(70)]          # spans several intervals
    with RunRecorder(path, {**META, "fsw": "build49"}) as rec:
        for r in written:
            rec.write(r)
        rec.event("stopped", START + 70.0, START + 70, second=START + 69)
    reader = RunReader(path)
    back = list(reader.records())
    assert reader.complete and len(back) == 70
    for a, b in zip(written, back):
        assert_same(a, b)
    assert [(e.kind, e.details) for e in reader.events] == [("stopped", {"second": START + 69})]
    assert reader.metadata["fsw"] == "build49" and reader.metadata["profile_text"] == META["profile_text"]
    assert set(reader.versions) == {"python", "numpy", "python-can", "mcap", "messenger-hil"}


def test_a_full_batch_is_written_a_step_per_later_write_and_reads_back_whole(tmp_path, monkeypatch):
    """No write() carries a whole batch (its ~5 ms in one go would starve the FSW, docs/PERFORMANCE.md):
    the MCAP messages a batch adds are spread over the writes after it, and every record still
    reads back, the last batch's too (close() writes what is left)."""
    path, added, writes = tmp_path / "run.mcap", [], []
    written = [full_record(START + k) for k in range(3 * writer.BATCH_FRAMES)]
    with RunRecorder(path, META) as rec:
        add = rec._add
        monkeypatch.setattr(rec, "_add", lambda *a: (added.append(len(writes)), add(*a)))   # by the write() it is in
        for r in written:
            writes.append(r.second)
            rec.write(r)
    counts = np.bincount(added, minlength=len(written) + 1)[:len(written)]
    one_batch = counts[writer.BATCH_FRAMES:2 * writer.BATCH_FRAMES].sum()   # the first batch, all of it
    assert one_batch > 8 * writer.BATCH_FRAMES and counts.max() <= one_batch / 3, (counts.max(), one_batch)
    back = list(RunReader(path).records())
    assert [b.second for b in back] == [r.second for r in written]
    for a, b in zip(written, back):
        assert_same(a, b)


def decode_block(schema: dict, data: bytes) -> tuple[int, list[int], list[dict]]:
    """docs/RECORDING.md's layout, decoded from the schema JSON alone (no harness code)."""
    first, frames = struct.unpack_from("<II", data)
    rows = list(struct.unpack_from(f"<{frames}I", data, 8))
    (width,) = struct.unpack_from("<H", data, 8 + 4 * frames)
    size, n = schema["itemsize"] + width, sum(rows)
    matrix = data[10 + 4 * frames:]
    assert len(matrix) == size * n
    out = []
    for i in range(n):
        raw = bytes(matrix[k * n + i] for k in range(size))
        row = {}
        for f in schema["fields"]:
            if "fields" in f:              # nested record: keep its bytes
                continue
            count = int(np.prod(f["shape"])) if f["shape"] else 1
            row[f["name"]] = np.frombuffer(raw, f["type"], count, f["offset"]).tolist()
        if schema["bytes_field"]:
            row["data"] = raw[schema["itemsize"]:]
        out.append(row)
    return first, rows, out


def test_blocks_decode_from_the_documented_layout_with_the_standard_reader(tmp_path):
    path = tmp_path / "run.mcap"
    written = [full_record(START + k) for k in range(3)]
    with RunRecorder(path, META) as rec:
        for r in written:
            rec.write(r)
    seen = set()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            seen.add(channel.topic)
            if channel.message_encoding != ENCODING:
                continue
            layout = json.loads(schema.data)
            first, rows, decoded = decode_block(layout, message.data)
            assert first == START and len(rows) == 3 and message.sequence == START
            if channel.topic == "/bus/down/frames":
                assert [r["met"] for r in decoded] == [[1.5], [2.5]] * 3
                assert [r["data"][:r["length"][0]] for r in decoded] == [d for w in written for d in w.down.data]
            if channel.topic == "/truth/pull":
                assert [r["pull_seq"][0] for r in decoded] == [p for w in written for p in w.truth.pull_seq.tolist()]
            if channel.topic == "/fsw/sample":
                assert decoded[0]["time_tag"] == [START + 0.0055] and decoded[0]["rate"][1] == -0.25
    closed_loop = {"/truth/control", "/bus/sun_sensor", "/bus/wheel_tach", "/fsw/wheel_cmd", "/fsw/thruster_cmd"}
    assert seen >= set(BLOCK_TOPICS) - {"/bus/ast2", "/run/pacing"} - closed_loop | {"/fsw/second", "/fsw/attitude",
                                                                                    "/truth/second"}
    assert not seen & closed_loop          # an open-loop recording has no closed-loop channels


def test_json_channels_are_strict_json_with_required_fields(tmp_path):
    path = tmp_path / "run.mcap"
    with RunRecorder(path, META) as rec:
        rec.write(full_record(START))
        rec.event("fsw_ready", START, START, name="build49")
    count = 0
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding != "json":
                continue
            assert schema.encoding == "jsonschema"
            spec = json.loads(schema.data)
            row = json.loads(message.data, parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
            assert spec["type"] == "object" and set(spec["required"]) <= set(row)
            count += 1
    # truth second, sync, hello, FSW second, attitude, ack, event; for Foxglove: truth and FSW
    # frame transforms, the FSW sample envelope, the event as foxglove.Log
    assert count == 11


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 20), min_size=1, max_size=8), st.data())
def test_block_codec_round_trips_any_rows_and_frames(counts, data):
    layout = BlockLayout("t", FRAMES.dtype, "data")
    n = sum(counts)
    rows = np.zeros(n, FRAMES.dtype)
    rows["met"] = data.draw(st.lists(st.floats(allow_nan=False), min_size=n, max_size=n))
    payload = data.draw(st.lists(st.binary(max_size=70), min_size=n, max_size=n))
    rows["length"] = [len(p) for p in payload]
    first, back_counts, back, padded = layout.decode(layout.encode(12_345, counts, rows, payload))
    assert first == 12_345 and back_counts.tolist() == counts
    assert back.tobytes() == rows.tobytes()
    assert [p[:n] for p, n in zip(padded, rows["length"].tolist())] == payload


CHILD = textwrap.dedent("""
    import sys, time
    sys.path[:0] = [{root!r}, {tests!r}]
    from synthetic_runs import Synthetic, records
    from harness.recording import RunRecorder
    rec = RunRecorder({path!r}, {{}})
    for r in records(Synthetic(seconds=40)):
        rec.write(r)
        rec.flush() if r.second < 10_000 + {flushed} else None
        print(r.second - 10_000, flush=True)
        if r.second - 10_000 >= {flushed} + 3:
            time.sleep(60)
""")


def test_killed_recorder_keeps_every_flushed_frame_and_standard_readers_read_them(tmp_path):
    """A SIGKILL loses only what was not flushed (the recorder flushes about once a second)."""
    path, flushed = tmp_path / "killed.mcap", 5
    code = CHILD.format(root=str(ROOT), tests=str(ROOT / "tests"), path=str(path), flushed=flushed)
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        for line in child.stdout:
            if int(line) == flushed + 3:
                break
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(10)
    reader = RunReader(path)
    seconds = [r.second for r in reader.records()]
    assert not reader.complete
    assert seconds[:flushed] == list(range(START, START + flushed)) and len(seconds) <= flushed + 4


def test_hil_recover_finishes_a_killed_recording_for_every_standard_reader(tmp_path):
    """After a SIGKILL the standard reader sees nothing; `hil recover` writes a finished copy with
    every message the killed file holds, which make_reader (and so Foxglove) and `hil report` read."""
    from mcap.reader import make_reader
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    from harness.cli import main
    path, flushed = tmp_path / "killed.mcap", 5
    code = CHILD.format(root=str(ROOT), tests=str(ROOT / "tests"), path=str(path), flushed=flushed)
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        for line in child.stdout:
            if int(line) == flushed + 3:
                break
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(10)

    def stream_count(p) -> int:
        count = 0
        with open(p, "rb") as f:
            try:
                for record in StreamReader(f, skip_magic=False).records:
                    count += isinstance(record, Message)
            except Exception:      # the cut-off tail
                pass
        return count

    def standard_count(p) -> int:
        with open(p, "rb") as f:
            try:
                return sum(1 for _ in make_reader(f).iter_messages())
            except Exception:
                return 0

    held = stream_count(path)
    assert held > 0 and standard_count(path) == 0
    assert main(["recover", str(path)]) == 0
    fixed = path.with_suffix(".recovered.mcap")
    assert standard_count(fixed) == held
    before, after = RunReader(path), RunReader(fixed)
    assert [r.second for r in before.records()] == [r.second for r in after.records()]
    assert after.complete and not before.complete
