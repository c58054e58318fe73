"""What the closed-loop figures plot, gathered batch by batch in bounded memory: envelopes of the
true spin rate (50 Hz) and the FSW's held rate (1 Hz), the true spin rate at full rate around the
first complete burst after the warm-up (BURST_HALF_S either side, kept exactly, as collect.py
keeps the burst tail), and the first scored burn's true and FSW dV."""
from __future__ import annotations

import math

import numpy as np

from harness.recording.batch import RecordBatch
from harness.report.envelope import Envelope
from harness.scoring.burn import CYCLE_S
from harness.scoring.commands import Burn, CommandTimeline
from harness.scoring.counts import BURST_GAP_S
from harness.scoring.control import control_rows
from icd.messages import CONTROL_CUT_OFF, FswControl

BURST_HALF_S = 300.0        # Figs 9 and 13 show a few hundred seconds about a burst
MAX_BURST_S = 1200.0        # a "burst" longer than this (odd pulls throughout) is cut here: bounded memory


class BurstWindow:
    """The true spin rate from BURST_HALF_S before the first burst starting after t0 to BURST_HALF_S
    after its last anomaly; bursts (with the ones nearby) as (first, last anomaly) spans."""

    def __init__(self, t0: float) -> None:
        self.t0 = t0
        self.met, self.rate = np.zeros(0), np.zeros(0)
        self.spans: list[list[float]] = []          # the last few bursts, [first, last anomaly]
        self.start: float | None = None             # the chosen burst's first and last anomaly
        self.end = math.nan
        self.complete = self.done = False

    def add(self, odd_met: np.ndarray, met: np.ndarray, rate: np.ndarray, now: float) -> None:
        for t in odd_met.tolist():
            if not self.spans or t - self.spans[-1][1] > BURST_GAP_S:
                if self.start is not None:
                    self.complete = True            # a later burst: ours is over
                self.spans = self.spans[-8:] + [[t, t]]
                if self.start is None and t >= self.t0:
                    self.start = t
            else:
                self.spans[-1][1] = t
            if self.start is not None and not self.complete:
                self.end = t
        if self.start is not None and now - self.end > BURST_GAP_S:
            self.complete = True
        if self.done:
            return
        m, r = np.concatenate([self.met, met]), np.concatenate([self.rate, rate])
        lo = (now if self.start is None else self.start) - BURST_HALF_S
        hi = self.end + BURST_HALF_S if self.complete else (now if self.start is None else self.start) + MAX_BURST_S
        keep = (m >= lo) & (m <= hi)
        self.met, self.rate = m[keep], r[keep]
        self.done = self.start is not None and now >= hi

    def shown_spans(self) -> list[tuple[float, float]]:
        if not len(self.met):
            return []
        a, b = self.met[0], self.met[-1]
        return [(s, e) for s, e in self.spans if e >= a and s <= b]


class BurnSeries:
    """True |dV| since the command (column 0, 50 Hz) and the FSW's dv (column 1, per frame)."""

    def __init__(self, burn: Burn) -> None:
        self.burn = burn
        self.env = Envelope(burn.met - 5.0, burn.until - burn.met + 10.0, 2, min_width=CYCLE_S)
        self.dv0: np.ndarray | None = None
        self.cutoff_met = math.nan

    def add(self, rows: np.ndarray, controls: list[FswControl]) -> None:
        met, dv = rows["met"], rows["dv"]
        before = np.flatnonzero(met <= self.burn.met)
        if len(before):
            self.dv0 = dv[before[-1]]
        elif self.dv0 is None and len(met):
            self.dv0 = dv[0]
        sel = (met > self.burn.met) & (met <= self.burn.until)
        if self.dv0 is not None and sel.any():
            true = np.linalg.norm(dv[sel] - self.dv0, axis=1)
            self.env.add(met[sel], np.column_stack([true, np.full(len(true), np.nan)]))
        mine = [c for c in controls if self.burn.met < c.second + 1 <= self.burn.until]
        if mine:
            self.env.add([c.second + 1.0 for c in mine], [[np.nan, c.dv] for c in mine])
        for c in mine:
            if math.isnan(self.cutoff_met) and ((c.flags & CONTROL_CUT_OFF) or math.isfinite(c.cutoff_met)):
                self.cutoff_met = c.cutoff_met if math.isfinite(c.cutoff_met) else c.second + 1.0


class ControlFigureData:
    def __init__(self, start: float, span: float, t0: float, timeline: CommandTimeline) -> None:
        self.start, self.t0, self.timeline = start, t0, timeline
        self.seen = False
        self.spin = Envelope(start, span)
        self.fsw_rate = Envelope(start, span, min_width=1.0)
        self.burst = BurstWindow(t0)
        first = timeline.first_burn(t0)
        self.burn = BurnSeries(first) if first is not None else None

    def add(self, b: RecordBatch, rows: np.ndarray | None) -> None:
        rows = control_rows(b) if rows is None else rows
        if not len(rows):
            return
        self.seen = True
        met, rate = rows["met"], np.degrees(rows["rate"][:, 1])
        self.spin.add(met, rate)
        controls = b.of_type(FswControl)
        if controls:
            self.fsw_rate.add([c.second + 0.5 for c in controls], [np.degrees(c.rate[1]) for c in controls])
        odd = b.pull_met[b.pull_stale | (b.pull_skipped > 0)] if len(b.pull_met) else np.zeros(0)
        self.burst.add(np.sort(odd), met, rate, float(met[-1]))
        if self.burn is not None:
            self.burn.add(rows, controls)
