"""The fault catalogue (issue 10): every fault the bench can inject, one short run each, is
detected, named in summary.json and report.html, and ends with the exit status the README
promises (0 every criterion passed, 1 a criterion failed, 3 the run broke).

Truth is taken from the recording (the frames as sent, with their fault codes; the pulls'
S-SIRU status bits; the trackers' validity) and checked against what the FSW under test
reported, or against the breakage the harness recorded.
"""
from __future__ import annotations

import json
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from cobs.cobs import decode as cobs_decode

from harness.profile import parse_profile
from harness.recording import FAULTS
from harness.runner import RunOptions, run
from icd.messages import ATT_STATUS_IMU_ONLY, FswSecond, ImuPull
from run_tables import Run, load

START = 5000
ACK_TIMEOUT_S = 1.0      # how long the harness waits for an ACK (the hang and the link loss wait it out)
BASE = f"""
[run]
name = "fault-catalogue"
duration_s = 8.0
start_met = {START}
seed = 21
"""
SPIN = """
[[motion.segments]]
duration_s = 1e9
rate_deg_s = [-0.2, 0.2, 0.2]
"""   # about gyro B's input axis, faster than EA spin: a gyro B that stops following it shows clearly
RATES_RIGHT = SPIN + """
[[criteria]]
name = "rates stay right"
metric = "rate_error_max_deg_s"
max = 0.01
"""
CORRUPT_COUNTED = """
[[criteria]]
name = "every corrupted frame counted"
metric = "frames_corrupted_missed"
max = 0
"""
ATTITUDE_HOLDS = """
[[criteria]]
name = "attitude holds through the outage"
metric = "attitude_error_max_arcsec"
max = 60.0
"""
# An FSW that speaks the protocol for three seconds, then crashes, hangs or floods the uplink.
MISBEHAVING = """
import sys, time
from icd.messages import Ack, FswSample, FswSecond, Hello, READY_SECOND, Sync
from icd.transport import open_endpoint_from_env
mode, ep, acked = sys.argv[1], open_endpoint_from_env(), 0
ep.send(Hello(b"misbehaving")); ep.send(Ack(READY_SECOND))
while acked < 3:
    for m in ep.recv(0.5):               # one read may bring several Syncs: answer the first three only
        if isinstance(m, Sync) and acked < 3:
            ep.send(FswSecond(m.second, 100, 0, 0, 0, 0, 0, 0, float("nan"), float("nan"))); ep.send(Ack(m.second))
            acked += 1
if mode == "crash":
    sys.exit(3)
if mode == "hang":
    time.sleep(600)
flood = [FswSample(0, 0, 0, 0.0, 0.0, (0.0, 0.0, 0.0)).encode()] * 1000
while True:
    ep.send_many([FswSample.CAN_ID] * len(flood), flood)
"""


@dataclass(frozen=True)
class Case:
    toml: str
    exit_code: int
    named: tuple[str, ...]                 # must appear in summary.json and report.html
    check: Callable[[dict, Run], None]     # the fault detected: summary metrics against the recording
    fsw: str = "build49"                   # "crash" / "hang" / "babble": the misbehaving FSW above


def _fault_frames(data: Run, name: str) -> int:
    return int(np.count_nonzero(data.frames("down").fault == FAULTS.index(name)))


def _dropped_pulls(data: Run) -> int:
    """IMU_PULL frames recorded as dropped (the id from the serial frame's COBS-decoded header)."""
    down = data.frames("down")
    ids = [int.from_bytes(cobs_decode(d[:-1])[:2], "little") for d, f in zip(down.data, down.fault.tolist())
           if FAULTS[f] == "drop"]
    return ids.count(ImuPull.CAN_ID)


def _check_drop(s: dict, data: Run) -> None:
    m = s["metrics"]
    dropped = _fault_frames(data, "drop")                  # serial: one frame per message
    assert dropped >= 10 and m["frames_dropped_injected"] == dropped
    assert m["frames_lost"] == dropped == data.messages(FswSecond)[-1].frames_lost
    assert m["samples_missing"] == _dropped_pulls(data) > 0     # the FSW answered every pull it got


def _check_corrupt(s: dict, data: Run) -> None:
    m = s["metrics"]
    corrupted = _fault_frames(data, "corrupt")
    assert corrupted >= 10 and m["frames_corrupted_injected"] == corrupted
    assert m["frames_corrupted"] == corrupted and m["frames_corrupted_missed"] == 0
    assert m["frames_lost"] == corrupted                   # and each one is missing from the sequence


def _check_duplicate(s: dict, data: Run) -> None:
    m = s["metrics"]
    assert m["frames_duplicated_injected"] == _fault_frames(data, "duplicate") >= 10
    answered = data.batch.samples["pull_seq"]
    assert len(answered) == len(set(answered.tolist())) == len(data.batch.pull_seq)   # each pull once
    assert m["frames_lost"] == m["frames_corrupted"] == m["samples_missing"] == 0


def _check_garbage(s: dict, data: Run) -> None:
    m = s["metrics"]
    assert m["frames_garbage_injected"] == _fault_frames(data, "garbage") >= 10
    assert m["frames_lost"] == m["frames_corrupted"] == m["samples_missing"] == 0     # every frame recovered


def _gyro_b_valid(data: Run) -> np.ndarray:
    return (data.batch.pulls["imu"]["status"] & 0x02) != 0


def _check_gyro_dead(s: dict, data: Run) -> None:
    valid = _gyro_b_valid(data)
    assert valid.any() and not valid.all()                 # flagged invalid from 2 s on
    assert s["metrics"]["rate_error_max_deg_s"] < 0.01     # Build 4.9 leaves it out: rates stay right


def _check_gyro_wrong(s: dict, data: Run) -> None:
    assert _gyro_b_valid(data).all()                       # reported valid throughout: only truth shows it
    assert s["metrics"]["rate_error_max_deg_s"] > 0.01


def _check_tracker(s: dict, data: Run) -> None:
    truth = {t.second: bool(np.any(t.trk_valid)) for t in data.batch.truths}
    without = sum(1 for valid in truth.values() if not valid)
    assert without >= 3
    assert s["metrics"]["attitude_status_seconds"].get(str(ATT_STATUS_IMU_ONLY)) == without


def _check_broken(kind: str) -> Callable[[dict, Run], None]:
    def check(s: dict, data: Run) -> None:
        assert s["broken"].startswith(kind) and kind in data.event_kinds()
        assert not s["passed"]
        assert [m.second for m in data.messages(FswSecond)][:3] == [START, START + 1, START + 2]
    return check


def _check_link_loss(s: dict, data: Run) -> None:
    _check_broken("link_dead")(s, data)
    cut = [r.down.fault for r in data.batch.records if r.truth is not None and r.second >= START + 3]
    kept = [r.down.fault for r in data.batch.records if r.truth is not None and r.second < START + 3]
    assert cut and all(len(f) and np.all(f == FAULTS.index("drop")) for f in cut)   # from 3 s on nothing crossed
    assert len(kept) == 3 and not any(f.any() for f in kept)


FAULTS_TOML = "\n[faults]\n{}\n"
CASES = {
    "frame_drop": Case(BASE + FAULTS_TOML.format("drop_probability = 0.05") + CORRUPT_COUNTED, 0,
                       ("frame_drop", "frames_dropped_injected"), _check_drop),
    "frame_corrupt": Case(BASE + FAULTS_TOML.format("corrupt_probability = 0.05") + CORRUPT_COUNTED, 0,
                          ("frame_corrupt", "frames_corrupted_injected"), _check_corrupt),
    "frame_duplicate": Case(BASE + FAULTS_TOML.format("duplicate_probability = 0.05") + CORRUPT_COUNTED, 0,
                            ("frame_duplicate", "frames_duplicated_injected"), _check_duplicate),
    "frame_garbage": Case(BASE + FAULTS_TOML.format("garbage_probability = 0.05") + CORRUPT_COUNTED, 0,
                          ("frame_garbage", "frames_garbage_injected"), _check_garbage),
    "gyro_dead": Case(BASE + '[[gyros.failures]]\ngyro = "B"\nat_s = 2.0\nmode = "dead"\n' + RATES_RIGHT, 0,
                      ("gyro_dead", "gyro B"), _check_gyro_dead),
    "gyro_stuck": Case(BASE + '[[gyros.failures]]\ngyro = "B"\nat_s = 2.0\nmode = "stuck"\n' + RATES_RIGHT, 1,
                       ("gyro_stuck", "gyro B", "rates stay right"), _check_gyro_wrong),
    "gyro_noisy": Case(BASE + '[[gyros.failures]]\ngyro = "B"\nat_s = 2.0\nmode = "noisy"\nnoise_factor = 3000.0\n'
                       + RATES_RIGHT, 1, ("gyro_noisy", "gyro B", "rates stay right"), _check_gyro_wrong),
    "tracker_invalid": Case(BASE + "[trackers.ast1]\noutages = [[2.0, 6.0]]\n" + ATTITUDE_HOLDS, 0,
                            ("tracker_invalid", "AST1", "attitude_status_seconds"), _check_tracker),
    "fsw_crash": Case(BASE, 3, ("fsw_crash",), _check_broken("fsw_crash"), fsw="crash"),
    "fsw_hang": Case(BASE, 3, ("link_dead", "ACK(5003)"), _check_broken("link_dead"), fsw="hang"),
    "fsw_babble": Case(BASE, 3, ("fsw_babbling",), _check_broken("fsw_babbling"), fsw="babble"),
    "link_loss": Case(BASE + FAULTS_TOML.format("link_loss_at_s = 3.0"), 3, ("link_loss", "link_dead"),
                      _check_link_loss),
}


@pytest.mark.parametrize("name", CASES)
def test_fault_is_detected_and_named_with_the_promised_exit(tmp_path, name):
    case = CASES[name]
    fsw = case.fsw
    if fsw in ("crash", "hang", "babble"):
        script = tmp_path / "fsw.py"
        script.write_text(MISBEHAVING)
        fsw = f"{shlex.quote(sys.executable)} {shlex.quote(str(script))} {fsw}"
    result = run(parse_profile(case.toml, f"{name}.toml"),
                 RunOptions(fsw=fsw, out_dir=tmp_path, progress=False, figures=False, ack_timeout_s=ACK_TIMEOUT_S))
    summary_text = (tmp_path / "summary.json").read_text()
    summary, report = json.loads(summary_text), (tmp_path / "report.html").read_text()
    assert result.exit_code == case.exit_code, (result.broken_detail, summary["criteria"])
    for word in case.named:
        assert word in summary_text and word in report, word
    injected = {f["fault"] for f in summary["faults"]}
    assert injected == ({name} if name in _PROFILE_FAULTS else set()), injected
    case.check(summary, load(tmp_path / "run.mcap"))


_PROFILE_FAULTS = {"frame_drop", "frame_corrupt", "frame_duplicate", "frame_garbage", "gyro_dead", "gyro_stuck",
                   "gyro_noisy", "tracker_invalid", "link_loss"}   # the rest are the FSW's own doing
