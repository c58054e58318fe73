"""`hil replay`: a recorded run's downlink played into an FSW, scored against the recorded truth.

The recording is turned back into the MajorFrames its scenario yielded (truth, IMU_PULL and tracker
messages in bus order) and fed through the ordinary run loop (harness.runner.run with a FrameSource),
so the replay writes the usual run.mcap, summary.json, junit.xml and report.html. What goes on the
wire is the recording's own frames: the fault injector is replaced by RecordedFaults, which hands
back each message's frames exactly as they crossed (corrupted, duplicated, garbage ahead; dropped
ones recorded as dropped and again not sent). So the replay uses the recording's link framing
(serial, CAN FD or classic CAN), and the new FSW sees the bytes the old one saw, in the same order.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from harness.dispersions import disperse
from harness.profile import FaultsSection, Profile, parse_profile
from harness.recording import FAULTS, Frames, RunReader, SecondRecord, recorded_link
from harness.options import RunOptions, RunResult
from harness.runner import run
from harness.scenario import MajorFrame
from icd.bulk import empty
from icd.framing import can_segments
from icd.messages import TRACKER_CAN_IDS, ImuPull, TrackerMessage
from icd.errors import HilError

CORRUPT, DROP, DUPLICATE, GARBAGE = (FAULTS.index(k) for k in ("corrupt", "drop", "duplicate", "garbage"))


class ReplayError(HilError, ValueError):
    """The recording cannot be replayed as it is (the message names the file and the major frame)."""


@dataclass
class _Group:
    """The recorded frames of one data message, as they crossed (fault code per frame)."""
    ids: list[int]
    data: list[bytes]
    codes: list[int]


class RecordedFaults:
    """harness.links.DownlinkFaults' interface: each data message comes out as the recording has it.
    The frames the session encodes are checked against the recorded ones (where no corruption
    changed them), so a recording that no longer matches its messages fails loudly."""
    active = True            # always: the recorded frames are what is sent, faults or not
    faults = FaultsSection()  # no link loss of its own: a recorded loss is in the recorded frames
    RECORDED = 1             # decide()'s code for every message: realise() hands back the recording's

    def __init__(self, path: Path) -> None:
        self.path = path
        self._groups: deque[_Group] = deque()

    def decide(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        return np.full(n, self.RECORDED), np.zeros(n, np.int64)

    def realise(self, code: int, detail: int, message: bytes, ids: list[int],
                frames: list[bytes]) -> tuple[list[int], list[bytes], list[int]]:
        return self.apply(len(message), ids, frames)

    def queue(self, second: int, groups: list[_Group]) -> None:
        if self._groups:
            raise ReplayError(f"{self.path}: {len(self._groups)} recorded messages before major frame {second} "
                              "were never sent")
        self._groups.extend(groups)

    def apply(self, size: int, ids: list[int], frames: list[bytes]) -> tuple[list[int], list[bytes], list[int]]:
        if not self._groups:
            raise ReplayError(f"{self.path}: the run sent more messages than the recording holds")
        g = self._groups.popleft()
        at = 1 if g.codes[0] == GARBAGE else 0
        for j, frame in enumerate(frames):
            if g.codes[at + j] != CORRUPT and (g.ids[at + j], g.data[at + j]) != (ids[j], frame):
                raise ReplayError(f"{self.path}: a recorded frame differs from the frame its message encodes to "
                                  f"({size}-byte message, frame {j})")
        return list(g.ids), list(g.data), list(g.codes)


class RecordedDownlink:
    """harness.runner.FrameSource over a recording: its major frames, streamed."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.kind = recorded_link(self.path)
        meta = RunReader(self.path).read_metadata()
        try:
            self.seed, self.duration = int(meta["seed"]), float(meta["duration_s"])
            text = meta["profile_text"]
        except (KeyError, ValueError) as err:
            raise ReplayError(f"{self.path}: run metadata without a usable {err}") from None
        self.nominal: Profile = parse_profile(text, meta.get("profile_path") or str(self.path))
        if self.nominal.closed_loop is not None:
            raise ReplayError(f"{self.path}: a closed-loop recording cannot be replayed: its downlink followed the "
                              "recorded FSW's commands (run the profile with the new FSW instead)")
        self.profile, _ = disperse(self.nominal, self.seed)
        self.metadata = {"replay_of": str(self.path), "replay_of_fsw": meta.get("fsw", "")}
        self.faults = RecordedFaults(self.path)

    def downlink_faults(self, link_kind: str) -> RecordedFaults:
        if link_kind != self.kind:
            raise ReplayError(f"{self.path}: recorded over {self.kind}, replayed over {link_kind}")
        return self.faults

    def major_frames(self, duration_s: float) -> Iterator[MajorFrame]:
        """The recording's major frames (those with truth) up to duration_s; each frame's message
        groups are queued for RecordedFaults as it is handed out."""
        last = int(self.nominal.run.start_met) + int(np.ceil(duration_s - 1e-9))
        for record in RunReader(self.path).records():
            if record.truth is None:
                continue
            if record.second >= last:
                break
            frame, groups = self._frame(record)
            self.faults.queue(record.second, groups)
            yield frame

    def _frame(self, record: SecondRecord) -> tuple[MajorFrame, list[_Group]]:
        truth = record.truth
        groups, after = _split(record.down, self.kind, truth.pull_met, self._where(record.second))
        names = truth.trk_name
        if len(after) != len(names) or len(groups) != len(record.pulls) + len(names):
            raise ReplayError(f"{self._where(record.second)}: {len(groups)} messages on the bus, "
                              f"{len(record.pulls)} pulls and {len(names)} tracker messages recorded")
        trackers = empty(TrackerMessage, len(names))
        taken = {name: 0 for name in TRACKER_CAN_IDS}
        for k, name in enumerate(names):          # the trackers' bus order is their truth rows' order
            trackers[k] = record.trackers[name][taken[name]]
            taken[name] += 1
        ids = np.array([TRACKER_CAN_IDS[name] for name in names], np.int64)
        frame = MajorFrame(record.second, record.pulls, truth.pull_met, trackers, ids, np.array(after, np.int64), truth)
        return frame, groups

    def _where(self, second: int) -> str:
        return f"{self.path}, major frame {second}"


def _split(down: Frames, kind: str, pull_met: np.ndarray, where: str) -> tuple[list[_Group], list[int]]:
    """One major frame's recorded downlink cut into its data messages' frames (bus order; the SYNC,
    last, is left out: the session sends it) and, per tracker message, the pull it followed. A
    message: [garbage] its frames [its duplicate]; a pull opens the frames at its MET, the tracker
    messages after it carry the same MET (harness.link_session)."""
    n_pull, n_trk = (can_segments(ImuPull.size()), can_segments(TrackerMessage.size())) if kind == "can" else (1, 1)
    codes, met = down.fault.tolist(), down.met
    groups, after, pull, i, end = [], [], -1, 0, len(codes) - 1
    while i < end:
        start = i + (codes[i] == GARBAGE)
        is_pull = pull + 1 < len(pull_met) and met[start] == pull_met[pull + 1]
        pull += is_pull
        if pull < 0:
            raise ReplayError(f"{where}: a tracker message before the first pull")
        if not is_pull:
            after.append(pull)
        n = n_pull if is_pull else n_trk
        stop = start + n
        if codes[start:stop] != [DROP] * n and codes[stop:stop + n] == [DUPLICATE] * n:
            stop += n
        groups.append(_Group(down.can_id[i:stop].tolist(), down.data[i:stop], codes[i:stop]))
        i = stop
    if i != end or pull != len(pull_met) - 1:
        raise ReplayError(f"{where}: the recorded downlink does not split into 100 pulls, tracker messages and SYNC")
    return groups, after


def replay(mcap: str | Path, fsw: str, out_dir: str | Path, progress: bool = True, figures: bool = True) -> RunResult:
    """Play mcap's downlink into fsw (a name or a command line) over the recording's link framing."""
    source = RecordedDownlink(mcap)
    options = RunOptions(fsw=fsw, link="serial" if source.kind == "serial" else "can", framing=source.kind,
                         seed=source.seed, duration=source.duration, out_dir=Path(out_dir), progress=progress,
                         figures=figures)
    return run(source.nominal, options, source)
