"""What a run is asked to do (RunOptions, with enums for link, clock and framing) and what it
gives back (RunResult, typed: criteria and metrics)."""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum, StrEnum
from pathlib import Path

from harness.scoring import Summary
from harness.scoring.summary import CriterionResult
from icd.errors import HilError

EXIT_PASS, EXIT_FAIL, EXIT_BAD_INPUT, EXIT_BROKEN = 0, 1, 2, 3


class OptionsError(HilError, ValueError):
    """A RunOptions field that cannot be used; the message names the field."""


class Link(StrEnum):
    SERIAL = "serial"          # a pty pair, or any pyserial URL
    CAN = "can"                # python-can (udp_multicast in a private namespace, or any interface)


class Clock(StrEnum):
    VIRTUAL = "virtual"        # lockstep, as fast as both sides go
    REALTIME = "realtime"      # each message at its MET on the wall clock


class Framing(StrEnum):
    """The icd framing a link uses (icd.framing.make_framing names)."""
    SERIAL = "serial"          # COBS + CRC-32 stream
    CAN_FD = "canfd"           # one message per CAN FD frame
    CLASSIC_CAN = "can"        # 8-byte frames, segmented


LINK_FRAMINGS = {Link.SERIAL: (Framing.SERIAL,), Link.CAN: (Framing.CAN_FD, Framing.CLASSIC_CAN)}


def _enum(cls: type[Enum], name: str, value) -> Enum:
    try:
        return cls(value.value if isinstance(value, Enum) else value)
    except ValueError:
        choices = ", ".join(m.value for m in cls)
        raise OptionsError(f"RunOptions.{name}: {value!r} is not one of {choices}") from None


@dataclass
class RunOptions:
    fsw: str = "build49"               # build47 | build49 | ours | external | a command line
    link: Link = Link.SERIAL
    framing: Framing | None = None     # None: the link's first (serial; CAN FD on CAN)
    clock: Clock = Clock.VIRTUAL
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
    window: int | None = None          # frames in flight (virtual clock); None: per link
    tap: Path | None = None            # CAN: every frame also written live by can.Logger (harness.tap)
    figures: bool = True               # False: report.html without plots (campaigns, CI; ~3 s a run saved)

    def __post_init__(self) -> None:
        self.link = _enum(Link, "link", self.link)
        self.clock = _enum(Clock, "clock", self.clock)
        self.framing = LINK_FRAMINGS[self.link][0] if self.framing is None else _enum(Framing, "framing", self.framing)
        if self.framing not in LINK_FRAMINGS[self.link]:
            raise OptionsError(f"RunOptions.framing: {self.framing.value} does not run on link {self.link.value}")
        self.out_dir = Path(self.out_dir)
        if not str(self.fsw).strip():
            raise OptionsError("RunOptions.fsw: empty; give build47, build49, ours, external or a command line")
        if self.serial_url and self.link is not Link.SERIAL:
            raise OptionsError("RunOptions.serial_url: needs link serial")
        if self.tap is not None and self.link is not Link.CAN:
            raise OptionsError("RunOptions.tap: taps a CAN bus; a serial link has none (hil export writes its frames)")

    @property
    def can_fd(self) -> bool:
        return self.framing is Framing.CAN_FD


@dataclass
class RunResult:
    summary: Summary
    exit_code: int                     # EXIT_PASS, EXIT_FAIL or EXIT_BROKEN
    out_dir: Path
    broken_detail: str = ""            # what broke the run, "" if it completed
    outputs: dict[str, Path] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return self.exit_code == EXIT_PASS

    @property
    def broken(self) -> bool:
        return self.exit_code == EXIT_BROKEN

    @property
    def criteria(self) -> list[CriterionResult]:
        return self.summary.criteria

    @property
    def failed_criteria(self) -> list[CriterionResult]:
        return [c for c in self.summary.criteria if not c.passed]

    @property
    def metrics(self) -> dict[str, float | None]:
        return self.summary.metrics

    def __repr__(self) -> str:                   # what pytest shows beside a failed `assert result.passed`
        return f"<RunResult {self.verdict} {self.out_dir}: {self.explain()}>"

    @property
    def verdict(self) -> str:
        return "PASSED" if self.passed else ("BROKEN" if self.broken else "FAILED")

    def explain(self) -> str:
        """One line per failing criterion (value, limit), or what broke the run."""
        lines = [f"run broke: {self.broken_detail}"] if self.broken else []
        lines += [c.describe() for c in self.failed_criteria]
        return "; ".join(lines) or "every criterion passed"
