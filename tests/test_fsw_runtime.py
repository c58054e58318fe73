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


def test_pipelined_seconds_in_one_write_are_answered_in_order(fsw_link):
    """The harness may run a few seconds ahead: three seconds' pulls and SYNCs in one write."""
    harness, proc = fsw_link
    recv_until(harness, lambda g: len(g) >= 2)
    messages = [imu_pull(seq, 200 + s + 0.01 * (seq % 100 + 1)) for s in range(3)
                for seq in range(100 * s, 100 * s + 100)]
    messages = [m for s in range(3) for m in messages[100 * s:100 * s + 100] + [Sync(200 + s)]]
    harness.send_many([m.CAN_ID for m in messages], [m.encode() for m in messages])
    got = recv_until(harness, lambda g: Ack(202) in g)
    acks = [m.second for m in got if isinstance(m, Ack)]
    seconds = [m for m in got if isinstance(m, FswSecond)]
    assert acks == [200, 201, 202] and [m.second for m in seconds] == [200, 201, 202]
    samples = [m.pull_seq for m in got if isinstance(m, FswSample)]
    assert samples == list(range(300))
    first_ack = got.index(Ack(200))
    assert all(m.pull_seq < 100 for m in got[:first_ack] if isinstance(m, FswSample))
    harness.send(Stop(202))
    assert recv_until(harness, lambda g: bool(g)) == [Ack(202)]
    assert proc.wait(10) == 0


class RecordingEndpoint:
    """An in-process link end: what the runtime sends, one list per send_many call."""
    corrupted = 0

    def __init__(self) -> None:
        self.sends: list[list[tuple[int, bytes]]] = []

    def send_many(self, can_ids, messages) -> None:
        self.sends.append(list(zip(can_ids, messages)))


def test_runtime_one_send_per_delivery_whatever_the_split():
    """Seconds split over deliveries, two seconds completed by one: the uplink of every second a
    delivery completes (samples, FSW_SECOND, FSW_ATTITUDE, FSW_ATT_COV, ACK each) goes out in one
    send, second after second."""
    from fsw_under_test.build49 import Build49
    from fsw_under_test.runtime import Runtime
    endpoint = RecordingEndpoint()
    runtime = Runtime(Build49(), endpoint)
    stream = [(m.CAN_ID, m.encode()) for s in range(3) for m in
              [imu_pull(seq, 300 + s + 0.01 * (seq % 100 + 1)) for seq in range(100 * s, 100 * s + 100)] + [Sync(300 + s)]]
    assert not runtime.handle_many(stream[:50])
    assert endpoint.sends == []
    assert not runtime.handle_many(stream[50:250])                 # the rest of 300, all of 301, 302 begins
    assert not runtime.handle_many(stream[250:])                   # the rest of 302
    assert runtime.handle_many([(Stop.CAN_ID, Stop(302).encode())])
    assert [len(sent) for sent in endpoint.sends] == [208, 104, 1]   # 300 and 301; 302; the Stop's Ack
    per_second = [endpoint.sends[0][:104], endpoint.sends[0][104:], endpoint.sends[1]]
    for second, sent in zip((300, 301, 302), per_second):
        ids = [can_id for can_id, _ in sent]
        assert ids == [FswSample.CAN_ID] * 100 + [FswSecond.CAN_ID, FswAttitude.CAN_ID, FswAttitudeCov.CAN_ID, Ack.CAN_ID]
        assert Ack.decode(sent[-1][1]) == Ack(second) and FswSecond.decode(sent[-4][1]).second == second
        assert [FswSample.decode(m).pull_seq for _, m in sent[:100]] == list(range(100 * (second - 300), 100 * (second - 299)))
    assert endpoint.sends[2] == [(Ack.CAN_ID, Ack(302).encode())]


def test_runtime_batches_are_the_message_by_message_runtime():
    """Deliveries cut anywhere, trackers on both ids, duplicates, a Stop mid-delivery: the uplink,
    concatenated, is what one delivery per message gives (that is, the order of the old runtime)."""
    from fsw_under_test.build49 import Build49
    from fsw_under_test.runtime import Runtime
    stream = []
    for s in range(4):
        for seq in range(100 * s, 100 * s + 100):
            stream.append(imu_pull(seq, 400 + s + 0.01 * (seq % 100 + 1)))
            if seq % 10 == 3:
                name = "ast1" if seq % 20 == 3 else "ast2"
                stream.append((TrackerMessage(seq // 10 % 256, 1, 400.5 + s, (0, 0, 0, 1 << 30), (1, 1, 1)),
                               TRACKER_CAN_IDS[name]))
            if seq in (150, 151):
                stream.append(stream[-1])
        stream.append(Sync(400 + s))
    stream += [Stop(403), Sync(404)]                 # nothing after Stop is handled
    pairs = [(m[1], m[0].encode()) if isinstance(m, tuple) else (m.CAN_ID, m.encode()) for m in stream]
    uplinks = []
    for cuts in ([1] * len(pairs), [37, 250, 3, 500], [len(pairs)]):
        endpoint, at, done = RecordingEndpoint(), 0, False
        runtime = Runtime(Build49(), endpoint)
        for size in cuts:
            done = runtime.handle_many(pairs[at:at + size]) or done
            at += size
            if done:
                break
        assert done
        uplinks.append([item for sent in endpoint.sends for item in sent])
    assert uplinks[0] == uplinks[1] == uplinks[2]
    assert [Ack.decode(m).second for i, m in uplinks[0] if i == Ack.CAN_ID] == [400, 401, 402, 403, 403]
