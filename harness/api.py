"""The Python API: run a profile against an FSW over any link, and read a run back.

    import harness
    result = harness.run("paper_burst", fsw="build49", duration=600, out_dir="out/api")
    assert result.passed, result.explain()
    recorded = harness.load_run(result.out_dir)

CAN over udp_multicast needs the bench's private network namespace: `run` then runs the run in a
child process under `unshare -rn` (as `hil run` does) and hands back its result; the caller's own
process stays on its network.
"""
from __future__ import annotations

import dataclasses
import json
import os
import pickle
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from harness import netns
from harness.links import can_needs_private_netns
from harness.options import Link, OptionsError, RunOptions, RunResult
from harness.profile import Profile, load_profile
from harness.recording import Event, RecordBatch, RunReader, SecondRecord, batches
from harness.scoring import Summary
from icd.errors import HilError

CHILD_MODULE = "harness.private_run"   # runs child() inside the namespace


class LinkError(HilError, OSError):
    """The link cannot be opened (no pty, no CAN interface, no private namespace)."""


def run(profile: Profile | str | Path, options: RunOptions | None = None, **changes) -> RunResult:
    """Run `profile` (a Profile, a TOML path or a shipped profile's name) with `options`, any of
    whose fields `changes` overrides (run("paper_burst", fsw="ours", link="can")). A run that
    broke (FSW crash, dead link) returns with exit_code 3; bad input raises a HilError."""
    profile = profile if isinstance(profile, Profile) else load_profile(profile)
    try:
        options = dataclasses.replace(options or RunOptions(), **changes)
    except TypeError as err:              # a field RunOptions does not have
        raise OptionsError(f"RunOptions: {err}") from None
    if (why := profile.too_short(options.duration)) is not None:
        raise OptionsError(f"RunOptions.duration: {why}")
    if options.link is Link.CAN and can_needs_private_netns(options.can_interface):
        if os.environ.get(netns.NETNS_ENV) != "1":
            return _run_in_private_netns(profile, options)
        netns.prepare_loopback_multicast()
    return _run_here(profile, options)


def _run_here(profile: Profile, options: RunOptions) -> RunResult:
    from harness import runner            # heavy (scipy, matplotlib): only when a run starts
    import can
    import serial
    try:
        return runner.run(profile, options)
    except (OSError, can.CanError, serial.SerialException) as err:
        raise LinkError(f"cannot open the {options.link} link: {err}") from err


def _run_in_private_netns(profile: Profile, options: RunOptions) -> RunResult:
    with tempfile.TemporaryDirectory(prefix="hil-api-") as tmp:
        request, answer = Path(tmp) / "request.pickle", Path(tmp) / "result.pickle"
        request.write_bytes(pickle.dumps((profile, options)))
        code = netns.run_in_private_netns(CHILD_MODULE, [str(request), str(answer)])
        if not answer.exists():
            raise LinkError(f"the run in the private network namespace ended with exit {code} and no result")
        outcome = pickle.loads(answer.read_bytes())
    if isinstance(outcome, BaseException):
        raise outcome
    return outcome


def child(request: Path, answer: Path) -> int:
    """Inside the namespace: run the pickled request, pickle the result (or the HilError) back."""
    profile, options = pickle.loads(request.read_bytes())
    try:
        outcome = run(profile, options)
    except HilError as err:
        outcome = err
    answer.write_bytes(pickle.dumps(outcome))
    return 0


@dataclass
class RecordedRun:
    """A run on disk: its run.mcap streamed (never loaded whole) and its summary.json if scored."""
    mcap: Path
    summary: Summary | None

    @property
    def metadata(self) -> dict[str, str]:
        return RunReader(self.mcap).read_metadata()

    def records(self) -> Iterator[SecondRecord]:
        """Every major frame in MET order (truth, frames both ways, decoded messages)."""
        yield from RunReader(self.mcap).records()

    def batches(self, seconds: int = 600) -> Iterator[RecordBatch]:
        """The records in batches of `seconds`, with numpy columns across each batch."""
        yield from batches(self.records(), seconds)

    def events(self) -> list[Event]:
        reader = RunReader(self.mcap)
        for _ in reader.records():
            pass
        return reader.events


def load_run(path: str | Path) -> RecordedRun:
    """A run's folder (as `hil run --out` wrote it) or its run.mcap."""
    path = Path(path)
    mcap = path / "run.mcap" if path.is_dir() else path
    if not mcap.is_file():
        raise HilError(f"{mcap}: no such recording")
    scored = mcap.parent / "summary.json"
    summary = Summary.from_dict(json.loads(scored.read_text())) if scored.is_file() else None
    return RecordedRun(mcap, summary)

