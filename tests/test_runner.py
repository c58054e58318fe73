"""End-to-end runs: real FSW processes over real links (pty, udp_multicast in a private namespace).

Truth comes from the scenario's own recorded truth and from the FSW's independent counters,
never from the runner's bookkeeping.
"""
from __future__ import annotations

import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from harness import netns
from harness.profile import parse_profile
from harness.recording import FAULTS
from harness.runner import RunOptions, run
from icd.framing import Frame, make_framing
from icd.messages import UPLINK, Ack, FswAttitude, FswAttitudeCov, FswSecond, ImuPull, Sync, TrackerMessage
from run_tables import load

ROOT = Path(__file__).resolve().parent.parent
START = 5000
PROFILE_TOML = f"""
[run]
name = "runner-test"
duration_s = 12.0
start_met = {START}
seed = 11

[imu_clock]
rate_error_ppm = -500.0   # 10x the paper's drift: a stale/skip event every ~20 s

[[criteria]]
name = "no valid IMU sample rejected"
metric = "rejected_samples"
max = 0
"""
FAULTS_TOML = PROFILE_TOML + """
[faults]
corrupt_probability = 0.04
drop_probability = 0.03
duplicate_probability = 0.03
garbage_probability = 0.03
"""
# An FSW that speaks the protocol through icd, publishes five seconds, then exits 3.
CRASHER = """
import sys
from icd.messages import Ack, FswSecond, Hello, READY_SECOND, Sync
from icd.transport import open_endpoint_from_env
ep = open_endpoint_from_env()
ep.send(Hello(b"crasher")); ep.send(Ack(READY_SECOND))
acked = 0
while True:
    for m in ep.recv(0.5):
        if isinstance(m, Sync):
            ep.send(FswSecond(m.second, 100, 0, 0, 0, 0, 0, 0, float("nan"), float("nan")))
            ep.send(Ack(m.second)); acked += 1
            if acked == 5:
                sys.exit(3)
"""
needs_unshare = pytest.mark.skipif(not netns.unshare_available(), reason="unshare -rn not permitted here")


def _run(tmp: Path, toml: str = PROFILE_TOML, **options) -> tuple:
    opts = dict(fsw="build49", out_dir=tmp, progress=False, figures=False) | options
    result = run(parse_profile(toml, "test.toml"), RunOptions(**opts))
    return result, load(tmp / "run.mcap")


def _cli(tmp: Path, *args: str, toml: str = PROFILE_TOML) -> subprocess.CompletedProcess:
    (tmp / "p.toml").write_text(toml)
    cmd = [sys.executable, "-m", "harness.cli", "run", str(tmp / "p.toml"), "--out", str(tmp / "out"),
           "--no-progress", "--no-figures", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def serial_runs(tmp_path_factory):
    """Seed 11 twice and seed 12 once, 12 s each, build49 over a pty pair."""
    return [_run(tmp_path_factory.mktemp(f"serial{i}"), seed=seed) for i, seed in enumerate((11, 11, 12))]


def test_outputs_written(serial_runs):
    result, _ = serial_runs[0]
    assert result.exit_code == 0, (result.broken_detail, result.summary.criteria)   # build49 passes
    for name in ("run.mcap", "summary.json", "junit.xml", "report.html", "fsw.stderr.log"):
        assert (result.out_dir / name).is_file(), name


def test_same_seed_gives_identical_recording(serial_runs):
    (_, a), (_, b), (_, c) = serial_runs
    da, db = a.frames("down"), b.frames("down")
    assert da.data == db.data
    for col in ("met", "imu_clock", "fault"):
        assert np.array_equal(getattr(da, col), getattr(db, col)), col
    for name in ("pull_seq", "pull_met", "pull_index", "msg_sample_met", "msg_body_angle"):
        assert np.array_equal(getattr(a.batch, name), getattr(b.batch, name)), name
    assert a.batch.samples.tobytes() == b.batch.samples.tobytes()
    assert a.messages(FswSecond) == b.messages(FswSecond)
    assert not np.array_equal(a.batch.pull_met, c.batch.pull_met)


def test_recording_matches_scenario_truth(serial_runs):
    _, data = serial_runs[0]
    b = data.batch
    assert len(b.pull_seq) == 12 * 100
    assert np.array_equal(b.pulls["pull_seq"], b.pull_seq)
    assert np.allclose(b.pulls["met"], b.pull_met, atol=1e-6)         # MET read at 1 us resolution
    # the IMU clock recorded with each pull frame, against the IMU time at which the message it
    # carried was sampled: later by (pull MET - sample MET) in IMU seconds (500 ppm of <= 20 ms)
    read = np.searchsorted(b.msg_index, b.pull_index)
    tau_sample, sample_met = b.msg_imu_clock[read], b.msg_sample_met[read]
    down = data.frames("down")
    pull_frame = np.isin(down.met, b.pull_met)
    first = np.unique(down.met[pull_frame], return_index=True)[1]
    tau_pull = down.imu_clock[pull_frame][first]
    assert np.allclose(tau_pull - tau_sample, b.pull_met - sample_met, atol=1e-5)
    assert set(range(START, START + 12)) <= {m.second for m in data.messages(Ack)}
    assert len(b.samples) == 12 * 100


def _decode_serial(frames: list[bytes]) -> tuple[list, int]:
    decoder = make_framing("serial").decoder()
    messages = [m for d in frames for m in decoder.feed(Frame(None, d))]
    return messages, decoder.corrupted


def _gaps(pull_seqs: list[int], tracker_seqs: list[int]) -> int:
    """Messages missing from the received sequences (duplicates ignored), as any receiver sees them."""
    pulls = sorted(set(pull_seqs))
    lost = pulls[-1] - pulls[0] + 1 - len(pulls)
    trk = [s for i, s in enumerate(tracker_seqs) if i == 0 or s != tracker_seqs[i - 1]]
    return lost + sum((b - a - 1) % 256 for a, b in zip(trk, trk[1:]))


def test_fsw_counts_every_injected_fault(tmp_path):
    result, data = _run(tmp_path, FAULTS_TOML)
    assert result.exit_code in (0, 1), result.broken_detail
    down = data.frames("down")
    fault = [FAULTS[k] for k in down.fault.tolist()]
    faults = {k: fault.count(k) for k in ("corrupt", "drop", "duplicate", "garbage")}
    assert all(n > 0 for n in faults.values()), faults
    delivered, corrupted = _decode_serial([d for d, f in zip(down.data, fault) if f != "drop"])
    dropped, _ = _decode_serial([d for d, f in zip(down.data, fault) if f == "drop"])
    # SYNC is never touched; every corrupted frame fails exactly one check; a drop never arrives
    assert [m.second for m in delivered if isinstance(m, Sync)] == list(range(START, START + 12))
    assert not [m for m in dropped if not isinstance(m, (ImuPull, TrackerMessage))]
    assert corrupted == faults["corrupt"]
    received = {m.pull_seq for m in delivered if isinstance(m, ImuPull)}
    assert received.isdisjoint(m.pull_seq for m in dropped if isinstance(m, ImuPull))
    # the FSW's own counters agree with what crossed the link
    last = data.messages(FswSecond)[-1]
    assert last.frames_corrupted == faults["corrupt"]
    expected_lost = _gaps([m.pull_seq for m in delivered if isinstance(m, ImuPull)],
                          [m.seq for m in delivered if isinstance(m, TrackerMessage)])
    assert expected_lost >= faults["drop"] // 2 and last.frames_lost == expected_lost


def test_fsw_crash_breaks_the_run(tmp_path):
    cmd = f"{shlex.quote(sys.executable)} -c {shlex.quote(CRASHER)}"
    result, data = _run(tmp_path, fsw=cmd, duration=30.0)
    assert result.exit_code == 3
    assert "code 3" in result.broken_detail
    crash = [e for e in data.events if e.kind == "fsw_crash"]
    assert len(crash) == 1 and crash[0].details["exit_code"] == 3
    assert [m.second for m in data.messages(Ack)][1:] == list(range(START, START + 5))   # after READY
    assert 5 <= len(data.batch.truths) <= 7 + 4            # data up to the crash (4 frames in flight)
    assert "crash" in (tmp_path / "summary.json").read_text().lower()
    assert "crash" in (tmp_path / "report.html").read_text().lower()


def test_silent_fsw_is_a_dead_link_and_is_ended(tmp_path):
    pid_file = tmp_path / "fsw.pid"
    silent = ("import os, time\nfrom icd.messages import Ack, Hello, READY_SECOND\n"
              "from icd.transport import open_endpoint_from_env\n"
              f"open({str(pid_file)!r}, 'w').write(str(os.getpid()))\n"
              "ep = open_endpoint_from_env(); ep.send(Hello(b'mute')); ep.send(Ack(READY_SECOND))\n"
              "time.sleep(600)\n")
    cmd = f"{shlex.quote(sys.executable)} -c {shlex.quote(silent)}"
    result, data = _run(tmp_path, fsw=cmd, duration=5.0, ack_timeout_s=1.0)
    assert result.exit_code == 3 and "ACK(5000)" in result.broken_detail
    assert "link_dead" in data.event_kinds()
    with pytest.raises(ProcessLookupError):        # terminated through its own pid, and reaped
        os.kill(int(pid_file.read_text()), 0)


def test_realtime_paces_to_the_wall_clock(tmp_path):
    result, data = _run(tmp_path, clock="realtime", duration=3.0)
    assert result.exit_code in (0, 1), result.broken_detail
    pacing = data.batch.pacing
    lag, latency = pacing["wall_lag"], pacing["fsw_latency"]
    lag, latency = lag[np.isfinite(lag)], latency[np.isfinite(latency)]
    # each pull on time to a millisecond typically; a shared host may stall the process for a
    # collection or a preemption (~0.1 s seen on CI), which delays the next few pulls only
    assert len(lag) == 300 and np.median(lag) < 1e-3 and np.percentile(lag, 95) < 0.02 and lag.max() < 0.25
    assert len(latency) >= 3 and np.all((latency > 0) & (latency < 1.0))
    down = data.frames("down")
    drift = (down.wall - down.wall[0]) - (down.met - down.met[0])
    # no drift: the frames keep to their MET on the wall clock, typically and still at the end
    # (virtual-time pacing would be seconds ahead); a host stall delays a few frames only
    last_second = down.met > down.met.max() - 1.0
    assert np.median(np.abs(drift)) < 0.01 and np.abs(np.median(drift[last_second])) < 0.03
    assert np.abs(drift).max() < 0.25


def _realtime_hil(tmp: Path, *args: str, wait_s: float = 20.0, **popen) -> subprocess.Popen:
    """`hil run` of PROFILE_TOML, 60 s in real time, into tmp; returned once its FSW has started."""
    (tmp / "p.toml").write_text(PROFILE_TOML)
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "run", str(tmp / "p.toml"), *args, "--clock",
                             "realtime", "--duration", "60", "--out", str(tmp), "--no-progress", "--no-figures"],
                            cwd=ROOT, **popen)
    deadline = time.monotonic() + wait_s
    while not (tmp / "fsw.stderr.log").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    return proc


def test_sigterm_closes_the_recording(tmp_path):
    proc = _realtime_hil(tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(3.0)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 3, out + err
    assert "interrupted" in out
    data = load(tmp_path / "run.mcap")
    assert data.complete
    assert "interrupted" in data.event_kinds()
    assert 1 <= len(data.batch.truths) <= 6


def test_repeated_signals_still_give_the_reports(tmp_path):
    """SIGINT, then SIGTERM and SIGINT again while the harness closes the run and scores it: one
    orderly exit 3 with every report, no traceback."""
    proc = _realtime_hil(tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.0)
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT, signal.SIGINT):
            proc.send_signal(sig)
            time.sleep(0.25)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 3, out + err
    assert "Traceback" not in err and "interrupted" in out
    assert all((tmp_path / name).exists() for name in ("summary.json", "junit.xml", "report.html"))


def _check_can_run(done: subprocess.CompletedProcess, out: Path, fd: bool, seconds: int = 10) -> None:
    assert done.returncode in (0, 1), done.stdout + done.stderr
    data = load(out / "run.mcap")
    up, down = data.frames("up"), data.frames("down")
    assert set(up.can_id.tolist()) <= {cls.CAN_ID for cls in UPLINK}
    lengths = np.array([len(d) for d in up.data + down.data])
    assert np.all(lengths == 8) if not fd else (np.all(lengths <= 64) and np.any(lengths > 8))
    fsw_seconds = data.messages(FswSecond)
    assert len(fsw_seconds) == seconds and fsw_seconds[-1].frames_lost == 0 and fsw_seconds[-1].frames_corrupted == 0
    assert len(data.batch.samples) == seconds * 100


@pytest.fixture(scope="module")
def canfd_run(tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    """The profile's 12 s, seed 11, build49 over CAN FD (udp_multicast), read by two tests."""
    if not netns.unshare_available():
        pytest.skip("unshare -rn not permitted here")
    tmp = tmp_path_factory.mktemp("canfd")
    return _cli(tmp, "--link", "can", "--fsw", "build49", "--seed", "11"), tmp / "out"


@needs_unshare
@pytest.mark.parametrize("fd", [True, False], ids=["canfd", "classic"])
def test_can_over_udp_multicast_in_private_namespace(request, tmp_path, fd):
    if fd:                                  # the 12 s CAN FD run the serial-vs-CAN test reads too
        done, out = request.getfixturevalue("canfd_run")
        _check_can_run(done, out, True, seconds=12)
    else:
        _check_can_run(_cli(tmp_path, "--link", "can", "--duration", "10", "--classic-can"), tmp_path / "out", False)


def _has_vcan() -> bool:
    return any(name == "vcan0" for _, name in socket.if_nameindex())


@pytest.mark.vcan
@pytest.mark.skipif(not _has_vcan(), reason="no SocketCAN vcan0 interface")
def test_can_over_vcan(tmp_path):
    done = _cli(tmp_path, "--link", "can", "--can-interface", "socketcan", "--can-channel", "vcan0",
                "--duration", "10")
    _check_can_run(done, tmp_path / "out", True)


def _relay() -> tuple[int, callable]:
    """A loopback TCP relay joining its first two clients: a null-modem cable for socket:// URLs."""
    import threading
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(30)

    def pipe(a: socket.socket, b: socket.socket) -> None:
        while data := a.recv(65536):
            b.sendall(data)
        b.shutdown(socket.SHUT_WR)

    def serve() -> None:
        first, second = server.accept()[0], server.accept()[0]
        for a, b in ((first, second), (second, first)):
            threading.Thread(target=pipe, args=(a, b), daemon=True).start()

    threading.Thread(target=serve, daemon=True).start()
    return server.getsockname()[1], server.close


def test_serial_url_over_a_socket_pair(tmp_path):
    port, close = _relay()
    try:
        url = f"socket://127.0.0.1:{port}"
        result, data = _run(tmp_path, serial_url=url, fsw_serial_url=url, duration=5.0)
    finally:
        close()
    assert result.exit_code == 0, result.broken_detail
    assert len(data.batch.samples) == 500
    assert data.messages(FswSecond)[-1].frames_corrupted == 0


@needs_unshare
def test_serial_and_can_give_identical_fsw_outputs(canfd_run, serial_runs):
    """The FSW sees the same messages in the same order on every link (pipelined or not): its
    outputs, samples and attitude included, are identical."""
    _, serial = serial_runs[0]
    done, out = canfd_run
    assert done.returncode in (0, 1), done.stdout + done.stderr
    can = load(out / "run.mcap")
    assert can.batch.samples.tobytes() == serial.batch.samples.tobytes()
    for cls in (FswSecond, FswAttitude, FswAttitudeCov):
        assert [m.encode() for m in can.messages(cls)] == [m.encode() for m in serial.messages(cls)], cls.NAME


def _processes_naming(text: str) -> list[int]:
    """Pids whose command line holds text (ours: the run's own output folder)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                if text in (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    found.append(int(entry.name))
            except OSError:
                pass
    return found


def _descendants(pid: int) -> list[int]:
    try:
        children = [int(c) for t in Path(f"/proc/{pid}/task").iterdir()
                    for c in (t / "children").read_text().split()]
    except OSError:
        return []
    return children + [d for c in children for d in _descendants(c)]


@needs_unshare
def test_sigkill_of_hil_outside_the_namespace_ends_the_run_inside(tmp_path):
    """The harness re-executed in the private namespace, and its FSW, stop when the `hil` the user
    started is SIGKILLed; the recording is finished and the run says it was interrupted."""
    outer = _realtime_hil(tmp_path, "--link", "can", wait_s=30.0, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(2.0)
    inside = [p for p in _processes_naming(str(tmp_path)) if p != outer.pid]
    left = inside + [d for p in inside for d in _descendants(p)]
    assert inside and len(left) >= 2                     # the harness inside and its FSW
    outer.kill()
    outer.wait()
    deadline = time.monotonic() + 20
    while any(Path(f"/proc/{p}").exists() for p in left) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [p for p in left if Path(f"/proc/{p}").exists()]
    data = load(tmp_path / "run.mcap")
    assert data.complete and "interrupted" in data.event_kinds()
    assert "interrupted" in json.loads((tmp_path / "summary.json").read_text())["broken"]


@needs_unshare
@pytest.mark.parametrize("name, fd", [("tap.blf", True), ("tap.asc", False)])
def test_tap_writes_every_bus_frame_through_python_can(tmp_path, name, fd):
    """The live tap, read back with python-can's readers: each direction's frames are the recorded ones."""
    import can
    (tmp_path / "p.toml").write_text(PROFILE_TOML)
    args = ["--link", "can", "--duration", "5", "--tap", str(tmp_path / name)] + ([] if fd else ["--classic-can"])
    done = subprocess.run([sys.executable, "-m", "harness.cli", "run", str(tmp_path / "p.toml"), *args,
                           "--out", str(tmp_path / "o"), "--no-progress", "--no-figures"], cwd=ROOT, capture_output=True,
                          text=True)
    assert done.returncode in (0, 1), done.stdout + done.stderr
    tapped = list(can.LogReader(str(tmp_path / name)))
    data = load(tmp_path / "o" / "run.mcap")
    for direction, is_rx in (("down", False), ("up", True)):
        frames = data.frames(direction)
        recorded = sorted(zip(frames.can_id.tolist(), frames.data))
        seen = sorted((m.arbitration_id, bytes(m.data)) for m in tapped if m.is_rx == is_rx)
        assert recorded and seen == recorded
    assert {m.is_fd for m in tapped} == {fd}


def test_tap_needs_a_can_link(tmp_path):
    from harness.options import OptionsError
    with pytest.raises(OptionsError, match="RunOptions.tap: taps a CAN bus"):
        RunOptions(tap=tmp_path / "x.blf")
