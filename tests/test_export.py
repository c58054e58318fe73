"""hil export: short real runs (serial over a pty; CAN FD and classic CAN over udp_multicast in the
bench's private namespace) exported to every format and read back with python-can's own readers.

Truth is the recording's raw frame tables read with the recording reader; serial frames are
decoded here with the cobs package and binascii, not with the exporter's code.
"""
from __future__ import annotations

import subprocess
import sys
import tracemalloc
from binascii import crc_hqx
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
import pytest
from cobs.cobs import DecodeError, decode as cobs_decode

from harness import netns
from harness.cli import main
from harness.export import _Part, _TimeOrder, export_run
from icd.errors import HilError
from harness.profile import parse_profile
from harness.recording import Frames, RunReader, RunRecorder, writer
from harness.options import RunOptions
from harness.runner import run
from icd_strategies import can_wire
from run_pool import RunPool, cores

ROOT = Path(__file__).resolve().parent.parent
LAUNCH = 1_091_513_756.0                 # 2004-08-03 06:15:56 UTC, written out independently
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
SIZES = {0x100: 38, 0x110: 34, 0x111: 34, 0x7F0: 6, 0x7F3: 6, 0x7F1: 6, 0x7F2: 26, 0x200: 32, 0x210: 36,
         0x220: 58, 0x221: 58}          # docs/ICD.md section 3
PROFILE = """
[run]
name = "export-test"
duration_s = 3.0
start_met = 7000
seed = 5

[imu_clock]
rate_error_ppm = -500.0

[faults]
corrupt_probability = 0.05
drop_probability = 0.05
duplicate_probability = 0.05
garbage_probability = 0.05
"""
FORMATS = {"blf": (can.BLFReader, {}), "asc": (can.ASCReader, {"relative_timestamp": False}),
           "csv": (can.CSVReader, {}), "candump": (can.CanutilsLogReader, {})}
needs_unshare = pytest.mark.skipif(not netns.unshare_available(), reason="unshare -rn not permitted here")


@dataclass
class Expected:
    """The frames a log must hold, in time order (downlink first at equal times)."""
    t: np.ndarray
    rx: np.ndarray
    can_id: list[int]
    data: list[bytes]
    error: np.ndarray
    fd: bool


def _serial_message(frame: bytes) -> tuple[int, bytes] | None:
    """(id, message) of a whole COBS frame whose link and message CRCs check, else None."""
    if not frame.endswith(b"\0") or frame.count(0) != 1:
        return None
    try:
        raw = cobs_decode(frame[:-1])
    except DecodeError:
        return None
    if len(raw) < 6 or crc_hqx(raw[:-2], 0xFFFF) != int.from_bytes(raw[-2:], "little"):
        return None
    can_id, message = int.from_bytes(raw[:2], "little"), raw[2:-2]
    if SIZES.get(can_id) != len(message) or crc_hqx(message[:-2], 0xFFFF) != int.from_bytes(message[-2:], "little"):
        return None
    return can_id, message


def _expected(mcap: Path, kind: str) -> Expected:
    t, rx, ids, data, error = [], [], [], [], []
    for record in RunReader(mcap).records():
        for frames, is_rx in ((record.down, False), (record.up, True)):
            for k in range(len(frames)):
                if frames.fault[k] == 2:          # dropped: recorded, never on the bus
                    continue
                t.append(LAUNCH + frames.met[k])
                rx.append(is_rx)
                if kind == "serial":
                    found = _serial_message(frames.data[k])
                    error.append(found is None)
                    can_id, message = found or (0, b"")
                    pad = next(n for n in FD_LENGTHS if n >= len(message)) - len(message)
                    ids.append(can_id)
                    # the canfd framing's frame of it: the id check in the CRC field (docs/ICD.md 4.2)
                    data.append(can_wire(can_id, message) + bytes(pad) if found else b"")
                else:
                    error.append(False)
                    ids.append(int(frames.can_id[k]))
                    data.append(frames.data[k])
    order = np.argsort(np.array(t), kind="stable")
    return Expected(np.array(t)[order], np.array(rx)[order], [ids[i] for i in order], [data[i] for i in order],
                    np.array(error)[order], kind != "can")


def _serial_run(out: Path) -> Path:
    result = run(parse_profile(PROFILE, "export.toml"),
                 RunOptions(fsw="build49", out_dir=out, progress=False, figures=False))
    assert result.exit_code == 0, result.broken_detail
    return out / "run.mcap"


def _can_run(tmp: Path, fd: bool) -> Path:
    (tmp / "p.toml").write_text(PROFILE)
    cmd = [sys.executable, "-m", "harness.cli", "run", str(tmp / "p.toml"), "--out", str(tmp / "out"), "--link", "can",
           "--no-progress", "--no-figures"] + ([] if fd else ["--classic-can"])
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    return tmp / "out" / "run.mcap"


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """The serial run in this process while the CAN runs go on beside it (tests/run_pool.py)."""
    pool = RunPool(max(1, cores() - 1))
    if netns.unshare_available():
        pool.submit("canfd", _can_run, tmp_path_factory.mktemp("canfd"), True)
        pool.submit("can", _can_run, tmp_path_factory.mktemp("can"), False)
    try:
        out = {"serial": _serial_run(tmp_path_factory.mktemp("serial"))}
        out.update({name: pool.get(name) for name in pool.futures})
    finally:
        pool.close()
    return out


def _read_back(runs, kind: str, fmt: str, tmp: Path) -> tuple[list[can.Message], Expected]:
    if kind not in runs:
        pytest.skip("unshare -rn not permitted here: no CAN run")
    out = tmp / f"bus.{fmt}"
    assert main(["export", str(runs[kind]), "--format", fmt, "--out", str(out)]) == 0
    reader, kwargs = FORMATS[fmt]
    return list(reader(str(out), **kwargs)), _expected(runs[kind], kind)


@pytest.mark.parametrize("kind", ["serial", pytest.param("canfd", marks=needs_unshare),
                                  pytest.param("can", marks=needs_unshare)])
@pytest.mark.parametrize("fmt", ["blf", "asc", "candump"])
def test_every_frame_reads_back_with_id_data_direction_flags_and_time(runs, kind, fmt, tmp_path):
    got, want = _read_back(runs, kind, fmt, tmp_path)
    assert len(got) == len(want.t) > 300
    assert want.error.any() == (kind == "serial")             # the run's injected faults are in the log
    for k, m in enumerate(got):
        assert abs(m.timestamp - want.t[k]) <= 1e-6, (k, m.timestamp, want.t[k])
        assert m.is_error_frame == want.error[k], k
        if want.error[k]:       # error frames: no direction in any format, no channel in candump's reader
            continue
        assert m.channel == ("can0" if fmt == "candump" else 0), k
        assert (m.arbitration_id, bytes(m.data), m.is_rx, m.is_fd, m.bitrate_switch, m.is_extended_id) == \
            (want.can_id[k], want.data[k], want.rx[k], want.fd, want.fd, False), k
    stamps = np.array([m.timestamp for m in got])
    assert np.all(np.diff(stamps) >= 0)


@pytest.mark.parametrize("kind", ["serial", pytest.param("canfd", marks=needs_unshare),
                                  pytest.param("can", marks=needs_unshare)])
def test_csv_keeps_id_data_and_exact_time(runs, kind, tmp_path):
    """python-can's CSV format has no direction or CAN FD columns: only these survive."""
    got, want = _read_back(runs, kind, "csv", tmp_path)
    assert len(got) == len(want.t)
    assert [m.timestamp for m in got] == want.t.tolist()      # repr() of the float: exact
    assert [m.is_error_frame for m in got] == want.error.tolist()
    ok = ~want.error
    assert [m.arbitration_id for m, g in zip(got, ok) if g] == [i for i, g in zip(want.can_id, ok) if g]
    assert [bytes(m.data) for m, g in zip(got, ok) if g] == [d for d, g in zip(want.data, ok) if g]


def test_both_directions_and_dropped_frames(runs, tmp_path, capsys):
    """The serial run's log against counts taken from the raw tables: every uplink frame, the downlink
    frames minus the dropped ones, which never crossed."""
    reader = RunReader(runs["serial"])
    records = list(reader.records())
    down = Frames.concat([r.down for r in records])
    up = Frames.concat([r.up for r in records])
    dropped = int((down.fault == 2).sum())
    assert dropped > 0
    out = tmp_path / "bus.blf"
    assert main(["export", str(runs["serial"]), "--format", "blf", "--out", str(out)]) == 0
    got = list(can.BLFReader(str(out)))
    assert len(got) == len(up) + len(down) - dropped
    assert sum(m.is_rx for m in got if not m.is_error_frame) == \
        sum(_serial_message(f) is not None for f in up.data)        # error frames carry no direction
    said = capsys.readouterr().out
    assert f"{len(down) - dropped} downlink" in said and f"{dropped} dropped" in said


def test_bad_input_exits_2_naming_the_file(tmp_path, capsys, runs):
    missing = tmp_path / "nothing.mcap"
    assert main(["export", str(missing), "--format", "blf", "--out", str(tmp_path / "x.blf")]) == 2
    assert str(missing) in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap at all")
    assert main(["export", str(junk), "--format", "asc", "--out", str(tmp_path / "x.asc")]) == 2
    assert str(junk) in capsys.readouterr().err
    assert not (tmp_path / "x.asc").exists()
    assert main(["export", str(runs["serial"]), "--format", "blf", "--out", str(runs["serial"])]) == 2
    assert "overwrite" in capsys.readouterr().err
    assert RunReader(runs["serial"]).read_metadata()["link"] == "serial"      # untouched
    with pytest.raises(SystemExit) as stop:
        main(["export", str(runs["serial"]), "--format", "trc", "--out", str(tmp_path / "x.trc")])
    assert stop.value.code == 2
    with pytest.raises(HilError, match="junk.mcap"):                 # the API's one root exception
        export_run(junk, tmp_path / "y.blf", "blf")


def _part(met: list[float], rx: bool) -> _Part:
    n = len(met)
    return _Part(np.array(met, float), np.full(n, rx), np.zeros(n, np.int64), np.zeros(n, bool),
                 [bytes([i]) for i in range(n)])


def test_time_order_holds_back_only_what_a_later_frame_could_precede():
    order = _TimeOrder()
    first = order.push([_part([1.0, 2.0, 3.0], False), _part([1.5], True)])
    assert first.met.tolist() == [1.0, 1.5]                        # 2 and 3 wait: the uplink may still precede them
    second = order.push([_part([4.0], False), _part([2.5, 3.5], True)])
    assert second.met.tolist() == [2.0, 2.5, 3.0, 3.5]
    assert order.flush().met.tolist() == [4.0]
    silent = _TimeOrder(limit=10)                                   # the uplink never speaks
    out = []
    for i in range(8):
        out += silent.push([_part([float(i)] * 3, False)]).met.tolist()
        assert len(silent.pending) <= 10
    out += silent.flush().met.tolist()
    assert out == sorted(float(i) for i in range(8) for _ in range(3))


def _long_recording(src: Path, dst: Path, copies: int) -> None:
    """src's major frames written again and again, seconds and METs shifted: a long run in seconds."""
    records = [r for r in RunReader(src).records() if r.truth is not None]
    meta = RunReader(src).read_metadata()
    with_profile = {"profile": parse_profile(meta["profile_text"], "p.toml"),
                    "run": {k: meta[k] for k in ("fsw", "link", "clock", "seed", "duration_s", "start_met")}}
    recorder = RunRecorder(dst, with_profile)
    span = len(records)
    for c in range(copies):
        for r in records:
            shift = c * span
            r2 = type(r)(r.second + shift, None, _shifted(r.down, shift), _shifted(r.up, shift), r.pulls)
            recorder.write(r2)
    recorder.close()


def _shifted(f: Frames, shift: float) -> Frames:
    return Frames(f.can_id, f.data, f.met + shift, f.imu_clock, f.wall, f.fault)


def test_memory_does_not_grow_with_the_run(runs, tmp_path, monkeypatch):
    """Export streams: a run 10x longer peaks at about the same memory (tracemalloc, Python heap).
    The reader holds one MCAP chunk at a time, so both recordings get many small chunks (written at
    full speed, the short one would be a single chunk, smaller than the long one's)."""
    monkeypatch.setattr(writer, "CHUNK_BYTES", 1 << 16)
    monkeypatch.setattr(writer, "BATCH_FRAMES", 4)
    export_run(runs["serial"], tmp_path / "warm.blf", "blf")        # lazily built tables (icd.serial_checks) first
    peaks = []
    for copies in (10, 100):
        mcap = tmp_path / f"long{copies}.mcap"
        _long_recording(runs["serial"], mcap, copies)
        tracemalloc.start()
        counts = export_run(mcap, tmp_path / f"long{copies}.blf", "blf")
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert counts.frames > copies * 500
    assert peaks[1] < 1.5 * peaks[0] + (1 << 20), peaks
