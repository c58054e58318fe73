"""The run loop: scenario -> link -> FSW -> recorder, in virtual lockstep or paced to the wall clock.

Everything that crosses the link is recorded as it crosses; the run is then scored from the MCAP
alone. The recorder is closed whatever happens (FSW crash, dead link, Ctrl-C, SIGTERM).
"""
from __future__ import annotations

import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from harness.fsw_process import FswProcess, fsw_command, fsw_environment
from harness.link_session import Broken, LinkSession
from harness.links import DownlinkFaults, HarnessLink, open_can_link, open_serial_link
from harness.profile import Profile, parse_profile
from harness.recorder import RunRecorder
from harness.report import write_reports
from harness.run_data import load_run
from harness.scenario import Scenario
from harness.scoring import Summary, score

EXIT_PASS, EXIT_FAIL, EXIT_BROKEN = 0, 1, 3


@dataclass
class RunOptions:
    fsw: str = "build49"               # build47 | build49 | ours | external | a command line
    link: str = "serial"               # serial | can
    can_fd: bool = True
    clock: str = "virtual"             # virtual (lockstep) | realtime
    seed: int | None = None            # None: the profile's
    duration: float | None = None      # None: the profile's
    out_dir: Path = Path("out")
    serial_url: str | None = None      # a pyserial URL instead of the pty pair
    fsw_serial_url: str = ""           # the FSW's end when serial_url is given
    can_interface: str | None = None
    can_channel: str | None = None
    progress: bool = True
    ack_timeout_s: float = 10.0
    ready_timeout_s: float = 30.0


@dataclass
class RunResult:
    summary: Summary
    exit_code: int
    out_dir: Path
    broken_detail: str = ""            # what broke the run, "" if it completed
    outputs: dict[str, Path] = field(default_factory=dict)


@contextmanager
def _signals_to(session: LinkSession):
    """SIGINT/SIGTERM only mark the session interrupted; it stops at its next safe point (between
    frames, never inside a recorder write), and later signals are ignored until clean-up is done."""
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
    if options.link == "serial":
        return open_serial_link(options.serial_url, options.fsw_serial_url)
    if options.link == "can":
        return open_can_link(options.can_fd, options.can_interface, options.can_channel)
    raise ValueError(f"unknown link {options.link!r}: expected serial or can")


def run_metadata(profile: Profile, options: RunOptions, seed: int, duration: float,
                 link: HarnessLink, argv: list[str] | None) -> dict:
    """Everything `hil report` needs to rescore the run from the MCAP alone."""
    return {"profile": profile, "run": {
        "fsw": options.fsw, "fsw_command": " ".join(argv or []), "link": link.kind,
        "link_description": link.description, "clock": options.clock, "seed": str(seed),
        "duration_s": repr(duration), "start_met": str(profile.run.start_met),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}}


def _drive(session: LinkSession, scenario: Scenario, duration: float, progress: bool) -> None:
    session.handshake()
    frames = scenario.major_frames(duration)
    bar = tqdm(total=int(round(duration)), unit="s", desc="MET", disable=None if progress else True,
               leave=False)
    last = None
    try:
        for frame in frames:
            session.second(frame)
            last = frame.second
            bar.update(1)
    finally:
        bar.close()
    if last is not None:
        session.stop(last)


def run(profile: Profile, options: RunOptions) -> RunResult:
    out = Path(options.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    seed = profile.run.seed if options.seed is None else options.seed
    duration = profile.run.duration_s if options.duration is None else options.duration
    scenario = Scenario(profile, seed)
    link = open_link(options)              # before the FSW: nothing it sends is missed
    try:
        argv = fsw_command(options.fsw, link.fsw_serial_url)
        recorder = RunRecorder(out / "run.mcap", run_metadata(profile, options, seed, duration, link, argv))
    except BaseException:
        link.close()
        raise
    session = LinkSession(link, recorder, DownlinkFaults(profile.faults, link.kind, seed), None,
                          scenario, options.clock, options.ack_timeout_s, options.ready_timeout_s)
    broken = ""
    with _signals_to(session):
        try:
            try:
                if argv is not None:
                    session.fsw = _start_fsw(argv, link, profile, out, recorder)
                _drive(session, scenario, duration, options.progress)
            except Broken as err:
                broken = str(err)
        finally:
            broken = _finish(session, recorder, link, broken)
    return _scored(load_run(recorder.path), profile, out, broken)


def _start_fsw(argv: list[str], link: HarnessLink, profile: Profile, out: Path,
               recorder: RunRecorder) -> FswProcess:
    try:
        return FswProcess.start(argv, fsw_environment(link.fsw_env, profile.fsw_params), out / "fsw.stderr.log")
    except OSError as err:            # no such program, not executable
        recorder.event("fsw_crash", float(profile.run.start_met), exit_code=None,
                       start_error=f"{argv[0]}: {err.strerror}")
        raise Broken("fsw_crash", f"FSW could not start: {argv[0]}: {err.strerror}") from None


def _finish(session: LinkSession, recorder: RunRecorder, link: HarnessLink, broken: str) -> str:
    """Stop the FSW (by its pid), close recorder and link; a bad exit after STOP breaks the run."""
    try:
        if session.fsw is not None:
            code = session.fsw.stop(grace_s=0.5 if broken else 3.0)
            if not broken and code != 0:
                broken = f"FSW exited with code {code} after STOP"
                recorder.event("fsw_crash", session.met, exit_code=code, after_stop=True,
                               stderr=session.fsw.stderr_tail())
    finally:
        recorder.close()
        link.close()
    return broken


def _scored(data, profile: Profile, out: Path, broken: str = "") -> RunResult:
    """Score, write the reports, and decide the exit code (broken beats failed beats passed)."""
    summary = score(data, profile.criteria, warmup_s=profile.scoring.warmup_s)
    outputs = write_reports(data, summary, out)
    broken = broken or summary.broken or ""
    code = EXIT_BROKEN if broken else (EXIT_PASS if summary.passed else EXIT_FAIL)
    return RunResult(summary, code, out, broken, {"mcap": Path(data.path), **outputs})


def rescore(mcap_path: Path, out_dir: Path) -> RunResult:
    """Score a recorded run again from its MCAP alone (profile text from the metadata)."""
    data = load_run(mcap_path)
    meta = data.metadata
    profile = parse_profile(meta["profile_text"], meta.get("profile_path", str(mcap_path)))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return _scored(data, profile, out)
