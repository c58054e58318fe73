"""Counting metrics, streamed: stale/skipped truth vs FSW counters, messages per second, link
faults, timing bursts, clock drift and pacing. Each returns a dict of metric -> value (None where
the run holds no data for it, which makes a criterion on it fail as missing).

Windows: truth counts and the FSW's cumulative counters (FswSecond.stale/skipped/rejected) cover
the scoring window (MET >= t0): the FSW value is its last one minus the one it had at the end of
the last second before t0. Link counters (injected and FSW-reported frame faults) cover the
whole run, since a fault injected during warm-up is still one the FSW had to catch.
  stale_truth, stale_detected, stale_missed (max(truth - detected, 0)), stale_miscount
  (|detected - truth|), the same four for skipped_, rejected_samples, samples_missing (pulls with
  no FswSample); messages_per_second and messages_per_second_fsw ({"99": n, ...}),
  messages_per_second_min/_max (truth), messages_per_second_mismatch (seconds where the FSW's
  count differs from truth); bursts, burst_spacing_s (truth); drift_ppm_final (FSW),
  drift_ppm_truth, drift_ppm_error; frames_corrupted, frames_lost (FSW-reported),
  frames_corrupted_injected, frames_dropped_injected, frames_duplicated_injected,
  frames_garbage_injected, frames_corrupted_missed (max(injected corrupt - reported, 0));
  realtime_factor (sim s / wall s), pacing_jitter_ms (std of the pull lag) and pacing_lag_max_ms
  (realtime only), fsw_latency_ms_p50/_p99 (SYNC sent -> ACK received, wall).
"""
from __future__ import annotations

import math
from collections import Counter

import numpy as np

from harness.recording.batch import RecordBatch
from harness.recording.records import FAULTS
from harness.scoring.joins import FrameJoin
from harness.scoring.stats import LogHistogram
from icd.messages import FswSecond

PENDING = 64          # frames a truth second waits for the FSW's count of it
BURST_GAP_S = 50.0     # anomalies closer than this belong to one burst (bursts: ~27 s, ~200 s apart)


def _histogram(counter: Counter) -> dict[str, int] | None:
    return {str(k): int(v) for k, v in sorted(counter.items())} if counter else None


class InterfaceScore:
    """Stale/skipped/rejected counts against truth, missing samples, messages per second."""

    def __init__(self, t0: float) -> None:
        self.t0, self.first_second = t0, math.floor(t0)
        self.stale = self.skipped = self.missing = 0
        self.any_truth = False
        self.fsw_before: dict[str, int] = {}      # the FSW's counters at its last second before t0
        self.fsw_last: dict[str, int] = {}
        self.truth_counts: Counter = Counter()
        self.fsw_counts: Counter = Counter()
        self.mismatch = 0
        self._fsw_by_second: dict[int, int] = {}
        self._truth_pending: list[tuple[int, int]] = []    # (second, messages) awaiting the FSW's count

    def add(self, b: RecordBatch, j: FrameJoin | None) -> None:
        if b.truths:
            self.any_truth = True
            window = b.pull_met >= self.t0
            self.stale += int(np.sum(b.pull_stale[window]))
            self.skipped += int(np.sum(b.pull_skipped[window]))
        if j is not None:
            self.missing += int(np.sum(j.unanswered >= self.t0))
        for r in b.records:
            for m in r.of_type(FswSecond):
                counters = {"stale": m.stale, "skipped": m.skipped, "rejected": m.rejected}
                if m.second >= self.first_second:
                    self.fsw_last = counters
                    self.fsw_counts[m.messages] += 1
                    self._fsw_by_second[m.second] = m.messages
                else:
                    self.fsw_before = counters
            t = r.truth
            if t is not None and t.second >= self.first_second:
                self.truth_counts[t.messages_in_second] += 1
                self._truth_pending.append((t.second, t.messages_in_second))
        self._match()

    def _match(self, final: bool = False) -> None:
        """A truth second is compared once the FSW's count for it is in, or once it is long overdue
        (PENDING frames later, or at the end): then it counts as a mismatch."""
        keep = []
        for k, (second, messages) in enumerate(self._truth_pending):
            overdue = final or len(self._truth_pending) - k > PENDING
            if second in self._fsw_by_second or overdue:
                self.mismatch += self._fsw_by_second.get(second, -1) != messages
            else:
                keep.append((second, messages))
        self._truth_pending = keep
        if len(self._fsw_by_second) > 2 * PENDING:     # counts for seconds the truth has passed
            newest = max(self._fsw_by_second)
            self._fsw_by_second = {s: v for s, v in self._fsw_by_second.items() if s > newest - PENDING}

    def finish(self, missing_tail: np.ndarray) -> None:
        self.missing += int(np.sum(missing_tail >= self.t0))
        self._match(final=True)

    def _delta(self, name: str) -> int | None:
        if not self.fsw_last:
            return None
        return int(self.fsw_last[name]) - int(self.fsw_before.get(name, 0))

    def metrics(self) -> dict:
        out = {"stale_truth": self.stale if self.any_truth else None,
               "skipped_truth": self.skipped if self.any_truth else None}
        for name in ("stale", "skipped"):
            truth, detected = out[f"{name}_truth"], self._delta(name)
            both = truth is not None and detected is not None
            out[f"{name}_detected"] = detected
            out[f"{name}_missed"] = max(truth - detected, 0) if both else None
            out[f"{name}_miscount"] = abs(detected - truth) if both else None
        out["rejected_samples"] = self._delta("rejected")
        out["samples_missing"] = self.missing if self.any_truth else None
        has_t, has_f = bool(self.truth_counts), bool(self.fsw_counts)
        out.update({"messages_per_second": _histogram(self.truth_counts),
                    "messages_per_second_fsw": _histogram(self.fsw_counts),
                    "messages_per_second_min": min(self.truth_counts) if has_t else None,
                    "messages_per_second_max": max(self.truth_counts) if has_t else None,
                    "messages_per_second_mismatch": self.mismatch if has_t and has_f else None})
        return out


class LinkScore:
    """Injected faults (downlink frames) against what the FSW reported, over the whole run."""

    def __init__(self) -> None:
        self.faults: Counter = Counter()
        self.last: FswSecond | None = None

    def add(self, b: RecordBatch) -> None:
        counts = np.bincount(b.down_fault, minlength=len(FAULTS))
        self.faults.update({name: int(n) for name, n in zip(FAULTS[1:], counts[1:]) if n})
        seconds = b.of_type(FswSecond)
        if seconds:
            self.last = seconds[-1]

    def metrics(self) -> dict:
        reported = None if self.last is None else int(self.last.frames_corrupted)
        return {"frames_corrupted": reported, "frames_lost": None if self.last is None else int(self.last.frames_lost),
                "frames_corrupted_injected": self.faults["corrupt"], "frames_dropped_injected": self.faults["drop"],
                "frames_duplicated_injected": self.faults["duplicate"], "frames_garbage_injected": self.faults["garbage"],
                "frames_corrupted_missed": None if reported is None else max(self.faults["corrupt"] - reported, 0)}


class BurstScore:
    """Bursts: clusters of stale/skip pulls (truth) separated by more than BURST_GAP_S."""

    def __init__(self, t0: float) -> None:
        self.t0 = t0
        self.any_truth = False
        self.count, self.first, self.last_start, self.last_odd = 0, None, None, None

    def add(self, j: FrameJoin) -> None:
        self.any_truth = True
        for met in j.pull_met[j.pull_odd & (j.pull_met >= self.t0)].tolist():
            if self.last_odd is None or met - self.last_odd > BURST_GAP_S:
                self.count += 1
                self.first = met if self.first is None else self.first
                self.last_start = met
            self.last_odd = met

    def metrics(self) -> dict:
        if not self.any_truth:
            return {"bursts": None, "burst_spacing_s": None}
        spacing = (self.last_start - self.first) / (self.count - 1) if self.count >= 2 else None
        return {"bursts": self.count, "burst_spacing_s": spacing}


class DriftScore:
    """The FSW's last drift estimate against the truth's mean IMU clock rate over the window."""

    def __init__(self, t0: float) -> None:
        self.t0 = t0
        self.first: tuple[float, float] | None = None
        self.last: tuple[float, float] | None = None
        self.final = math.nan

    def add(self, b: RecordBatch) -> None:
        met, tau = b.msg_sample_met, b.msg_imu_clock
        sel = np.flatnonzero(met >= self.t0)
        if len(sel):
            self.first = self.first or (float(met[sel[0]]), float(tau[sel[0]]))
            self.last = (float(met[sel[-1]]), float(tau[sel[-1]]))
        seconds = b.of_type(FswSecond)
        if seconds:
            self.final = float(seconds[-1].drift_ppm)

    def metrics(self) -> dict:
        final = self.final if math.isfinite(self.final) else None
        truth = None
        if self.first and self.last and self.last[0] > self.first[0]:
            truth = ((self.last[1] - self.first[1]) / (self.last[0] - self.first[0]) - 1.0) * 1e6
        return {"drift_ppm_final": final, "drift_ppm_truth": truth,
                "drift_ppm_error": abs(final - truth) if final is not None and truth is not None else None}


class PacingScore:
    """Real-time factor, pacing lag (realtime) and the FSW's SYNC -> ACK latency (both clocks)."""

    def __init__(self) -> None:
        self.lag_n, self.lag_sum, self.lag_sq, self.lag_max = 0, 0.0, 0.0, -math.inf
        self.latency = LogHistogram()

    def add(self, pacing: np.ndarray) -> None:
        lag = pacing["wall_lag"][np.isfinite(pacing["wall_lag"])]
        if len(lag):
            self.lag_n += len(lag)
            self.lag_sum += float(lag.sum())
            self.lag_sq += float(lag @ lag)
            self.lag_max = max(self.lag_max, float(lag.max()))
        self.latency.add(pacing["fsw_latency"][np.isfinite(pacing["fsw_latency"])])

    def metrics(self, sim_seconds: float, wall_seconds: float | None) -> dict:
        jitter = None
        if self.lag_n:
            mean = self.lag_sum / self.lag_n
            jitter = math.sqrt(max(self.lag_sq / self.lag_n - mean * mean, 0.0)) * 1e3
        p50, p99 = self.latency.quantile(0.5), self.latency.quantile(0.99)
        return {"realtime_factor": sim_seconds / wall_seconds if wall_seconds else None,
                "pacing_jitter_ms": jitter, "pacing_lag_max_ms": self.lag_max * 1e3 if self.lag_n else None,
                "fsw_latency_ms_p50": p50 * 1e3 if p50 is not None else None,
                "fsw_latency_ms_p99": p99 * 1e3 if p99 is not None else None}
