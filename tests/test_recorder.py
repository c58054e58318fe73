"""RunRecorder -> MCAP -> load_run round trip, Foxglove-readable JSON channels, crash recovery."""
from __future__ import annotations

import base64
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader

from harness import run_data
from harness.mcap_scan import scan_mcap
from harness.recorder import RunRecorder
from harness.run_data import load_run
from icd.framing import Frame
from icd.messages import FswSample, FswSecond, Hello, ImuMessage, ImuPull, TrackerMessage
from synthetic_runs import BETA, OMEGA, START, Synthetic, record, sample_met

ROOT = Path(__file__).resolve().parents[1]
IMU = ImuMessage(7, 0xFF, 2, 12_345, (1, 2, 65_535, 4), (5, 6, 7, 8))


def _write_bus(rec: RunRecorder) -> None:
    rec.frame("down", "serial", Frame(None, b"\x00\x01\xfe"), START + 0.01, 0.5, 1.7e9)
    rec.frame("up", "canfd", Frame(0x200, bytes(range(48)), True), START + 0.02, 0.51, 1.7e9 + 0.25, fault="corrupt")
    rec.message("/bus/imu_pull", ImuPull(1, START + 0.01, IMU.encode()), START + 0.01)
    rec.message("/bus/imu_pull", ImuPull(2, START + 0.02, b"\xff" * 24), START + 0.02)   # does not decode
    rec.message("/bus/ast1", TrackerMessage(3, 1, START + 0.1, (1, -2, 3, 1 << 30), (9, 8, 7)), START + 0.2)
    rec.message("/fsw/hello", Hello(b"build49 v1".ljust(24, b"\0")), START)
    rec.message("/fsw/sample", FswSample(1, 0x31, 0, START + 0.0055, 0.01, (0.5, -0.25, 1e-3)), START + 0.01)
    rec.message("/fsw/second", FswSecond(START, 99, 3, 1, 2, 3, 4, 5, math.nan, 200.0), START + 1)
    rec.event("fsw_ready", START, name="build49")
    rec.pacing(START + 0.01, 2.5e-4, math.nan)


def test_round_trip_bus_messages_and_metadata(tmp_path):
    path = tmp_path / "run.mcap"
    with RunRecorder(path, {"profile_text": "[run]\nname = 'x'\n", "fsw": "build49", "seed": "3"}) as rec:
        _write_bus(rec)
    run = load_run(path)
    assert run.complete
    frames = run.table("/bus/frames")
    assert [base64.b64decode(d) for d in frames["data"]] == [b"\x00\x01\xfe", bytes(range(48))]
    assert np.isnan(frames["can_id"][0]) and frames["can_id"][1] == 0x200
    assert frames["is_fd"].tolist() == [False, True] and frames["fault"].tolist() == ["", "corrupt"]
    assert frames.log_time.tolist() == pytest.approx([START + 0.01, START + 0.02], abs=1e-9)
    assert frames.publish_time[1] == pytest.approx(1.7e9 + 0.25, abs=1e-6)
    pulls = run.table("/bus/imu_pull")
    assert pulls["imu_message.time_tag"][0] == 12_345 and pulls["imu_message.gyro"][0].tolist() == [1, 2, 65_535, 4]
    assert np.isnan(pulls["imu_message.time_tag"][1])            # the corrupt one decoded to null
    sample = run.table("/fsw/sample")
    assert sample["time_tag"][0] == START + 0.0055 and sample["rate"][0].tolist() == [0.5, -0.25, np.float32(1e-3)]
    second = run.table("/fsw/second")
    assert second["messages"][0] == 99 and np.isnan(second["drift_ppm"][0]) and second["drift_period"][0] == 200.0
    assert run.table("/bus/ast1")["q"][0].tolist() == [1, -2, 3, 1 << 30]
    assert run.table("/fsw/hello")["text"][0] == "build49 v1"
    assert run.table("/run/events")["details"][0] == {"name": "build49"}
    assert np.isnan(run.table("/run/pacing")["fsw_latency"][0])
    assert run.metadata == {"profile_text": "[run]\nname = 'x'\n", "fsw": "build49", "seed": "3"}
    assert set(run.versions) == {"python", "numpy", "python-can", "mcap", "messenger-hil"}


def test_truth_rows_round_trip_with_joins(tmp_path):
    path = tmp_path / "run.mcap"
    record(path, Synthetic(seconds=3, stale={150}, skip={149}))
    run = load_run(path)
    pulls, msgs = run.table("/truth/pull"), run.table("/truth/imu_message")
    assert len(pulls) == 300 and pulls["stale"].sum() == 1 and pulls["skipped"].sum() == 1
    np.testing.assert_allclose(pulls["sample_met"], sample_met(pulls["index"]), atol=1e-12)
    assert (pulls["time_tag"] == (pulls["index"] * 2500) % 65536).all()
    t = msgs["sample_met"][1:] - START
    expected = OMEGA + BETA * (t + (t - 0.01))           # mean rate over the previous 10 ms
    np.testing.assert_allclose(msgs["rate"][1:, 1], expected, rtol=1e-9)
    assert np.isnan(msgs["rate"][0]).all()
    assert run.table("/truth/second")["second"].tolist() == [START, START + 1, START + 2]
    assert run.table("/truth/tracker")["name"].tolist()[:2] == ["ast1", "ast2"]
    assert run.table("/truth/attitude")["q"].shape == (30, 4)


def test_file_is_strict_json_foxglove_readable(tmp_path):
    path = tmp_path / "run.mcap"
    with RunRecorder(path, {}) as rec:
        _write_bus(rec)
    count = 0
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
            assert json.loads(schema.data)["type"] == "object"
            row = json.loads(message.data, parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
            assert isinstance(row, dict)
            count += 1
    assert count == 10


def test_topic_carries_one_message_type_and_close_is_idempotent(tmp_path):
    rec = RunRecorder(tmp_path / "run.mcap", {})
    rec.message("/fsw/sample", FswSample(1, 0, 0, 0.0, 0.0, (0.0, 0.0, 0.0)), 1.0)
    with pytest.raises(ValueError, match="/fsw/sample"):
        rec.message("/fsw/sample", FswSecond(1, 1, 1, 1, 1, 1, 1, 1, 1.0, 1.0), 1.0)
    rec.close()
    rec.close()
    rec.flush()
    assert load_run(tmp_path / "run.mcap").complete


def test_fast_and_json_decoders_agree(tmp_path):
    path = tmp_path / "run.mcap"
    record(path, Synthetic(seconds=2, faults=["corrupt", ""]))
    for ch in scan_mcap(path).channels.values():
        if ch.topic == "/run/events":        # free-form details: json path by design
            continue
        fast = run_data._fast_columns(ch.data, json.loads(ch.data[0]))
        assert fast is not None, ch.topic
        slow = run_data._json_columns(ch.data)
        assert fast.keys() == slow.keys()
        for name in fast:
            a, b = fast[name], slow[name]
            if a.dtype == object:
                assert a.tolist() == b.tolist()
            else:
                np.testing.assert_array_equal(a, b.astype(a.dtype))


CHILD = textwrap.dedent("""
    import sys, time
    sys.path[:0] = [{root!r}, {tests!r}]
    from synthetic_runs import Synthetic, _truth
    from harness.recorder import RunRecorder
    s = Synthetic(seconds=60)
    pos, met, idx = s.pulls()
    rec = RunRecorder({path!r}, {{}})
    for n in range(s.seconds):
        t = _truth(s, 10_000 + n, pos, met, idx)
        rec.truth(t)
        rec.flush()
        print(n, flush=True)
        if n >= {flushed}:
            rec.truth(_truth(s, 10_001 + n, pos, met, idx))   # logged, never flushed
            time.sleep(60)
""")


def test_killed_recorder_loses_at_most_the_last_second(tmp_path):
    path, flushed = tmp_path / "killed.mcap", 5
    code = CHILD.format(root=str(ROOT), tests=str(ROOT / "tests"), path=str(path), flushed=flushed)
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        for line in child.stdout:
            if int(line) == flushed:
                break
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(10)
    run = load_run(path)
    assert not run.complete
    seconds = run.table("/truth/second")["second"].tolist()
    assert seconds[:flushed + 1] == list(range(START, START + flushed + 1))
    assert len(seconds) <= flushed + 2
    reference = 0
    with open(path, "rb") as f:   # the reference reader recovers the same messages, then hits EOF
        try:
            for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                reference += 1
        except EndOfFile:
            pass
    assert reference == sum(len(t) for t in run.tables.values())
