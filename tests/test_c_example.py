"""The C example FSW (examples/c_fsw) against icd's own Endpoint over a pty pair."""
from __future__ import annotations

import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from harness.options import RunOptions
from harness.profile import load_profile
from harness.runner import run
from icd.framing import Frame, make_framing
from icd.messages import (MODE_EA, READY_SECOND, SAMPLE_NEW, SAMPLE_SKIPPED, SAMPLE_STALE, SAMPLE_TAG_VALID, Ack,
                          Cycle, FswSample, FswSecond, GroundCommand, Hello, ImuMessage, ImuPull, Stop,
                          SunSensorMessage, Sync, TrackerMessage, WheelCommand, WheelTach)
from icd.transport import Endpoint, SerialTransport, open_pty_pair
from run_tables import load

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "c_fsw"
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="gcc/make not installed")
NEW, STALE, SKIP, TAG = SAMPLE_NEW, SAMPLE_STALE, SAMPLE_SKIPPED, SAMPLE_TAG_VALID


@pytest.fixture(scope="module")
def binary(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("c_fsw")
    subprocess.run(["make", "-s", "-C", str(EXAMPLE), f"O={out}", "CC=gcc"], check=True)
    return out / "minimal_fsw"


@pytest.fixture
def link(binary):
    master, slave = open_pty_pair()
    harness = Endpoint(SerialTransport(master), make_framing("serial"))
    proc = subprocess.Popen([str(binary)], env={**os.environ, "HIL_LINK": "serial", "HIL_SERIAL_URL": slave})
    yield harness, proc
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    harness.close()


def recv_until(harness: Endpoint, last, timeout: float = 5.0) -> list:
    got: list = []
    for _ in range(int(timeout / 0.05)):
        got += harness.recv(0.05)
        if got and got[-1] == last:
            return got
    raise AssertionError(f"no {last} in {got}")


def pull(seq: int, met: float, tag: int) -> ImuPull:
    imu = ImuMessage(seq % 256, 0xFF, 0x02, tag, (0, 0, 0, 0), (0, 0, 0, 0))
    return ImuPull(seq, met, imu.encode())


def test_protocol(link):
    harness, proc = link
    hello, ready = recv_until(harness, Ack(READY_SECOND))
    assert isinstance(hello, Hello) and hello.name.startswith(b"minimal_fsw.c")

    # second 10: a new tag, a repeat (stale), one message missed, and the 16-bit wrap
    tags = [63_000, 65_500, 65_500, 2_464, 7_464]          # 2464 = 65500 + 2500 - 65536
    for k, tag in enumerate(tags):
        harness.send(pull(k, 10.01 * (k + 1), tag))
    harness.send(TrackerMessage(1, 1, 10.0, (0, 0, 0, 1 << 30), (1, 1, 1)))   # ignored by this FSW
    harness.send(Sync(10))
    got = recv_until(harness, Ack(10))
    samples, second = got[:-2], got[-2]
    assert [(s.pull_seq, s.flags, s.n_skipped) for s in samples] == [
        (0, NEW | TAG, 0), (1, NEW | TAG, 0), (2, STALE | TAG, 0), (3, NEW | TAG, 0), (4, NEW | SKIP | TAG, 1)]
    assert [s.time_tag for s in samples] == [10.01 * (k + 1) for k in range(5)]   # pull MET (Build 4.7)
    assert all(isinstance(s, FswSample) and s.rate == (0.0, 0.0, 0.0) for s in samples)
    assert isinstance(second, FswSecond)
    # 1 (first) + 1 + 0 (stale) + 1 + 2 (one missed) messages
    assert (second.second, second.messages, second.stale, second.skipped) == (10, 5, 1, 1)
    assert (second.frames_corrupted, second.frames_lost) == (0, 0)
    assert math.isnan(second.drift_ppm) and math.isnan(second.drift_period)

    # second 11: pull 6 never arrives, a corrupted frame, garbage ahead of a good frame
    harness.send(pull(5, 11.01, 9_964))
    bad = bytearray(make_framing("serial").encode(pull(6, 11.02, 12_464))[0].data)
    bad[5] ^= 0x10 if bad[5] != 0x10 else 0x20
    harness.send_frames([Frame(None, bytes(bad))])
    harness.send_frames([Frame(None, b"\x42\x17\xfe")])
    harness.send(pull(7, 11.03, 14_964))
    harness.send(Sync(11))
    got = recv_until(harness, Ack(11))
    assert [(s.pull_seq, s.flags, s.n_skipped) for s in got[:-2]] == [(5, NEW | TAG, 0), (7, NEW | SKIP | TAG, 1)]
    second = got[-2]
    assert (second.messages, second.stale, second.skipped, second.frames_corrupted, second.frames_lost) == (
        3, 1, 2, 1, 1)

    harness.send(Stop(12))
    assert recv_until(harness, Ack(12)) == [Ack(12)]
    assert proc.wait(5) == 0
    assert harness.corrupted == 0


def test_closed_loop_contract_one_wheel_command_per_cycle(link):
    """docs/ICD.md section 6: each CYCLE(n, j) answered by WHEEL_CMD(n, j) (this example: zero
    torque); the cycle's Sun sensor, tachometer and ground command frames are known messages."""
    harness, proc = link
    recv_until(harness, Ack(READY_SECOND))
    for j in range(3):
        harness.send(pull(2 * j, 20.0 + 0.02 * j + 0.01, 2_500 * (2 * j)))
        harness.send(pull(2 * j + 1, 20.0 + 0.02 * j + 0.02, 2_500 * (2 * j + 1)))
        if j == 1:
            harness.send(GroundCommand(0, 1, 20.03, (0.0, 0.0, 0.0)))
        harness.send(SunSensorMessage(j, 1, 100, -200))
        harness.send(WheelTach(j, (1, 2, 3, 4), (0.0, 0.0, 0.0, 0.0)))
        harness.send(Cycle(20, j))
        assert recv_until(harness, WheelCommand(20, j, MODE_EA, (0.0, 0.0, 0.0, 0.0)))[-1].cycle == j
    harness.send(Sync(20))
    second = recv_until(harness, Ack(20))[-2]
    assert (second.messages, second.frames_corrupted, second.frames_lost) == (6, 0, 0)
    harness.send(Stop(21))
    assert recv_until(harness, Ack(21)) == [Ack(21)]
    assert proc.wait(5) == 0


def test_hil_runs_a_closed_loop_profile_with_the_c_fsw(binary, tmp_path):
    """End to end through `hil run`: every cycle answered in lockstep, and the dynamics applied
    exactly the torques the C FSW sent (none) in every cycle (truth)."""
    profile = tmp_path / "coast.toml"
    profile.write_text('''[run]
name = "coast"
duration_s = 12.0
[scoring]
warmup_s = 2.0
[imu_clock]
rate_error_ppm = -50.0
[[motion.segments]]
duration_s = 1.0e9
rate_deg_s = [0.0, 0.028571428571428571, 0.0]
[closed_loop]
ea_spin_deg_s = 0.028571428571428571
''')
    result = run(load_profile(profile), RunOptions(fsw=str(binary), out_dir=tmp_path / "out", progress=False,
                                                   figures=False))
    assert not result.broken, result.broken_detail
    m = result.summary.metrics
    assert (m["control_cycles"], m["wheel_commands_missing"], m["frames_corrupted"]) == (10 * 50, 0, 0)
    recording = load(result.outputs["mcap"])
    commands = np.concatenate([r.wheel_cmds for r in recording.batch.records if len(r.wheel_cmds)])
    applied = np.concatenate([t.control for t in recording.batch.truths])["wheel_torque"]
    assert len(commands) == len(applied) == 12 * 50
    assert not np.any(commands["torque"]) and not np.any(applied)
