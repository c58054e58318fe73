"""The FSW process over a real pty: `python -m fsw_under_test.build49` as a subprocess, the
harness side driven by hand through icd.transport (Hello, READY, pulls, Sync, Stop)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from icd.framing import Frame, make_framing
from icd.messages import (READY_SECOND, TRACKER_CAN_IDS, Ack, FswAttitude, FswAttitudeCov, FswSample, FswSecond,
                          Hello, ImuMessage,
                          ImuPull, Stop, Sync, TrackerMessage)
from icd.transport import Endpoint, SerialTransport, open_pty_pair

ROOT = Path(__file__).resolve().parents[1]


def imu_pull(seq: int, met: float, corrupt_imu: bool = False) -> ImuPull:
    imu = ImuMessage(seq=seq % 256, status=0xFF, mode=0x02, time_tag=(2500 * seq) % 65536,
                     gyro=((100 * seq) % 65536, 0, 0, 0), accel=(0, 0, 0, 0)).encode()
    if corrupt_imu:                   # the embedded S-SIRU CRC fails; the pull's own CRC is fine
        imu = imu[:8] + bytes([imu[8] ^ 0x04]) + imu[9:]
    return ImuPull(seq, met, imu)


def corrupted_frame(endpoint: Endpoint, msg) -> list[Frame]:
    """The serial frame of msg with one bit flipped (never into a 0x00 delimiter)."""
    data = bytearray(endpoint.framing.encode(msg)[0].data)
    data[12] ^= 0x80 if data[12] != 0x80 else 0x40
    return [Frame(None, bytes(data))]


def recv_until(endpoint: Endpoint, done, timeout: float = 10.0) -> list:
    got: list = []
    for _ in range(int(timeout / 0.05)):
        got += endpoint.recv(0.05)
        if done(got):
            return got
    raise AssertionError(f"timed out with {len(got)} messages: {got[-3:]}")


@pytest.fixture
def fsw_link():
    master, slave = open_pty_pair()
    harness = Endpoint(SerialTransport(master), make_framing("serial"))
    env = {**os.environ, "HIL_LINK": "serial", "HIL_SERIAL_URL": slave, "PYTHONPATH": str(ROOT),
           "HIL_FSW_PARAMS": json.dumps({"link_silence_s": 2.0})}
    proc = subprocess.Popen([sys.executable, "-m", "fsw_under_test.build49"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    yield harness, proc
    if proc.poll() is None:
        proc.kill()
    proc.wait(5)
    harness.close()


def second_of_pulls(harness: Endpoint, second: int, seqs: range, **faults) -> None:
    """Send the pulls; faults: duplicate=[seq], corrupt_imu=[seq], corrupt_frame=[seq]."""
    for seq in seqs:
        pull = imu_pull(seq, second + 0.01 * (seq % 100 + 1), corrupt_imu=seq in faults.get("corrupt_imu", ()))
        if seq in faults.get("corrupt_frame", ()):
            harness.send_frames(corrupted_frame(harness, pull))
            continue
        harness.send(pull)
        if seq in faults.get("duplicate", ()):
            harness.send(pull)


def sync(harness: Endpoint, second: int) -> tuple[list[FswSample], FswSecond]:
    harness.send(Sync(second))
    got = recv_until(harness, lambda g: bool(g) and g[-1] == Ack(second))
    samples = [m for m in got if isinstance(m, FswSample)]
    seconds = [m for m in got if isinstance(m, FswSecond)]
    assert len(seconds) == 1 and seconds[0].second == second and got[-4] is seconds[0]
    assert [type(m) for m in got[-3:-1]] == [FswAttitude, FswAttitudeCov]   # the 1 Hz attitude task's
    return samples, seconds[0]


def test_protocol_duplicates_corruption_losses_and_stop(fsw_link):
    harness, proc = fsw_link
    hello = recv_until(harness, lambda g: len(g) >= 2)
    assert isinstance(hello[0], Hello) and hello[0].name.rstrip(b"\0") == b"build4.9"
    assert hello[1] == Ack(READY_SECOND)

    # second 100: clean, with two pulls duplicated and tracker traffic on both CAN ids
    second_of_pulls(harness, 100, range(0, 100), duplicate=[10, 55])
    for seq in (0, 1):
        harness.send(TrackerMessage(seq, 1, 100.5, (0, 0, 0, 1 << 30), (1, 1, 1)), TRACKER_CAN_IDS["ast1"])
    for seq in (5, 7):                       # AST2 seq 6 lost
        harness.send(TrackerMessage(seq, 1, 100.5, (0, 0, 0, 1 << 30), (1, 1, 1)), TRACKER_CAN_IDS["ast2"])
    samples, report = sync(harness, 100)
    assert [s.pull_seq for s in samples] == list(range(100))
    assert np.all(np.diff([s.time_tag for s in samples]) > 0)
    assert report.messages == 100 and report.stale == 0 and report.skipped == 0
    assert report.frames_corrupted == 0 and report.frames_lost == 1

    # second 101: one pull with a bad embedded IMU CRC, one frame corrupted on the line
    second_of_pulls(harness, 101, range(100, 200), corrupt_imu=[120], corrupt_frame=[150])
    samples, report = sync(harness, 101)
    assert [s.pull_seq for s in samples] == [q for q in range(100, 200) if q not in (120, 150)]
    assert report.frames_corrupted == 2          # the line frame + the embedded message
    assert report.frames_lost == 2               # AST2's gap + the pull lost to corruption
    # the pulls after the two holes read messages two apart, over two windows: not bus skips
    assert report.skipped == 0 and report.messages == 100

    harness.send(Stop(101))
    assert recv_until(harness, lambda g: bool(g)) == [Ack(101)]
    assert proc.wait(10) == 0


def test_silent_link_exits_non_zero(fsw_link):
    harness, proc = fsw_link
    recv_until(harness, lambda g: len(g) >= 2)
    assert proc.wait(15) != 0
    assert b"silent" in proc.stderr.read()
