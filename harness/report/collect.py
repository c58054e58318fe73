"""What the report's figures plot, gathered frame by frame from the scorer's joins in bounded memory:
envelopes of the per-pull and per-second series (harness.report.envelope) and the tail of the
last complete burst (the paper's Fig 8) kept exactly; closed-loop series in .control
(harness.report.collect_control)."""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from harness.recording.batch import RecordBatch
from harness.report.collect_control import ControlFigureData
from harness.report.envelope import Envelope
from harness.scoring import Derived
from harness.scoring.attitude_join import ARCSEC, nees3, nees6
from harness.scoring.commands import CommandTimeline
from harness.scoring.counts import BURST_GAP_S
from icd.messages import ATT_RESET, ATT_TRACKER_ONLY, FswSecond

TAIL_BEFORE_S, TAIL_AFTER_S = 3.5, 0.5      # the Fig 8 window around a burst's last anomaly
RECENT_S = 60.0                             # pull dt kept: a batch spans up to ~32 s
BURST_TAIL_MARGIN_S = 30.0                  # a burst ending closer than this to the run's end may be cut short
ATTITUDE_COLUMNS = {name: k for k, name in enumerate(
    ["bias_x", "bias_y", "bias_z", "bias_truth_x", "bias_truth_y", "bias_truth_z", "bias_sigma_x", "bias_sigma_y",
     "bias_sigma_z", "err_x", "err_y", "err_z", "err_sigma_x", "err_sigma_y", "err_sigma_z", "nees", "nees_attitude",
     "status", "accepted", "rejected", "innov_x", "innov_y", "innov_z", "chi2", "mis_x", "mis_y", "mis_z",
     "mis_truth_x", "mis_truth_y", "mis_truth_z", "reset", "tracker_only"])}


@dataclass
class _Tail:
    end: float
    met: np.ndarray = field(default_factory=lambda: np.zeros(0))
    dt: np.ndarray = field(default_factory=lambda: np.zeros(0))
    captured: bool = False


class FigureData:
    def __init__(self, start: float, span: float, t0: float, attitude_t0: float,
                 timeline: CommandTimeline | None = None) -> None:
        self.start, self.t0, self.attitude_t0 = start, t0, attitude_t0
        self.control = ControlFigureData(start, span, t0, timeline or CommandTimeline(start))
        self.pull_dt = Envelope(start, span)
        self.tag_error_ms = Envelope(start, span)
        self.rate_error = Envelope(start, span)
        self.messages = Envelope(start, span, 2, min_width=1.0)      # truth, FSW
        self.histogram = {"truth": Counter(), "FSW": Counter()}
        self.attitude = Envelope(start, span, len(ATTITUDE_COLUMNS), min_width=1.0)
        self.has_attitude = False
        self.rate_floor: float | None = None                          # set by the caller from the scorer
        self.last_met = start
        self._recent_met, self._recent_dt = np.zeros(0), np.zeros(0)       # the last RECENT_S of pull dt
        self._tails: list[_Tail] = []
        self._last_odd: float | None = None

    def add(self, b: RecordBatch, d: Derived) -> None:
        if d.frame is not None:
            j = d.frame
            self.pull_dt.add(j.pull_met, j.pull_dt_ms)
            self.tag_error_ms.add(j.tag_met, j.tag_error * 1e3)
            self.rate_error.add(j.rate_met, np.linalg.norm(j.rate_error, axis=1))
            self._burst_tail(j.pull_met, j.pull_dt_ms, j.pull_odd)
        if b.truths:
            seconds = np.array([t.second for t in b.truths], float)
            counts = np.array([t.messages_in_second for t in b.truths], float)
            self.messages.add(seconds, np.column_stack([counts, np.full(len(counts), np.nan)]))
            self.histogram["truth"].update(counts.astype(int).tolist())
        fsw = b.of_type(FswSecond)
        if fsw:
            self.messages.add([m.second for m in fsw], [[np.nan, m.messages] for m in fsw])
            self.histogram["FSW"].update(m.messages for m in fsw)
        rows = d.attitude
        if len(rows):
            self.has_attitude = True
            with np.errstate(invalid="ignore"):
                cov = rows["cov"]
                values = np.column_stack([
                    rows["bias"], rows["bias_truth"], np.sqrt(np.where(cov[:, 3:] > 0, cov[:, 3:], np.nan)),
                    rows["att_error"] / ARCSEC, np.sqrt(np.where(cov[:, :3] > 0, cov[:, :3], np.nan)) / ARCSEC,
                    nees6(rows), nees3(rows), rows["status"], rows["accepted"], rows["rejected"],
                    rows["innovation"] / ARCSEC, rows["chi2"], rows["misalignment"], rows["mis_truth"],
                    (rows["flags"] & ATT_RESET) != 0, (rows["flags"] & ATT_TRACKER_ONLY) != 0])
            self.attitude.add(rows["epoch"], values)
        self.control.add(b, d.control)

    def _burst_tail(self, met: np.ndarray, dt: np.ndarray, odd: np.ndarray) -> None:
        if len(met):
            self.last_met = float(met[-1])
            keep = self._recent_met >= self.last_met - RECENT_S
            self._recent_met = np.concatenate([self._recent_met[keep], met])
            self._recent_dt = np.concatenate([self._recent_dt[keep], dt])
        for t in met[odd].tolist():
            if self._last_odd is None or t - self._last_odd > BURST_GAP_S:
                self._tails = self._tails[-1:] + [_Tail(t)]
            self._tails[-1].end, self._tails[-1].captured = t, False
            self._last_odd = t
        for tail in self._tails:
            if not tail.captured and self.last_met >= tail.end + TAIL_AFTER_S:
                self._capture(tail)

    def _capture(self, tail: _Tail) -> None:
        sel = (self._recent_met >= tail.end - TAIL_BEFORE_S) & (self._recent_met <= tail.end + TAIL_AFTER_S)
        tail.met, tail.dt, tail.captured = self._recent_met[sel], self._recent_dt[sel], True

    def burst_tail(self) -> _Tail | None:
        """The last complete burst's tail: the last burst may still be going on at the end."""
        if not self._tails:
            return None
        tail = self._tails[-1]
        if len(self._tails) > 1 and tail.end > self.last_met - BURST_TAIL_MARGIN_S:
            tail = self._tails[-2]
        if not tail.captured:
            self._capture(tail)
        return tail

    def column(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.attitude.series(ATTITUDE_COLUMNS[name])
