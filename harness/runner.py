"""The run loop: scenario -> link -> FSW -> recorder and the streamed analysis, in virtual
lockstep (pipelined) or paced to the wall clock.

Everything that crosses the link is recorded as it crosses, one major frame at a time, and scored
as it closes (harness.analysis); `hil report` scores the recording again the same way. The
recorder is closed whatever happens (FSW crash, dead link, Ctrl-C, SIGTERM).
"""
from __future__ import annotations

import gc
import math
import signal
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Protocol

from harness.closed_loop import ClosedLoopScenario
from harness.analysis import RunAnalysis, analyse_recording, scoring_setup
from harness.fsw_process import FswProcess, fsw_command, fsw_environment
from harness.link_session import Broken, LinkSession
from harness.links import DownlinkFaults, HarnessLink, open_can_link, open_serial_link
from harness.options import EXIT_BROKEN, EXIT_FAIL, EXIT_PASS, Link, RunOptions, RunResult
from harness.profile import Profile
from harness.progress import Progress
from harness.recording import RunReader, RunRecorder
from harness.report import RecordingInfo
from harness.scenario import MajorFrame, Scenario
from harness.tap import TappedTransport
from harness.scoring import Summary
from devices.ssiru import imu_clock_from_profile

SERIAL_WINDOW = 4          # major frames in flight at most (a pty buffers ~15 of them)
FRAMES_PER_SECOND = {"canfd": 215, "can": 1180}    # both directions, paper profile with an attitude FSW


class FrameSource(Protocol):
    """Where a run's major frames come from when not from its profile's Scenario (`hil replay`:
    harness.replay.RecordedDownlink). Its frames go through the same loop, recorder and scoring."""
    profile: Profile            # as the frames were drawn (dispersed): its IMU clock times the frames
    metadata: dict[str, str]    # added to the recording's run metadata

    def major_frames(self, duration_s: float) -> Iterator[MajorFrame]: ...

    def downlink_faults(self, link_kind: str) -> DownlinkFaults: ...


@contextmanager
def _signals_to(session: LinkSession):
    """SIGINT/SIGTERM only mark the session interrupted; it stops at its next safe point (between
    frames, never inside a recorder write), and later signals are ignored until the reports are
    written."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, _frame):
        session.interrupted = session.interrupted or signal.Signals(signum).name

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def open_link(options: RunOptions) -> HarnessLink:
    if options.link is Link.SERIAL:
        return open_serial_link(options.serial_url, options.fsw_serial_url)
    link = open_can_link(options.can_fd, options.can_interface, options.can_channel)
    if options.tap is not None:
        try:
            link.endpoint.transport = TappedTransport(link.endpoint.transport, Path(options.tap), options.can_fd)
        except BaseException:
            link.close()
            raise
    return link


def run_metadata(profile: Profile, options: RunOptions, seed: int, duration: float,
                 link: HarnessLink, argv: list[str] | None) -> dict:
    """Everything `hil report` needs to rescore the run from the MCAP alone."""
    return {"profile": profile, "run": {
        "fsw": options.fsw, "fsw_command": " ".join(argv or []), "link": link.kind,
        "link_description": link.description, "clock": str(options.clock), "seed": str(seed),
        "duration_s": repr(duration), "start_met": str(profile.run.start_met),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}}


def _window(options: RunOptions, link: HarnessLink) -> int:
    """Major frames in flight (virtual clock). A pty buffers ~15 frames each way; udp_multicast has
    no flow control, so on CAN as many as half its receive buffer holds (it receives both
    directions: ~215 frames a second on CAN FD, ~1,180 on classic CAN), at least 1."""
    if options.window is not None:
        return options.window
    capacity = getattr(link.endpoint.transport, "capacity", None)
    if link.kind == "serial" or capacity is None:
        return SERIAL_WINDOW if link.kind == "serial" else 1
    per_second = FRAMES_PER_SECOND[link.kind]
    return max(1, min(SERIAL_WINDOW, capacity // (2 * per_second)))


def _drive(session: LinkSession, scenario, duration: float, progress: bool) -> None:
    session.handshake()
    gc.collect()
    gc.freeze()     # what setup built lives to the end: no full collection re-scans it (~80 ms each)
    bar = Progress(int(round(duration)), "s", "MET", enabled=progress)
    last = None
    try:
        if isinstance(scenario, ClosedLoopScenario):
            for second in range(scenario.start, scenario.start + max(0, math.ceil(duration - 1e-9))):
                session.closed_second(scenario, second)
                last = second
                bar.update(1)
        else:
            for frame in scenario.major_frames(duration):
                session.second(frame)
                last = frame.second
                bar.update(1)
    finally:
        bar.close()
    if last is not None:
        session.stop(last)


def run(profile: Profile, options: RunOptions, source: FrameSource | None = None) -> RunResult:
    out = Path(options.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    seed = profile.run.seed if options.seed is None else options.seed
    duration = profile.run.duration_s if options.duration is None else options.duration
    if source is not None:
        scenario = source
    else:
        scenario = Scenario(profile, seed) if profile.closed_loop is None else ClosedLoopScenario(profile, seed)
    link = open_link(options)              # before the FSW: nothing it sends is missed
    try:
        argv = fsw_command(options.fsw, link.fsw_serial_url)
        metadata = run_metadata(profile, options, seed, duration, link, argv)
        metadata["run"].update(source.metadata if source is not None else {})
        analysis = RunAnalysis(scoring_setup(profile, {**metadata["run"], "profile_name": profile.run.name}),
                               duration, out, options.figures)
        recorder = RunRecorder(out / "run.mcap", metadata)
    except BaseException:
        link.close()
        raise
    clock = imu_clock_from_profile(scenario.profile.imu_clock, float(profile.run.start_met))
    faults = DownlinkFaults(profile.faults, link.kind, seed) if source is None else source.downlink_faults(link.kind)
    session = LinkSession(link, recorder, faults, None, clock,
                          float(profile.run.start_met), str(options.clock), options.ack_timeout_s,
                          options.ready_timeout_s, _window(options, link), analysis.add)
    broken = ""
    with _signals_to(session):          # until the reports are written: a second Ctrl-C must not cut them
        try:
            try:
                if argv is not None:
                    session.fsw = _start_fsw(argv, link, profile, out, recorder)
                _drive(session, scenario, duration, options.progress)
            except Broken as err:
                broken = str(err)
        finally:
            broken = _finish(session, recorder, link, broken)
        head = RunReader(recorder.path)
        info = RecordingInfo(str(recorder.path), head.read_metadata(), head.versions, True)
        summary, outputs = analysis.finish(recorder.events, info)
    return _result(summary, out, broken, {"mcap": recorder.path, **outputs})


def _start_fsw(argv: list[str], link: HarnessLink, profile: Profile, out: Path,
               recorder: RunRecorder) -> FswProcess:
    try:
        return FswProcess.start(argv, fsw_environment(link.fsw_env, flight_parameters(profile)), out / "fsw.stderr.log")
    except OSError as err:            # no such program, not executable
        recorder.event("fsw_crash", float(profile.run.start_met), exit_code=None,
                       start_error=f"{argv[0]}: {err.strerror}")
        raise Broken("fsw_crash", f"FSW could not start: {argv[0]}: {err.strerror}") from None


def flight_parameters(profile: Profile) -> dict:
    """The profile's [fsw_params]; a closed loop adds its EA spin command unless they set it."""
    if profile.closed_loop is None:
        return dict(profile.fsw_params)
    return {"ctrl_ea_spin_deg_s": profile.closed_loop.ea_spin_deg_s, **profile.fsw_params}


def _finish(session: LinkSession, recorder: RunRecorder, link: HarnessLink, broken: str) -> str:
    """Write what is still open, stop the FSW (by its pid), close recorder and link; a bad exit
    after STOP breaks the run."""
    try:
        session.finish()
        if session.fsw is not None:
            code = session.fsw.stop(grace_s=0.5 if broken else 3.0)
            recorder.event("fsw_exit", session.met, exit_code=code, peak_rss_kb=session.fsw.peak_rss_kb)
            if not broken and code != 0:
                broken = f"FSW exited with code {code} after STOP"
                recorder.event("fsw_crash", session.met, exit_code=code, after_stop=True,
                               stderr=session.fsw.stderr_tail())
    finally:
        recorder.close()
        link.close()
    return broken


def _result(summary: Summary, out: Path, broken: str, outputs: dict[str, Path]) -> RunResult:
    """Exit code: broken beats failed beats passed."""
    broken = broken or summary.broken or ""
    code = EXIT_BROKEN if broken else (EXIT_PASS if summary.passed else EXIT_FAIL)
    return RunResult(summary, code, out, broken, outputs)


def rescore(mcap_path: Path, out_dir: Path, figures: bool = True) -> RunResult:
    """Score a recorded run again from its MCAP alone (profile text from the metadata)."""
    summary, outputs = analyse_recording(Path(mcap_path), Path(out_dir), figures)
    return _result(summary, Path(out_dir), "", outputs)
