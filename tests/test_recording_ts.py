"""The TypeScript MCAP reader (@mcap/core, what Foxglove uses) reads every channel of a run.mcap
with the same messages as the Python `mcap` reader (docs/RECORDING.md promises both), and the
times Foxglove puts on its timeline: MESSENGER's launch (2004-08-03 06:15:56 UTC) plus MET.

Needs Node.js and the npm registry (tests/mcap_ts/package.json); skipped where either is missing."""
from __future__ import annotations

import calendar
import json
import shutil
import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader

from synthetic_runs import START, Synthetic, record

HERE = Path(__file__).parent / "mcap_ts"
LAUNCH_NS = calendar.timegm((2004, 8, 3, 6, 15, 56, 0, 0, 0)) * 10**9


@pytest.fixture(scope="module")
def ts_reader(tmp_path_factory) -> Path:
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("Node.js/npm not installed")
    work = tmp_path_factory.mktemp("mcap_ts")
    for name in ("package.json", "count.mjs"):
        shutil.copy(HERE / name, work / name)
    done = subprocess.run(["npm", "install", "--silent", "--no-audit", "--no-fund"], cwd=work,
                          capture_output=True, text=True, timeout=300)
    if done.returncode != 0:
        pytest.skip(f"npm install failed (no registry?): {done.stderr.strip()[-300:]}")
    return work / "count.mjs"


def _python_counts(path: Path) -> dict:
    topics = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for channel in summary.channels.values():
            topics[channel.topic] = {"messages": 0, "bytes": 0, "schema": summary.schemas[channel.schema_id].name,
                                     "first_log_time": None, "first_publish_time": None}
        for _, channel, message in reader.iter_messages():
            t = topics[channel.topic]
            t["messages"] += 1
            t["bytes"] += len(message.data)
            if t["first_log_time"] is None or message.log_time < int(t["first_log_time"]):
                t["first_log_time"], t["first_publish_time"] = str(message.log_time), str(message.publish_time)
    return topics


def test_typescript_reader_reads_every_channel(ts_reader, tmp_path):
    path = tmp_path / "run.mcap"
    record(path, Synthetic(seconds=70))
    done = subprocess.run(["node", str(ts_reader), str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    ts = json.loads(done.stdout)
    python = _python_counts(path)
    assert ts == python
    assert {"/bus/up/frames", "/truth/imu_message", "/fsw/sample", "/fsw/second"} <= set(ts)
    assert all(t["messages"] > 0 for t in ts.values())
    # the synthetic run starts at MET START; its FSW_SECOND(n) rows are at MET n + 1
    assert int(ts["/truth/second"]["first_log_time"]) == LAUNCH_NS + START * 10**9
    assert int(ts["/fsw/second"]["first_log_time"]) == LAUNCH_NS + (START + 1) * 10**9
    assert all(t["first_publish_time"] == t["first_log_time"] for t in ts.values())
    assert (ts["/truth/tf"]["schema"], ts["/run/log"]["schema"]) == ("foxglove.FrameTransform", "foxglove.Log")
