"""What Foxglove sees in a real run's run.mcap: 2004 dates (launch epoch + MET), JSON schemas that
mean something (required fields; every message validates), foxglove.Log and
foxglove.FrameTransform with the truth's and the FSW's quaternions, per-second envelopes equal to
the 100 Hz rows they summarise, and a shipped layout that plots only what a run records.

Truth here is independent of the writer: the launch date written out by hand, the start MET from
the profile text, quaternions from the truth blocks decoded with docs/RECORDING.md's layout
alone (test_recorder.decode_block) and from the FSW's uplink frames decoded by the ICD codec."""
from __future__ import annotations

import calendar
import json
import math
import re
import subprocess
import sys
import tomllib
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from jsonschema import Draft202012Validator
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from harness.recording import RunReader
from harness.recording.json_rows import MessageEncoder
from icd.framing import make_framing
from icd.messages import SAMPLE_RATE_VALID, FswAttitude, message_types_by_id
from test_recorder import decode_block

ROOT = Path(__file__).resolve().parent.parent
LAYOUT = ROOT / "docs" / "foxglove" / "messenger-hil-layout.json"
LAUNCH_NS = calendar.timegm((2004, 8, 3, 6, 15, 56, 0, 0, 0)) * 10**9     # MESSENGER's launch, UTC
PROFILE = """
[run]
name = "foxglove-test"
duration_s = 45.0
start_met = 7000
seed = 5

[imu_clock]
rate_error_ppm = -500.0   # 10x the paper's drift: a stale or skipped message every ~20 s

[[motion.segments]]
duration_s = 1000.0
rate_deg_s = [0.01, 0.03, -0.02]
"""


class Run:
    """One real run (build49 over serial) and every message of its recording, by topic."""

    def __init__(self, out: Path) -> None:
        self.path = out / "run.mcap"
        self.start_met = tomllib.loads(PROFILE)["run"]["start_met"]
        self.messages: dict[str, list] = defaultdict(list)      # topic -> [mcap Message]
        self.schemas: dict[str, object] = {}                      # topic -> mcap Schema
        self.encodings: dict[str, str] = {}
        with open(self.path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            for channel in summary.channels.values():
                self.schemas[channel.topic] = summary.schemas[channel.schema_id]
                self.encodings[channel.topic] = channel.message_encoding
            self.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            for _, channel, message in reader.iter_messages(log_time_order=False):
                self.messages[channel.topic].append(message)

    def rows(self, topic: str) -> list[dict]:
        return [json.loads(m.data) for m in self.messages[topic]]

    def block_rows(self, topic: str) -> list[dict]:
        layout = json.loads(self.schemas[topic].data)
        return [row for m in self.messages[topic] for row in decode_block(layout, m.data)[2]]

    def block_rows_by_second(self, topic: str) -> dict[int, list[dict]]:
        layout = json.loads(self.schemas[topic].data)
        out: dict[int, list[dict]] = defaultdict(list)
        for m in self.messages[topic]:
            first, counts, rows = decode_block(layout, m.data)
            at = 0
            for k, n in enumerate(counts):
                out[first + k] += rows[at:at + n]
                at += n
        return out


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Run:
    out = tmp_path_factory.mktemp("foxglove")
    (out / "p.toml").write_text(PROFILE)
    done = subprocess.run([sys.executable, "-m", "harness.cli", "run", str(out / "p.toml"), "--fsw", "build49",
                           "--out", str(out), "--no-progress"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode in (0, 1), done.stdout + done.stderr
    return Run(out)


def json_topics(run: Run) -> list[str]:
    return sorted(t for t, enc in run.encodings.items() if enc == "json")


def test_every_json_schema_requires_fields_so_an_empty_object_is_refused(run):
    topics = json_topics(run)
    assert len(topics) >= 13
    for topic in topics:
        schema = run.schemas[topic]
        assert schema.encoding == "jsonschema"
        spec = json.loads(schema.data)
        Draft202012Validator.check_schema(spec)
        assert spec["required"], topic
        assert not Draft202012Validator(spec).is_valid({}), topic


def test_every_json_message_of_a_real_run_validates_against_its_channel_schema(run):
    checked = 0
    for topic in json_topics(run):
        validator = Draft202012Validator(json.loads(run.schemas[topic].data))
        for message in run.messages[topic]:
            row = json.loads(message.data, parse_constant=lambda c: pytest.fail(f"{topic}: non-JSON {c}"))
            errors = [e.message for e in validator.iter_errors(row)]
            assert not errors, (topic, errors[:3])
            checked += 1
    assert checked > 45 * 8


def test_log_time_is_the_launch_epoch_plus_met_and_stated_in_the_metadata(run):
    time = run.metadata["time"]
    assert time["epoch_utc"] == "2004-08-03T06:15:56Z" and int(time["epoch_ns"]) == LAUNCH_NS
    assert "MET" in time["rule"]
    seconds = [row["second"] for row in run.rows("/truth/second")]
    assert seconds == list(range(run.start_met, run.start_met + 45))
    # a second's truth row and a block beginning at a second carry that second's MET
    assert [m.log_time for m in run.messages["/truth/second"]] == [LAUNCH_NS + s * 10**9 for s in seconds]
    (block,) = run.messages["/truth/attitude"][:1]
    assert block.log_time == LAUNCH_NS + run.start_met * 10**9
    every = [m for ms in run.messages.values() for m in ms]
    assert all(m.publish_time == m.log_time for m in every)
    first, last = min(m.log_time for m in every), max(m.log_time for m in every)
    # the preamble (HELLO, ACK(READY)) is major frame start - 1; STOP follows the last second
    assert first == LAUNCH_NS + (run.start_met - 1) * 10**9 and last <= LAUNCH_NS + (run.start_met + 47) * 10**9
    # SYNC(n) is sent after the 100th pull of second n, at MET n + 1 (+ pull jitter)
    for message, row in zip(run.messages["/harness/sync"], run.rows("/harness/sync")):
        assert abs(message.log_time - LAUNCH_NS - (row["second"] + 1) * 10**9) < 5e6


def test_the_reader_gives_back_met_and_reads_a_recording_without_the_epoch_as_epoch_zero(run, tmp_path):
    """An old recording (log_time = MET ns, no "time" record) reads with the same METs."""
    old = tmp_path / "old.mcap"
    with open(run.path, "rb") as f, open(old, "wb") as out:
        reader, writer = make_reader(f), Writer(out, compression=CompressionType.ZSTD)
        writer.start()
        schemas, channels = {}, {}
        summary = reader.get_summary()
        for m in reader.iter_metadata():
            if m.name != "time":
                writer.add_metadata(m.name, dict(m.metadata))
        for sid, schema in summary.schemas.items():
            schemas[sid] = writer.register_schema(schema.name, schema.encoding, schema.data)
        for cid, ch in summary.channels.items():
            channels[cid] = writer.register_channel(ch.topic, ch.message_encoding, schemas[ch.schema_id])
        for _, ch, m in reader.iter_messages(log_time_order=False):
            t = m.log_time - LAUNCH_NS
            writer.add_message(channels[ch.id], t, m.data, t, m.sequence)
        writer.finish()
    new_reader, old_reader = RunReader(run.path), RunReader(old)
    new, back = list(new_reader.records()), list(old_reader.records())
    assert old_reader.time_base.epoch_ns == 0 and new_reader.time_base.epoch_ns == LAUNCH_NS
    assert [r.second for r in new] == [r.second for r in back] and len(new) >= 45
    new_msgs = [(t, met, m) for r in new for t, met, m in r.messages]
    assert new_msgs == [(t, met, m) for r in back for t, met, m in r.messages]
    by_sync = {m.second: met for r in new for _, met, m in r.messages if m.NAME == "SYNC"}
    assert all(abs(met - (n + 1)) < 5e-3 for n, met in by_sync.items()) and len(by_sync) == 45


def stamp_ns(row: dict) -> int:
    return row["timestamp"]["sec"] * 10**9 + row["timestamp"]["nsec"]


def test_truth_frame_transform_is_the_truth_tables_quaternion(run):
    assert run.schemas["/truth/tf"].name == "foxglove.FrameTransform"
    truth = {round(r["met"][0], 6): r["q"] for r in run.block_rows("/truth/attitude")}
    rows = run.rows("/truth/tf")
    assert len(rows) == 45
    for row in rows:
        assert (row["parent_frame_id"], row["child_frame_id"]) == ("inertial", "body_truth")
        met = (stamp_ns(row) - LAUNCH_NS) / 1e9
        q = truth[round(met, 6)]
        assert [row["rotation"][k] for k in "xyzw"] == q
        assert row["translation"] == {"x": 0.0, "y": 0.0, "z": 0.0}


def uplink_attitudes(run: Run) -> dict[int, FswAttitude]:
    """FSW_ATTITUDE as it crossed the bus: the uplink frames through the ICD's serial decoder."""
    decoder, types = make_framing("serial").decoder(), message_types_by_id()
    frames = run.block_rows("/bus/up/frames")
    out = {}
    for can_id, data in decoder.feed_many([-1] * len(frames), [f["data"][:f["length"][0]] for f in frames]):
        if types[can_id] is FswAttitude:
            m = FswAttitude.decode(data)
            out[m.second] = m
    return out


def test_fsw_attitude_quaternion_is_a_float_and_the_estimate_frame_transform_carries_it(run):
    wire = uplink_attitudes(run)
    assert len(wire) >= 40
    schema = json.loads(run.schemas["/fsw/attitude"].data)
    assert schema["properties"]["q"]["items"]["type"][0] == "number"
    tf = {round((stamp_ns(r) - LAUNCH_NS) / 1e9, 6): r for r in run.rows("/fsw/tf")}
    estimates = 0
    for row in run.rows("/fsw/attitude"):
        raw = wire[row["second"]].q
        assert row["q"] == [v / 2**30 for v in raw] and all(isinstance(v, float) for v in row["q"])
        if raw == (0, 0, 0, 0):          # no estimate yet: no transform
            assert round(row["epoch"], 6) not in tf
            continue
        t = tf[round(row["epoch"], 6)]
        assert (t["parent_frame_id"], t["child_frame_id"]) == ("inertial", "body_estimate")
        assert [t["rotation"][k] for k in "xyzw"] == row["q"]
        estimates += 1
    assert estimates == len(tf) >= 40


def test_run_log_is_every_event_as_foxglove_log(run):
    assert run.schemas["/run/log"].name == "foxglove.Log"
    events, logs = run.rows("/run/events"), run.rows("/run/log")
    assert [e["kind"] for e in events][:1] == ["fsw_ready"] and "stopped" in [e["kind"] for e in events]
    assert len(logs) == len(events)
    for event, log in zip(events, logs):
        assert log["message"].split(":")[0] == event["kind"]
        assert log["level"] == (4 if event["kind"] in ("fsw_crash", "link_dead", "fsw_babbling") else 2)
        assert stamp_ns(log) == LAUNCH_NS + round(event["met"] * 1e9)


def test_sample_envelope_is_the_min_and_max_of_the_seconds_fsw_samples(run):
    samples = run.block_rows_by_second("/fsw/sample")
    rows = run.rows("/fsw/sample_envelope")
    assert len(rows) >= 44
    f32 = lambda v: float(np.float32(v))      # noqa: E731  the ICD's f32 fields
    for row in rows:
        valid = [s for s in samples[row["second"]] if s["flags"][0] & SAMPLE_RATE_VALID]
        assert row["samples"] == len(valid) > 50
        dt = [s["dt"][0] for s in valid]
        assert (row["dt_min_ms"], row["dt_max_ms"]) == (f32(min(dt)) * 1e3, f32(max(dt)) * 1e3)
        for axis in range(3):
            rates = [s["rate"][axis] for s in valid]
            assert (row["rate_min"][axis], row["rate_max"][axis]) == (min(rates), max(rates))
    # Build 4.9 computes a rate across a skipped or stale message over 20 ms: a burst shows
    assert any(row["dt_max_ms"] > 15 for row in rows) and any(row["dt_max_ms"] < 10.1 for row in rows)


def test_truth_second_pull_dt_envelope_and_rate_match_the_truth_tables(run):
    pulls = run.block_rows_by_second("/truth/pull")
    attitude = run.block_rows_by_second("/truth/attitude")
    prev, odd = None, 0
    for row in run.rows("/truth/second"):
        index = [p["index"][0] for p in pulls[row["second"]]]
        before = [prev] if prev is not None else []          # the run's first pull has no step
        steps = [10.0 * (b - a) for a, b in zip(before + index[:-1], index[1 - len(before):])]
        assert (row["pull_dt_min_ms"], row["pull_dt_max_ms"]) == (min(steps), max(steps))
        assert row["rate"] == attitude[row["second"]][-1]["rate"]
        odd += row["pull_dt_min_ms"] == 0 or row["pull_dt_max_ms"] > 10
        assert (row["pull_dt_min_ms"] == 0) == (row["stale"] > 0)
        prev = index[-1]
    assert odd >= 1                # -500 ppm: at least one stale or skip in 45 s


PATH = re.compile(r"^(/[\w/]+)\.(\w+)(?:\[(\d+)\])?$")


def test_the_shipped_layout_plots_only_what_a_real_run_records(run):
    layout = json.loads(LAYOUT.read_text())
    config = layout["configById"]

    def panels(node):
        if isinstance(node, str):
            yield node
        else:
            yield from panels(node["first"])
            yield from panels(node["second"])
    assert sorted(panels(layout["layout"])) == sorted(config)
    plotted = 0
    for panel, cfg in config.items():
        for series in cfg.get("paths", []):
            topic, field, index = PATH.match(series["value"]).groups()
            values = [row[field] if index is None else row[field][int(index)] for row in run.rows(topic)]
            assert values and all(isinstance(v, (int, float)) for v in values), series["value"]
            assert any(v is not None and math.isfinite(v) for v in values)
            plotted += 1
        for key in ("topicToRender", "topicPath"):
            if key in cfg:
                assert cfg[key] in run.encodings and run.encodings[cfg[key]] == "json"
        for topic in cfg.get("topics", {}):
            assert run.schemas[topic].name == "foxglove.FrameTransform"
        frames = {f for t in cfg.get("topics", {}) for r in run.rows(t) for f in (r["parent_frame_id"],
                                                                                 r["child_frame_id"])}
        for key in cfg.get("transforms", {}):
            assert key.removeprefix("frame:") in frames
        if "followTf" in cfg:
            assert cfg["followTf"] in frames
    assert plotted >= 10
    kinds = {panel.split("!")[0] for panel in config}
    assert {"Plot", "3D", "RosOut"} <= kinds
    titles = " ".join(cfg.get("foxglovePanelTitle", "") for cfg in config.values())
    for figure in ("dt between IMU messages", "messages per second", "Body rate", "Gyro bias"):
        assert figure in titles


@settings(max_examples=80, deadline=None)
@given(st.lists(st.integers(-2**31, 2**31 - 1), min_size=4, max_size=4))
def test_fsw_attitude_q_is_written_in_floats_that_give_back_the_wire_integers(q):
    """Any Q30 quaternion: the row holds q x 2^-30, decoding gives the integers again, and a row
    from before (integers) reads as the same message."""
    encoder = MessageEncoder(FswAttitude)
    message = FswAttitude(9, 7, 0, 1, 0, 10.0, tuple(q), (0.5, 0.0, -0.25), (0.0, 1.0, 2.0))
    data = encoder.encode(message)
    row = json.loads(data)
    assert row["q"] == [v / 2**30 for v in q] and all(isinstance(v, float) for v in row["q"])
    assert encoder.decode(data) == message
    assert encoder.decode(json.dumps({**row, "q": q}).encode()) == message
