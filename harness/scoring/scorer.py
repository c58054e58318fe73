"""The streaming scorer: fed batches of consecutive SecondRecords (live during a run, or from the
recording in `hil report`), it holds bounded state whatever the run's length and gives the same
Summary either way.

Metrics are computed after the warm-up window, MET >= start + warmup_s, where start is the run's
start_met. A criterion whose metric is missing (None: the run holds no data for it) fails, and
its name says so. A broken run never passes. Metric definitions: harness.scoring.timing,
.counts and .attitude (attitude metrics after [scoring] attitude_warmup_s, default warmup_s,
and only when the FSW published FSW_ATTITUDE), .control and .burn (closed-loop runs only).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from harness.profile import ClosedLoopSection, Command, Criterion
from harness.recording import Event
from harness.recording.batch import RecordBatch
from harness.scoring.attitude import AttitudeScore
from harness.scoring.attitude_join import AttitudeJoiner
from harness.scoring.commands import CommandTimeline
from harness.scoring.control import ControlScore, control_rows
from harness.scoring.counts import BurstScore, DriftScore, InterfaceScore, LinkScore, PacingScore
from harness.scoring.faults import InjectedFault
from harness.scoring.notes import CalibrationGap, notes
from harness.scoring.joins import FrameJoin, TruthJoiner
from harness.scoring.summary import Summary, broken_reason, evaluate
from harness.scoring.timing import TimingScore


@dataclass
class ScoringSetup:
    """What scoring needs before the first frame: the start, the warm-ups, the criteria, labels."""
    start_met: float
    warmup_s: float = 0.0
    attitude_warmup_s: float | None = None
    criteria: Sequence[Criterion] = ()
    profile: str = ""
    fsw: str = ""
    link: str = ""
    clock: str = ""
    seed: int | None = None
    faults: Sequence[InjectedFault] = ()     # what the profile injects (harness.scoring.faults)
    calibration: CalibrationGap | None = None   # loaded gyro calibration vs the true errors
    closed_loop: ClosedLoopSection | None = None  # the profile's [closed_loop] (the EA spin command)
    commands: Sequence[Command] = ()              # its ground-command timeline


@dataclass
class Derived:
    """What scoring derived from one batch: the report's figures plot the same numbers."""
    frame: FrameJoin | None
    attitude: np.ndarray                   # harness.scoring.attitude_join.ROW rows
    control: np.ndarray | None = None      # TRUTH_CONTROL rows of the batch (closed loop)


def cpu_metrics(events: list[Event], sim_seconds: int) -> dict:
    """CPU per simulated second of each process, from FSW ready to STOP (start-up and reports left out)."""
    ready = [e.details for e in events if e.kind == "fsw_ready"]
    stop = [e.details for e in events if e.kind == "stopped"]
    out = {}
    for who in ("harness", "fsw"):
        a, b = (x[-1].get(f"{who}_cpu_s") if x else None for x in (ready, stop))
        out[f"{who}_cpu_ms_per_s"] = 1e3 * (b - a) / sim_seconds if a is not None and b is not None and sim_seconds else None
    return out


class Scorer:
    def __init__(self, setup: ScoringSetup) -> None:
        self.setup = setup
        self.t0 = setup.start_met + setup.warmup_s
        warm = setup.warmup_s if setup.attitude_warmup_s is None else setup.attitude_warmup_s
        self.attitude_warmup_s = warm
        self.truth, self.att_join = TruthJoiner(), AttitudeJoiner()
        self.timing, self.interface = TimingScore(self.t0), InterfaceScore(self.t0)
        self.link, self.bursts, self.drift = LinkScore(), BurstScore(self.t0), DriftScore(self.t0)
        self.pacing = PacingScore()
        self.attitude = AttitudeScore(setup.start_met + warm)
        self.timeline = CommandTimeline(setup.start_met, setup.closed_loop, setup.commands)
        self.control = ControlScore(self.t0, self.timeline)
        self.sim_seconds = 0
        self.wall_first = self.wall_last = math.nan

    def add(self, b: RecordBatch) -> Derived:
        frame = self.truth.add(b)
        self.sim_seconds += len(b.truths)
        if frame is not None:
            self.timing.add(frame)
            self.bursts.add(frame)
        self.interface.add(b, frame)
        self.link.add(b)
        self.drift.add(b)
        self.pacing.add(b.pacing)
        rows = self.att_join.add(b)
        self.attitude.add(rows)
        ctl = control_rows(b)
        self.control.add(b, ctl, rows)
        first, last = b.wall_span                # wall span: first to last frame across the bus
        self.wall_first, self.wall_last = float(np.fmin(self.wall_first, first)), float(np.fmax(self.wall_last, last))
        return Derived(frame, rows, ctl)

    @property
    def wall_seconds(self) -> float | None:
        span = self.wall_last - self.wall_first
        return float(span) if math.isfinite(span) else None

    def metrics(self) -> dict:
        self.interface.finish(self.truth.finish())
        m = {"warmup_s": self.setup.warmup_s, "scored_from_met": self.t0}
        for part in (self.timing.metrics(), self.interface.metrics(), self.link.metrics(), self.bursts.metrics(),
                     self.drift.metrics(), self.pacing.metrics(float(self.sim_seconds), self.wall_seconds)):
            m.update(part)
        attitude = self.attitude.metrics()
        if attitude:
            m.update({"attitude_warmup_s": self.attitude_warmup_s,
                      "attitude_scored_from_met": self.setup.start_met + self.attitude_warmup_s, **attitude})
        m.update(self.control.metrics())          # empty for an open-loop run
        return m

    def summary(self, events: list[Event], complete: bool) -> Summary:
        """Call once, after the last frame."""
        metrics = self.metrics()
        exits = [e.details.get("peak_rss_kb") for e in events if e.kind == "fsw_exit"]
        metrics["fsw_peak_rss_mb"] = exits[-1] / 1024 if exits and exits[-1] else None
        metrics.update(cpu_metrics(events, self.sim_seconds))
        if self.setup.calibration is not None:
            metrics.update(self.setup.calibration.metrics())
        results = evaluate(self.setup.criteria, metrics)
        broken = broken_reason(events, complete)
        s = self.setup
        return Summary(broken is None and all(r.passed for r in results), s.profile, s.fsw, s.link, s.clock, s.seed,
                       float(self.sim_seconds), self.wall_seconds, results, metrics, broken,
                       [f.row(metrics) for f in s.faults], notes(metrics, s.criteria, s.calibration))
