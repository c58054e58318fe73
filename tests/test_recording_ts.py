"""The TypeScript MCAP reader (@mcap/core, what Foxglove uses) reads every channel of a run.mcap
with the same messages as the Python `mcap` reader (docs/RECORDING.md promises both).

Needs Node.js and the npm registry (tests/mcap_ts/package.json); skipped where either is missing."""
from __future__ import annotations

import json
import shutil
import subprocess
from collections import defaultdict
from pathlib import Path

import pytest
from mcap.reader import make_reader

from synthetic_runs import Synthetic, record

HERE = Path(__file__).parent / "mcap_ts"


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
    topics = defaultdict(lambda: {"messages": 0, "bytes": 0})
    with open(path, "rb") as f:
        reader = make_reader(f)
        for channel in reader.get_summary().channels.values():
            topics[channel.topic]
        for _, channel, message in reader.iter_messages():
            topics[channel.topic]["messages"] += 1
            topics[channel.topic]["bytes"] += len(message.data)
    return dict(topics)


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
