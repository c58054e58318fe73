"""Counting metrics: stale/skipped truth vs FSW counters, messages per second, link faults,
timing bursts, clock drift and real-time pacing. All return plain dicts of metric -> value
(None where the run holds no data for it, which makes a criterion on it fail as missing).

Windows: truth counts and the FSW's cumulative counters (FswSecond.stale/skipped/rejected)
cover the scoring window (MET >= t0): the FSW value is its last one minus the one it had at the
end of the last second before t0. Link counters (injected and FSW-reported frame faults) cover
the whole run, since a fault injected during warm-up is still one the FSW had to catch.
"""
from __future__ import annotations

from collections import Counter

import numpy as np

from harness.run_data import RunData

BURST_GAP_S = 50.0     # anomalies closer than this belong to one burst (bursts: ~27 s, ~200 s apart)


def _histogram(values: np.ndarray) -> dict[str, int]:
    return {str(k): int(v) for k, v in sorted(Counter(np.asarray(values, int).tolist()).items())}


def _fsw_delta(seconds, name: str, t0: float) -> int | None:
    after = seconds["second"] >= np.floor(t0)
    if len(seconds) == 0 or not after.any():
        return None
    before = ~after
    base = int(seconds[name][before][-1]) if before.any() else 0
    return int(seconds[name][after][-1]) - base


def interface_counts(run: RunData, t0: float) -> dict:
    pulls, fsw = run.table("/truth/pull"), run.table("/fsw/second")
    window = pulls["met"] >= t0 if len(pulls) else np.zeros(0, bool)
    out = {"stale_truth": int(pulls["stale"][window].sum()) if len(pulls) else None,
           "skipped_truth": int(pulls["skipped"][window].sum()) if len(pulls) else None}
    for name in ("stale", "skipped"):
        out[f"{name}_detected"] = _fsw_delta(fsw, name, t0)
        truth, detected = out[f"{name}_truth"], out[f"{name}_detected"]
        both = truth is not None and detected is not None
        out[f"{name}_missed"] = max(truth - detected, 0) if both else None
        out[f"{name}_miscount"] = abs(detected - truth) if both else None
    out["rejected_samples"] = _fsw_delta(fsw, "rejected", t0)
    seq = set(run.table("/fsw/sample")["pull_seq"].tolist()) if run.has("/fsw/sample") else set()
    out["samples_missing"] = int(sum(s not in seq for s in pulls["pull_seq"][window].tolist())) if len(pulls) else None
    return out


def message_counts(run: RunData, t0: float) -> dict:
    truth, fsw = run.table("/truth/second"), run.table("/fsw/second")
    t_sel = truth["second"] >= np.floor(t0) if len(truth) else np.zeros(0, bool)
    f_sel = fsw["second"] >= np.floor(t0) if len(fsw) else np.zeros(0, bool)
    out = {"messages_per_second": _histogram(truth["messages"][t_sel]) if t_sel.any() else None,
           "messages_per_second_fsw": _histogram(fsw["messages"][f_sel]) if f_sel.any() else None,
           "messages_per_second_min": int(truth["messages"][t_sel].min()) if t_sel.any() else None,
           "messages_per_second_max": int(truth["messages"][t_sel].max()) if t_sel.any() else None,
           "messages_per_second_mismatch": None}
    if t_sel.any() and f_sel.any():
        fsw_count = dict(zip(fsw["second"][f_sel].tolist(), fsw["messages"][f_sel].tolist()))
        out["messages_per_second_mismatch"] = int(sum(
            fsw_count.get(s, -1) != m for s, m in zip(truth["second"][t_sel].tolist(),
                                                      truth["messages"][t_sel].tolist())))
    return out


def link_counts(run: RunData) -> dict:
    frames, fsw = run.table("/bus/frames"), run.table("/fsw/second")
    faults = Counter(frames["fault"].tolist()) if len(frames) and "fault" in frames else Counter()
    last = (lambda name: int(fsw[name][-1])) if len(fsw) else (lambda name: None)
    reported = last("frames_corrupted")
    return {"frames_corrupted": reported, "frames_lost": last("frames_lost"),
            "frames_corrupted_injected": faults["corrupt"], "frames_dropped_injected": faults["drop"],
            "frames_duplicated_injected": faults["duplicate"], "frames_garbage_injected": faults["garbage"],
            "frames_corrupted_missed": None if reported is None else max(faults["corrupt"] - reported, 0)}


def burst_counts(run: RunData, t0: float) -> dict:
    """Bursts: clusters of stale/skip pulls (truth) separated by more than BURST_GAP_S."""
    pulls = run.table("/truth/pull")
    if len(pulls) == 0:
        return {"bursts": None, "burst_spacing_s": None}
    odd = (pulls["met"] >= t0) & (pulls["stale"].astype(bool) | (pulls["skipped"] > 0))
    times = pulls["met"][odd]
    starts = times[np.concatenate([[True], np.diff(times) > BURST_GAP_S])] if len(times) else times
    spacing = float(np.mean(np.diff(starts))) if len(starts) >= 2 else None
    return {"bursts": int(len(starts)), "burst_spacing_s": spacing}


def burst_starts(run: RunData, t0: float) -> tuple[np.ndarray, np.ndarray]:
    """(first, last) anomaly MET of each burst, for plots."""
    pulls = run.table("/truth/pull")
    odd = (pulls["met"] >= t0) & (pulls["stale"].astype(bool) | (pulls["skipped"] > 0)) if len(pulls) else []
    times = pulls["met"][odd] if len(pulls) else np.zeros(0)
    if len(times) == 0:
        return times, times
    cut = np.flatnonzero(np.diff(times) > BURST_GAP_S)
    return times[np.concatenate([[0], cut + 1])], times[np.concatenate([cut, [len(times) - 1]])]


def drift_metrics(run: RunData, t0: float) -> dict:
    fsw, msgs = run.table("/fsw/second"), run.table("/truth/imu_message")
    final = float(fsw["drift_ppm"][-1]) if len(fsw) else float("nan")
    out = {"drift_ppm_final": final if np.isfinite(final) else None, "drift_ppm_truth": None,
           "drift_ppm_error": None}
    if len(msgs):
        sel = msgs["sample_met"] >= t0
        t, tau = msgs["sample_met"][sel], msgs["imu_clock"][sel]
        if len(t) >= 2 and t[-1] > t[0]:
            out["drift_ppm_truth"] = float(((tau[-1] - tau[0]) / (t[-1] - t[0]) - 1.0) * 1e6)
    if out["drift_ppm_final"] is not None and out["drift_ppm_truth"] is not None:
        out["drift_ppm_error"] = abs(out["drift_ppm_final"] - out["drift_ppm_truth"])
    return out


def wall_span(run: RunData) -> float | None:
    """Wall seconds from the first to the last recorded message."""
    times = [t.publish_time for t in run.tables.values() if len(t)]
    if not times:
        return None
    return float(max(t.max() for t in times) - min(t.min() for t in times))


def _fsw_latencies(run: RunData) -> np.ndarray:
    """SYNC(n) -> ACK(n) wall latency: the pacing records (realtime), else the publish times of
    the recorded /harness/sync and /fsw/ack messages (virtual lockstep)."""
    pacing = run.table("/run/pacing")
    lat = pacing["fsw_latency"][np.isfinite(pacing["fsw_latency"])] if len(pacing) else np.zeros(0)
    if len(lat):
        return lat
    sync, ack = run.table("/harness/sync"), run.table("/fsw/ack")
    if not len(sync) or not len(ack):
        return np.zeros(0)
    sent = dict(zip(sync["second"].tolist(), sync.publish_time.tolist()))
    first_ack: dict[int, float] = {}      # the ACK to STOP repeats the last second: keep the first
    for second, wall in zip(ack["second"].tolist(), ack.publish_time.tolist()):
        if second in sent:
            first_ack.setdefault(second, wall - sent[second])
    return np.array(list(first_ack.values()), float)


def realtime_metrics(run: RunData, sim_seconds: float, wall_seconds: float | None) -> dict:
    pacing = run.table("/run/pacing")
    lag = pacing["wall_lag"][np.isfinite(pacing["wall_lag"])] if len(pacing) else np.zeros(0)
    lat = _fsw_latencies(run)
    return {"realtime_factor": sim_seconds / wall_seconds if wall_seconds else None,
            "pacing_jitter_ms": float(np.std(lag) * 1e3) if len(lag) else None,
            "pacing_lag_max_ms": float(np.max(lag) * 1e3) if len(lag) else None,
            "fsw_latency_ms_p50": float(np.percentile(lat, 50) * 1e3) if len(lat) else None,
            "fsw_latency_ms_p99": float(np.percentile(lat, 99) * 1e3) if len(lat) else None}
