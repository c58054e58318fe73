"""Downlink faults act on the same logical messages on every link (issue 10).

Truth is what crossed each link (the recording's raw frames and their per-frame fault codes,
taken apart here without the injector) and what the FSW under test received (its samples and
FSW_SECOND counters), never the injector's own bookkeeping.
"""
from __future__ import annotations

import json
from dataclasses import replace
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cobs.cobs import DecodeError, decode as cobs_decode

from harness import netns
from harness.links import FAULT_CODES, DownlinkFaults
from fsw_inputs import NO_TRACKERS
from fsw_under_test.build49 import Build49
from harness.profile import FaultsSection, load_profile
from harness.recording import FAULTS
from harness.scenario import Scenario
from icd.framing import Frame, can_segments, make_framing
from icd.messages import SAMPLE_TAG_VALID, FswSecond, ImuPull, Sync, TrackerMessage
from run_pool import RunPool, wanted
from run_tables import Run, load

ROOT = Path(__file__).resolve().parent.parent
START = 5000
LINKS = {"serial": ["--link", "serial"], "canfd": ["--link", "can"], "can": ["--link", "can", "--classic-can"]}
PROFILE = f"""
[run]
name = "link-faults"
duration_s = 12.0
start_met = {START}
seed = 11

[faults]
corrupt_probability = 0.04
drop_probability = 0.03
duplicate_probability = 0.03
garbage_probability = 0.03
"""
needs_unshare = pytest.mark.skipif(not netns.unshare_available(), reason="unshare -rn not permitted here")


# --- realisation in each framing, against the framings' own receivers ------------------------

def _messages() -> list[tuple[int, bytes]]:
    pull = ImuPull(7, 5000.01, bytes(range(1, 25)))
    return [(ImuPull.CAN_ID, pull.encode()), (0x111, TrackerMessage(3, 1, 5000.1, (1, 2, 3, 4), (5, 6, 7)).encode())]


def _payload(kind: str, size: int, frames: list[bytes]) -> bytes:
    """The message bytes a frame (or a classic-CAN transfer) carries, taken apart by hand."""
    if kind == "serial":
        return cobs_decode(frames[0][:-1])[2:2 + size]
    if kind == "canfd":
        return frames[0][:size]
    return b"".join(f[1:] for f in frames)[:size]


@pytest.mark.parametrize("kind", ["serial", "canfd", "can"])
def test_a_corrupted_message_fails_once_and_has_the_same_bit_wrong_on_every_link(kind):
    faults = DownlinkFaults(FaultsSection(corrupt_probability=1.0), kind, seed=3)
    framing = make_framing(kind)
    for detail in range(200):
        for can_id, message in _messages():
            ids, frames, _ = framing.encode_many([can_id, Sync.CAN_ID], [message, Sync(1).encode()])
            n = len(frames) - 1
            f_ids, f_data, codes = faults.realise(FAULT_CODES["corrupt"], detail, message, ids[:n], frames[:n])
            assert codes.count(FAULT_CODES["corrupt"]) == 1 and len(f_data) == n
            # against the clean frame's payload: on CAN the CRC field carries the id check (docs/ICD.md 4.2)
            clean = np.frombuffer(_payload(kind, len(message), frames[:n]), np.uint8)
            wrong = np.frombuffer(_payload(kind, len(message), f_data), np.uint8) ^ clean
            assert np.unpackbits(wrong).sum() == 1                # one bit of the message, nothing else
            bit = int(np.flatnonzero(np.unpackbits(wrong, bitorder="little"))[0])
            reference = DownlinkFaults(FaultsSection(corrupt_probability=1.0), "canfd", seed=3)
            ref = reference.realise(FAULT_CODES["corrupt"], detail, message, [can_id], [message])[1][0]
            assert int(np.flatnonzero(np.unpackbits(np.frombuffer(ref, np.uint8) ^ np.frombuffer(message, np.uint8),
                                                    bitorder="little"))[0]) == bit
            decoder = framing.decoder()
            got = [m for i, d in zip(f_ids + ids[n:], f_data + frames[n:]) for m in decoder.feed(Frame(i, d))]
            assert got == [Sync(1)] and decoder.corrupted == 1   # the next message still arrives


def test_decisions_are_per_message_whatever_the_batching_and_the_link():
    section = FaultsSection(corrupt_probability=0.1, drop_probability=0.1, duplicate_probability=0.1,
                            garbage_probability=0.1)
    whole = DownlinkFaults(section, "serial", 9).decide(500)
    one_by_one = [DownlinkFaults(section, "can", 9)]
    parts = [one_by_one[0].decide(1) for _ in range(500)]
    assert np.array_equal(whole[0], np.concatenate([p[0] for p in parts]))
    assert np.array_equal(whole[1], np.concatenate([p[1] for p in parts]))
    counts = np.bincount(whole[0], minlength=5)
    assert counts[0] > 150 and all(20 < c < 90 for c in counts[1:]), counts    # ~60 % clean, ~10 % each


def test_probabilities_above_one_message_are_refused():
    with pytest.raises(ValueError, match="one fault at most"):
        FaultsSection(corrupt_probability=0.6, drop_probability=0.5)


# --- end to end: three links, one seed ----------------------------------------------------------
# The module's six runs (this profile and noisy_bus, on each link) start together when its first
# test starts, one per core at a time (tests/run_pool.py); each test waits for the runs it reads.

def _cli(out: Path, profile: str, *args: str) -> subprocess.CompletedProcess:
    out.mkdir(parents=True, exist_ok=True)
    (out / "p.toml").write_text(profile)
    cmd = [sys.executable, "-m", "harness.cli", "run", str(out / "p.toml"), "--fsw", "build49", "--out",
           str(out / "out"), "--no-progress", "--no-figures", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180)


NOISY_BUS = ROOT / "profiles" / "noisy_bus.toml"
PROFILES = {"runs": ("faults", PROFILE), "noisy_runs": ("noisy", NOISY_BUS)}   # fixture: (name, profile)


@pytest.fixture(scope="module")
def pool(request, tmp_path_factory):
    runs, needed = RunPool(), wanted(request)
    for fixture, (name, profile) in PROFILES.items():
        if fixture in needed and netns.unshare_available():      # every test reading them needs CAN
            text = profile if isinstance(profile, str) else profile.read_text()
            for link, args in LINKS.items():
                runs.submit((name, link), _cli, tmp_path_factory.mktemp(f"{name}-{link}"), text, *args)
    yield runs
    runs.close()


def _out(done: subprocess.CompletedProcess) -> Path:
    return Path(done.args[done.args.index("--out") + 1])


@pytest.fixture(scope="module")
def runs(pool) -> dict[str, Run]:
    out = {}
    for link in LINKS:
        done = pool.get(("faults", link))
        assert done.returncode in (0, 1), done.stdout + done.stderr
        out[link] = load(_out(done) / "run.mcap")
    return out


@pytest.fixture
def noisy_runs(pool) -> dict[str, subprocess.CompletedProcess]:
    return {link: pool.get(("noisy", link)) for link in LINKS}


def _serial_id(frame: bytes) -> int:
    """The id in a serial frame's header; -1 if the frame is not one COBS frame any more."""
    try:
        return int.from_bytes(cobs_decode(frame[:-1])[:2], "little")
    except DecodeError:
        return -1


def _faulted(run: Run) -> dict[tuple[float, int, str], int]:
    """(MET, CAN id, fault) -> frames carrying it, from the recorded frames alone (serial: the id
    from the COBS-decoded header)."""
    down = run.frames("down")
    out: dict[tuple[float, int, str], int] = {}
    for can_id, data, met, code in zip(down.can_id.tolist(), down.data, down.met.tolist(), down.fault.tolist()):
        if FAULTS[code] in ("corrupt", "drop", "duplicate"):
            if can_id < 0:
                can_id = _serial_id(data)
            key = (met, can_id, FAULTS[code])
            out[key] = out.get(key, 0) + 1
    return out


@needs_unshare
def test_the_same_messages_are_faulted_on_every_link(runs):
    faulted = {link: _faulted(run) for link, run in runs.items()}
    keys = {link: set(f) for link, f in faulted.items()}
    assert keys["serial"] == keys["canfd"] == keys["can"]
    kinds = [k[2] for k in keys["serial"]]
    assert all(kinds.count(k) >= 5 for k in ("corrupt", "drop", "duplicate")), kinds
    # one frame per message on serial and CAN FD; on classic CAN the whole transfer, one corrupt segment
    size = {ImuPull.CAN_ID: ImuPull.size(), 0x110: TrackerMessage.size(), 0x111: TrackerMessage.size()}
    assert set(faulted["serial"].values()) == set(faulted["canfd"].values()) == {1}
    for (met, can_id, kind), frames in faulted["can"].items():
        assert frames == (1 if kind == "corrupt" else can_segments(size[can_id])), (met, can_id, kind)
    # garbage: bytes ahead of a clean frame on serial only (a CAN controller delivers whole frames)
    fault_of = {link: [FAULTS[c] for c in run.frames("down").fault.tolist()] for link, run in runs.items()}
    assert fault_of["serial"].count("garbage") >= 5
    assert "garbage" not in fault_of["canfd"] + fault_of["can"]


def _seconds(run: Run) -> list[FswSecond]:
    return [replace(m, frames_corrupted=0) for m in run.messages(FswSecond)]


@needs_unshare
def test_the_fsw_receives_the_same_messages_on_every_link(runs):
    """Independent truth from the FSW: which pulls it answered, and its own counters."""
    serial = runs["serial"]
    answered = set(serial.batch.samples["pull_seq"].tolist())
    sent = set(serial.batch.pull_seq.tolist())
    assert 0.85 * len(sent) < len(answered) < len(sent)           # ~7 % of pulls dropped or corrupted
    last = {link: run.messages(FswSecond)[-1] for link, run in runs.items()}
    corrupt = sum(1 for k in _faulted(serial) if k[2] == "corrupt")
    for link, run in runs.items():
        assert run.batch.samples.tobytes() == serial.batch.samples.tobytes(), link
        # per second: everything but frames_corrupted, which counts frames decoded so far (the
        # FSW may have read ahead into the next seconds: timing, not content)
        assert _seconds(run) == _seconds(serial), link
    assert last["serial"].frames_lost == last["canfd"].frames_lost == last["can"].frames_lost > 0
    assert last["serial"].frames_corrupted == last["canfd"].frames_corrupted == corrupt


@needs_unshare
def test_classic_can_counts_corrupted_messages_as_the_other_links(runs):
    assert runs["can"].messages(FswSecond)[-1].frames_corrupted == runs["serial"].messages(FswSecond)[-1].frames_corrupted


@needs_unshare
def test_noisy_bus_gives_the_same_verdict_on_every_link(noisy_runs):
    summaries, codes = {}, {}
    for link, done in noisy_runs.items():
        codes[link] = done.returncode
        summaries[link] = json.loads((_out(done) / "summary.json").read_text())
    assert codes["serial"] == codes["canfd"] == codes["can"] in (0, 1), codes
    verdicts = {link: [(c["name"], c["value"], c["passed"]) for c in s["criteria"]] for link, s in summaries.items()}
    assert verdicts["serial"] == verdicts["canfd"] == verdicts["can"]
    for metric in ("time_tag_error_rms_ms", "drift_ppm_final", "samples_missing", "frames_lost",
                   "frames_corrupted_injected", "stale_detected", "skipped_detected"):
        assert summaries["serial"]["metrics"][metric] == summaries["canfd"]["metrics"][metric] \
               == summaries["can"]["metrics"][metric], metric


# --- why noisy_bus can fail: Build 4.9 needs two burst starts ----------------------------------

def _tag_errors_after(profile, lost_last_pull_of: int | None, t0: float) -> tuple[np.ndarray, object]:
    """Build 4.9 in process on the profile's scenario, the last pull of one second lost on the
    link: its time-tag errors against the emulator's true sampling MET after t0, and its drift model."""
    fsw, sample_met, errors = Build49(), {}, []
    for frame in Scenario(profile).major_frames(profile.run.duration_s):
        t = frame.truth
        sample_met.update(zip(t.msg_index.tolist(), t.msg_sample_met.tolist()))
        keep = np.ones(len(frame.pulls), bool)
        keep[-1] = frame.second != lost_last_pull_of
        report = fsw.on_second(frame.second, frame.pulls[keep], NO_TRACKERS, [])
        for sample, index, met in zip(report.samples, t.pull_index[keep].tolist(), t.pull_met[keep].tolist()):
            if sample["flags"] & SAMPLE_TAG_VALID and met >= t0:
                errors.append(sample["time_tag"] - sample_met[index])
    return np.array(errors), fsw.model


def test_build49_loses_its_drift_model_when_the_pull_before_a_burst_start_is_lost():
    """noisy_bus holds two burst starts in 500 s; the drift period needs both. The last pull of
    the second before the first one lost on the link makes that second's count a guess, which
    Build 4.9 rightly refuses as a burst start: no drift model, mid-window tags (~2.9 ms RMS)."""
    profile = load_profile(NOISY_BUS).model_copy(update={"faults": FaultsSection()})
    t0 = profile.run.start_met + profile.scoring.warmup_s
    truth = {f.second: f.truth.messages_in_second for f in Scenario(profile).major_frames(profile.run.duration_s)}
    starts = [s for s in sorted(truth) if truth[s] != 100 and all(truth.get(s - k) == 100 for k in range(1, 31))]
    assert len(starts) == 2                                    # 200 s apart at -50 ppm
    clean, model = _tag_errors_after(profile, None, t0)
    assert len(model.starts) == 2 and model.known and np.sqrt(np.mean(clean ** 2)) < 1e-3
    lossy, model = _tag_errors_after(profile, starts[0] - 1, t0)
    assert [s.second for s in model.starts] == starts[1:] and not model.known
    assert np.sqrt(np.mean(lossy ** 2)) > 2e-3
