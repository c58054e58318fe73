"""Injected faults over classic CAN, end to end (issue 10): the FSW's corruption count is the
corruptions, not corruptions plus duplicates, so `frames_corrupted_missed` can see a miss.

Runs over udp_multicast inside the bench's private network namespace (`unshare -rn`); skipped
where the kernel does not allow it. Truth: the fault codes recorded with each downlink frame."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from harness import netns
from harness.recording import FAULTS
from icd.framing import make_framing
from icd.messages import FswSecond, ImuPull, TrackerMessage
from run_tables import load

ROOT = Path(__file__).resolve().parent.parent
PROFILE = """
[run]
name = "can-faults"
duration_s = 12.0
start_met = 5000
seed = 11

[faults]
corrupt_probability = 0.05
duplicate_probability = 0.05
drop_probability = 0.02
"""


@pytest.mark.slow
@pytest.mark.skipif(not netns.unshare_available(), reason="unshare -rn not permitted here")
def test_classic_can_fsw_counts_corruptions_not_duplicates(tmp_path):
    (tmp_path / "p.toml").write_text(PROFILE)
    cmd = [sys.executable, "-m", "harness.cli", "run", str(tmp_path / "p.toml"), "--out", str(tmp_path / "out"),
           "--no-progress", "--no-figures", "--link", "can", "--classic-can", "--fsw", "build49"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert done.returncode in (0, 1), done.stdout + done.stderr
    data = load(tmp_path / "out" / "run.mcap")
    down = data.frames("down")
    codes = [FAULTS[k] for k in down.fault.tolist()]
    corrupted = codes.count("corrupt")                    # one flipped frame per corrupted message
    duplicated = sum(1 for c in codes if c == "duplicate")
    assert corrupted > 5 and duplicated > 20, (corrupted, duplicated)
    # what crossed the bus (drops are recorded, not sent), decoded afresh: corruptions only
    sent = [(i, d) for i, d, c in zip(down.can_id.tolist(), down.data, codes) if c != "drop"]
    decoder = make_framing("can").decoder()
    delivered = decoder.feed_many([i for i, _ in sent], [d for _, d in sent])
    assert decoder.corrupted == corrupted
    assert any(ImuPull.CAN_ID == i for i, _ in delivered) and any(TrackerMessage.size() == len(m) for _, m in delivered)
    # the FSW's own counter and the score
    assert data.messages(FswSecond)[-1].frames_corrupted == corrupted
    metrics = json.loads((tmp_path / "out" / "summary.json").read_text())["metrics"]
    assert (metrics["frames_corrupted"], metrics["frames_corrupted_injected"]) == (corrupted, corrupted)
    assert metrics["frames_corrupted_missed"] == 0
