"""Closed-loop metrics, streamed (only for runs whose truth carries control rows; else none at all).

Scored: control cycles ending after MET t0 (the IMU warm-up; the cycle ending at t0 belongs to
the second before it). "EA cycles": those inside the command timeline's EA windows (harness.scoring.commands). Spin rate w: true body rate about +Y,
deg/s; the command c is [closed_loop] ea_spin_deg_s; s = sign(c) (+1 for c = 0).
  control_cycles                      scored cycles
  wheel_commands_missing              scored cycles no WHEEL_CMD (second, cycle) answered
  spin_rate_dip_max_deg_s             max over EA cycles of s (c - w): positive = slower than commanded
  spin_rate_trend_deg_s_per_h         least-squares slope of w against MET (per hour), EA cycles
                                      in [t0, first bias_estimation = false command or end)
  spin_rate_offset_mean_deg_s         mean of w - c over the same cycles: the level the spin holds
                                      (negative = slower than commanded on average)
  bias_estimate_trend_deg_h_per_h     the same of FSW_ATTITUDE bias y (deg/h) against its epoch
  spin_rate_after_command_mean_deg_s  mean w over EA cycles from RECOVERY_S after that command
  bias_estimate_after_command_deg_h   mean bias y over the same window (only with that command)
  pointing_error_max_deg              max truth sun_error over EA cycles
  wheel_momentum_max_nms              max |truth wheel_momentum| over scored cycles (any mode)
and the burn's (harness.scoring.burn) when the profile commands a TCM.
"""
from __future__ import annotations

import math

import numpy as np

from harness.recording.batch import RecordBatch, cat_records
from harness.recording.layout import TRUTH_CONTROL
from harness.scoring.burn import BurnScore
from harness.scoring.commands import CommandTimeline
from harness.scoring.stats import LinearTrend
from icd.messages import CONTROL_HZ, FswControl

PENDING_S = 64            # a cycle waits this many seconds for its WHEEL_CMD before it counts as missing
SECONDS_PER_HOUR = 3600.0


def control_rows(b: RecordBatch) -> np.ndarray:
    """The batch's TRUTH_CONTROL rows, in time order (empty for open-loop frames)."""
    parts = [t.control for t in b.truths if t.control is not None and len(t.control)]
    return cat_records(parts) if parts else np.zeros(0, TRUTH_CONTROL.dtype)


class _Mean:
    def __init__(self) -> None:
        self.n, self.total = 0, 0.0

    def add(self, x: np.ndarray) -> None:
        x = x[np.isfinite(x)]
        self.n, self.total = self.n + len(x), self.total + float(x.sum())

    def value(self) -> float | None:
        return self.total / self.n if self.n else None


def _max(current: float, x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return max(current, float(x.max())) if len(x) else current


class ControlScore:
    def __init__(self, t0: float, timeline: CommandTimeline) -> None:
        self.t0, self.timeline = t0, timeline
        self.cmd = timeline.ea_spin_deg_s
        self.sign = 1.0 if self.cmd >= 0 else -1.0
        self.seen = False
        self.cycles = self.missing = 0
        self._need: set[int] = set()        # keys (second * CONTROL_HZ + cycle) of scored cycles not yet answered
        self._answered: set[int] = set()    # keys answered before their truth came in
        self.dip = self.pointing = self.momentum = -math.inf
        self.spin_trend, self.bias_trend = LinearTrend(1), LinearTrend(1)
        self.spin_after, self.bias_after, self.spin_offset = _Mean(), _Mean(), _Mean()
        self.burn = BurnScore(timeline.first_burn(t0))

    def add(self, b: RecordBatch, rows: np.ndarray, attitude: np.ndarray) -> None:
        """rows: control_rows(b); attitude: harness.scoring.attitude_join.ROW rows of the batch."""
        self._wheel_commands(b)
        if not len(rows):
            return
        self.seen = True
        met = rows["met"]
        scored = met > self.t0
        ea = scored & self.timeline.in_ea(met)
        w = np.degrees(rows["rate"][:, 1])
        self.cycles += int(scored.sum())
        self.dip = _max(self.dip, self.sign * (self.cmd - w[ea]))
        self.pointing = _max(self.pointing, rows["sun_error"][ea])
        self.momentum = _max(self.momentum, np.linalg.norm(rows["wheel_momentum"][scored], axis=1))
        trend = ea & (met < self.timeline.trend_until())
        offset = w[trend] - self.cmd
        self.spin_trend.add(met[trend], offset)          # the offset, not w: better conditioned sums
        self.spin_offset.add(offset)
        after = self.timeline.recovery_from()
        if after is not None:
            self.spin_after.add(w[ea & (met >= after)])
        self.burn.add(rows, b.of_type(FswControl))
        if len(attitude):
            epoch, bias = attitude["epoch"], attitude["bias"][:, 1]
            ok = (epoch >= self.t0) & np.isfinite(bias)
            win = ok & (epoch < self.timeline.trend_until())
            self.bias_trend.add(epoch[win], bias[win])
            if after is not None:
                self.bias_after.add(bias[ok & (epoch >= after)])

    def _wheel_commands(self, b: RecordBatch) -> None:
        newest = None
        for r in b.records:
            if len(r.wheel_cmds):
                keys = r.wheel_cmds["second"].astype(np.int64) * CONTROL_HZ + r.wheel_cmds["cycle"]
                self._answered.update(keys.tolist())
            t = r.truth
            if t is not None and t.control is not None:
                k = np.flatnonzero(t.control["met"] > self.t0)
                self._need.update((int(t.second) * CONTROL_HZ + k).tolist())
                newest = int(t.second)
        matched = self._need & self._answered
        self._need -= matched
        self._answered -= matched
        if newest is not None:                         # overdue: counted, then forgotten (bounded sets)
            limit = (newest - PENDING_S) * CONTROL_HZ
            overdue = {k for k in self._need if k < limit}
            self.missing += len(overdue)
            self._need -= overdue
            self._answered = {k for k in self._answered if k >= limit}

    @staticmethod
    def _per_hour(trend: LinearTrend) -> float | None:
        slope = trend.slope()
        return float(slope[0]) * SECONDS_PER_HOUR if slope is not None else None

    def metrics(self) -> dict:
        if not self.seen:
            return {}
        finite = (lambda v: v if math.isfinite(v) else None)
        m = {"control_cycles": self.cycles, "wheel_commands_missing": self.missing + len(self._need),
             "spin_rate_dip_max_deg_s": finite(self.dip),
             "spin_rate_trend_deg_s_per_h": self._per_hour(self.spin_trend),
             "spin_rate_offset_mean_deg_s": self.spin_offset.value(),
             "bias_estimate_trend_deg_h_per_h": self._per_hour(self.bias_trend),
             "pointing_error_max_deg": finite(self.pointing), "wheel_momentum_max_nms": finite(self.momentum)}
        if self.timeline.bias_off_met is not None:
            m.update({"spin_rate_after_command_mean_deg_s": self.spin_after.value(),
                      "bias_estimate_after_command_deg_h": self.bias_after.value()})
        if self.timeline.has_burn_command:
            m.update(self.burn.metrics())
        return m
