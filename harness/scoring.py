"""Scoring: a recorded run (RunData) and the profile's criteria -> Summary.

Metrics are computed after the warm-up window, MET >= start + warmup_s, where start is the
run's start_met (metadata) or the first truth pull. A criterion whose metric is missing (None:
the run holds no data for it) fails, and its name says so. A run is broken when it recorded
fsw_crash / link_dead / interrupted, or did not stop cleanly; a broken run never passes.

Metrics (criteria name them; None = missing). Timing (score_timing; after warm-up):
  time_tag_error_rms_ms, time_tag_error_max_ms (max |error|), time_tag_samples;
  rate_error_rms_deg_s (RMS of the error-vector norm), rate_error_max_deg_s (max norm),
  rate_samples, rate_noise_floor_deg_s (median norm, at least one gyro count per 10 ms),
  rate_spikes (norms above 5x the floor).
Interface (score_counts; after warm-up): stale_truth, stale_detected, stale_missed
  (max(truth - detected, 0)), stale_miscount (|detected - truth|), the same four for skipped_,
  rejected_samples, samples_missing (pulls with no FswSample), messages_per_second and
  messages_per_second_fsw (histograms {"99": n, ...}), messages_per_second_min/_max (truth),
  messages_per_second_mismatch (seconds where the FSW's count differs from truth),
  bursts, burst_spacing_s (truth), drift_ppm_final (FSW), drift_ppm_truth, drift_ppm_error.
Link (whole run): frames_corrupted, frames_lost (FSW-reported), frames_corrupted_injected,
  frames_dropped_injected, frames_duplicated_injected, frames_garbage_injected,
  frames_corrupted_missed (max(injected corrupt - reported, 0)).
Pacing: realtime_factor (sim s / wall s), pacing_jitter_ms (std of the pull lag) and
  pacing_lag_max_ms (realtime only), fsw_latency_ms_p50/_p99 (SYNC -> ACK wall time).
Also: warmup_s, scored_from_met.
Attitude (score_attitude; only when the FSW published /fsw/attitude, else absent): after the
attitude warm-up (profile [scoring] attitude_warmup_s, default warmup_s): attitude and bias errors,
NEES / NIS with their chi-square intervals, tracker acceptance, status and modes, misalignment;
plus attitude_warmup_s, attitude_scored_from_met.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np

from harness import score_attitude, score_counts, score_timing
from harness.attitude_series import load_attitude_series
from harness.profile import Criterion, ProfileError, parse_profile
from harness.run_data import RunData, load_run  # noqa: F401  (load_run re-exported: ARCHITECTURE.md)

BREAKING_EVENTS = ("fsw_crash", "link_dead", "interrupted")


@dataclass
class CriterionResult:
    name: str
    value: float | None
    limit: float
    passed: bool


@dataclass
class Summary:
    passed: bool
    profile: str
    fsw: str
    link: str
    clock: str
    seed: int | None
    sim_seconds: float
    wall_seconds: float | None
    criteria: list[CriterionResult] = field(default_factory=list)
    metrics: dict = field(default_factory=dict)
    broken: str | None = None

    def to_dict(self) -> dict:
        """JSON-safe (non-finite floats -> None), keys as in summary.json."""
        return _json_safe(asdict(self))


def _json_safe(value):
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


json_safe = _json_safe      # public name for other report writers (harness.ensemble)


def run_start(run: RunData) -> float:
    start = run.metadata.get("start_met")
    if start not in (None, ""):
        return float(start)
    pulls = run.table("/truth/pull")
    return float(np.floor(pulls["met"].min())) if len(pulls) else 0.0


def timing_metrics(run: RunData, t0: float) -> dict:
    join = score_timing.join_samples(run)
    _, tag_err = score_timing.time_tag_errors(run, t0, join)
    _, rate_err = score_timing.rate_errors(run, t0, join)
    norm = np.linalg.norm(rate_err, axis=1)
    floor = score_timing.rate_noise_floor(norm)
    has_tags, has_rates = len(tag_err) > 0, len(norm) > 0
    return {
        "time_tag_samples": int(len(tag_err)),
        "time_tag_error_rms_ms": float(np.sqrt(np.mean(tag_err ** 2)) * 1e3) if has_tags else None,
        "time_tag_error_max_ms": float(np.max(np.abs(tag_err)) * 1e3) if has_tags else None,
        "rate_samples": int(len(norm)),
        "rate_error_rms_deg_s": float(np.sqrt(np.mean(norm ** 2))) if has_rates else None,
        "rate_error_max_deg_s": float(np.max(norm)) if has_rates else None,
        "rate_noise_floor_deg_s": floor if has_rates else None,
        "rate_spikes": int(np.sum(norm > score_timing.SPIKE_FACTOR * floor)) if has_rates else None,
    }


def evaluate(criteria: Sequence[Criterion], metrics: dict) -> list[CriterionResult]:
    results = []
    for c in criteria:
        value = metrics.get(c.metric)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            results.append(CriterionResult(c.label, float(value), c.limit, bool(c.passes(value))))
        else:
            why = "missing" if value is None else "not a finite number"
            results.append(CriterionResult(f"{c.label} (metric '{c.metric}' {why})", None, c.limit, False))
    return results


def broken_reason(run: RunData) -> str | None:
    events = run.table("/run/events")
    kinds = events["kind"].tolist() if len(events) else []
    for row, kind in enumerate(kinds):
        if kind in BREAKING_EVENTS:
            return _describe(kind, event_details(events, row))
    if not run.complete:
        return "incomplete recording: no MCAP footer (the harness was killed?)"
    if "stopped" not in kinds:
        return "incomplete run: no 'stopped' event"
    return None


def event_details(events, row: int) -> dict:
    details = events["details"][row] if "details" in events else None
    return details if isinstance(details, dict) else {}


def _describe(kind: str, detail: dict) -> str:
    if kind == "fsw_crash":
        return f"fsw_crash: exit {detail.get('exit_code')}"
    shown = {k: v for k, v in detail.items() if k != "stderr"}
    return kind + (": " + ", ".join(f"{k} {v}" for k, v in shown.items()) if shown else "")


def _info(run: RunData, info: dict | None) -> dict:
    meta = {**run.metadata, **(info or {})}
    seed = meta.get("seed")
    try:
        seed = int(seed) if seed not in (None, "") else None
    except (TypeError, ValueError):
        seed = None
    return {"profile": str(meta.get("profile_name", meta.get("profile", ""))), "fsw": str(meta.get("fsw", "")),
            "link": str(meta.get("link", "")), "clock": str(meta.get("clock", "")), "seed": seed}


def recorded_attitude_warmup(run: RunData) -> float | None:
    """[scoring] attitude_warmup_s of the profile recorded with the run (None if absent)."""
    try:
        return parse_profile(run.metadata.get("profile_text", ""), "recording").scoring.attitude_warmup_s
    except ProfileError:
        return None


def attitude_metrics(run: RunData, start: float, warmup_s: float, attitude_warmup_s: float | None) -> dict:
    if not run.has("/fsw/attitude"):
        return {}
    warm = attitude_warmup_s if attitude_warmup_s is not None else recorded_attitude_warmup(run)
    warm = warmup_s if warm is None else warm
    out = {"attitude_warmup_s": warm, "attitude_scored_from_met": start + warm}
    out.update(score_attitude.attitude_metrics(load_attitude_series(run), start + warm))
    return out


def score(run: RunData, criteria: Sequence[Criterion] = (), warmup_s: float = 0.0, *,
          wall_seconds: float | None = None, info: dict | None = None,
          attitude_warmup_s: float | None = None) -> Summary:
    """info overrides the metadata's profile_name / fsw / link / clock / seed; attitude_warmup_s
    None: the recorded profile's [scoring] attitude_warmup_s, else warmup_s."""
    t0 = run_start(run) + warmup_s
    sim_seconds = float(len(run.table("/truth/second")))
    wall = score_counts.wall_span(run) if wall_seconds is None else wall_seconds
    metrics = {"warmup_s": warmup_s, "scored_from_met": t0}
    metrics.update(timing_metrics(run, t0))
    metrics.update(score_counts.interface_counts(run, t0))
    metrics.update(score_counts.message_counts(run, t0))
    metrics.update(score_counts.link_counts(run))
    metrics.update(score_counts.burst_counts(run, t0))
    metrics.update(score_counts.drift_metrics(run, t0))
    metrics.update(score_counts.realtime_metrics(run, sim_seconds, wall))
    metrics.update(attitude_metrics(run, run_start(run), warmup_s, attitude_warmup_s))
    results = evaluate(criteria, metrics)
    broken = broken_reason(run)
    passed = broken is None and all(r.passed for r in results)
    return Summary(passed, **_info(run, info), sim_seconds=sim_seconds, wall_seconds=wall,
                   criteria=results, metrics=metrics, broken=broken)
