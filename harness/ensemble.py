"""Monte Carlo aggregation: the runs' summary.json and attitude_series.npy -> ensemble figures.

Criteria: pass rate of each profile criterion (matched by position: a summary lists the profile's
criteria in order). NEES / NIS: (a) the mean over runs and time against three 95 % intervals:
all samples taken as independent (far too narrow for NEES), the sum of the runs' effective sample
counts (harness.consistency: still too narrow, since a bias error outlasts the scored window and
the autocorrelation estimate cannot see that), and the runs as the independent samples,
chi2_ppf([.025, .975], d M) / M for M runs. The last gives the verdict, which fails the ensemble
like a failed run: runs are independent, and a run's time average varies no more than one of its
samples, so the interval holds however long the errors stay correlated within a run. (b) At each
second, the mean over the M runs (independent) against the same chi2_ppf([.025, .975], d M) / M,
and the fraction of seconds inside (about 0.95 when consistent). Spread: per axis, the RMS and std
over runs of the final error against the filter's RMS final sigma; a consistent filter gives
rms/sigma inside sqrt(chi2_ppf([.025, .975], M) / M).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from harness.report import SERIES_FILE, AttitudeSeries, load_series
from harness.scoring import json_safe
from harness.scoring.attitude_join import ARCSEC
from harness.scoring.consistency import LEVEL, chi2_mean_interval
from harness.scoring.stats import chi2_ppf

EXIT_PASS, EXIT_FAIL, EXIT_BAD_INPUT, EXIT_BROKEN = 0, 1, 2, 3


@dataclass
class RunOutcome:
    seed: int
    exit_code: int
    out_dir: str
    wall_s: float
    summary: dict | None = None       # summary.json, None if the run wrote none
    series_bytes: bytes | None = None  # the attitude series file, carried back from a worker

    @property
    def broken(self) -> bool:
        return self.exit_code not in (EXIT_PASS, EXIT_FAIL) or self.summary is None

    def series(self) -> AttitudeSeries | None:
        path = Path(self.out_dir) / SERIES_FILE
        return load_series(path) if path.exists() else None


@dataclass
class Ensemble:
    profile: str
    fsw: str
    link: str
    seeds: list[int]
    passed: bool
    exit_code: int
    runs: list[dict]
    criteria: list[dict]
    consistency: dict = field(default_factory=dict)
    final_error_spread: dict = field(default_factory=dict)

    def to_json(self) -> str:
        return json.dumps(json_safe(asdict(self)), indent=2, allow_nan=False)


def criteria_pass_rates(labels: list[str], outcomes: list[RunOutcome]) -> list[dict]:
    out = []
    for i, label in enumerate(labels):
        values, passed = [], 0
        for o in outcomes:
            crit = (o.summary or {}).get("criteria", [])
            ok = i < len(crit) and bool(crit[i]["passed"]) and not o.broken
            passed += ok
            if i < len(crit) and crit[i]["value"] is not None:
                values.append(float(crit[i]["value"]))
        out.append({"name": label, "runs": len(outcomes), "passed_runs": passed,
                    "pass_rate": passed / len(outcomes) if outcomes else None,
                    "value_mean": float(np.mean(values)) if values else None,
                    "value_min": float(np.min(values)) if values else None,
                    "value_max": float(np.max(values)) if values else None})
    return out


def _aligned(series: list[AttitudeSeries], t0: float, attr: str) -> tuple[np.ndarray, np.ndarray]:
    """(seconds, (M, T) values) on the union of seconds after t0, NaN where a run has none."""
    seconds = np.unique(np.concatenate([s.second[s.epoch >= t0] for s in series]))
    table = np.full((len(series), len(seconds)), np.nan)
    for r, s in enumerate(series):
        keep = s.epoch >= t0
        table[r, np.searchsorted(seconds, s.second[keep])] = getattr(s, attr)[keep]
    return seconds, table


def ensemble_test(series: list[AttitudeSeries], summaries: list[dict], t0: float, attr: str, dof: int,
                  prefix: str) -> dict:
    seconds, table = _aligned(series, t0, attr)
    finite = np.isfinite(table)
    n = int(finite.sum())
    if n == 0:
        return {"samples": 0}
    mean = float(np.nanmean(table))
    low, high = chi2_mean_interval(dof, n)
    n_eff = sum(float(s["metrics"].get(f"{prefix}_effective_samples") or 0.0) for s in summaries) or float(n)
    e_low, e_high = chi2_mean_interval(dof, n_eff)
    runs = int(np.any(finite, axis=1).sum())
    r_low, r_high = chi2_mean_interval(dof, runs)
    m_t = finite.sum(axis=0)
    per_time = np.where(m_t > 0, np.nansum(table, axis=0) / np.maximum(m_t, 1), np.nan)
    m_safe = np.maximum(m_t, 1)
    t_low, t_high = (chi2_ppf(q, dof * m_safe) / m_safe for q in ((1 - LEVEL) / 2, (1 + LEVEL) / 2))
    inside = (per_time >= t_low) & (per_time <= t_high) & (m_t > 0)
    return {"mean": mean, "samples": n, "bound_low": low, "bound_high": high, "mean_in_bounds": int(low <= mean <= high),
            "effective_samples": n_eff, "effective_bound_low": e_low, "effective_bound_high": e_high,
            "mean_in_effective_bounds": int(e_low <= mean <= e_high),
            "runs": runs, "run_bound_low": r_low, "run_bound_high": r_high,
            "mean_in_run_bounds": int(r_low <= mean <= r_high),
            "per_second_runs": int(m_t.max()), "per_second_fraction_in_bounds": float(inside[m_t > 0].mean()),
            "run_means": [float(np.nanmean(row)) if np.isfinite(row).any() else None for row in table]}


def _final(x: np.ndarray) -> np.ndarray:
    rows = np.flatnonzero(np.all(np.isfinite(x), axis=1))
    return x[rows[-1]] if len(rows) else np.full(x.shape[1], np.nan)


def spread(errors: np.ndarray, variances: np.ndarray) -> dict:
    """errors, variances (M, 3) final per run -> rms, std, mean sigma, ratio and its interval."""
    ok = np.all(np.isfinite(errors) & np.isfinite(variances), axis=1)
    m = int(ok.sum())
    if m == 0:
        return {"runs": 0}
    e, v = errors[ok], variances[ok]
    rms, sigma = np.sqrt(np.mean(e ** 2, axis=0)), np.sqrt(np.mean(v, axis=0))
    low, high = np.sqrt(chi2_ppf([(1 - LEVEL) / 2, (1 + LEVEL) / 2], m) / m)
    ratio = rms / sigma
    return {"runs": m, "mean": e.mean(axis=0).tolist(), "std": e.std(axis=0, ddof=1 if m > 1 else 0).tolist(),
            "rms": rms.tolist(), "filter_sigma_rms": sigma.tolist(), "rms_over_sigma": ratio.tolist(),
            "ratio_bound_low": float(low), "ratio_bound_high": float(high),
            "ratio_in_bounds": int(bool(np.all((ratio >= low) & (ratio <= high)))),
            "errors": e.tolist()}


def attitude_ensemble(outcomes: list[RunOutcome]) -> tuple[dict, dict]:
    ok = [(o, o.series()) for o in outcomes if not o.broken]
    ok = [(o, s) for o, s in ok if s is not None and len(s)]
    if not ok:
        return {}, {}
    summaries = [o.summary for o, _ in ok]
    series = [s for _, s in ok]
    t0 = max(float(x["metrics"].get("attitude_scored_from_met") or -np.inf) for x in summaries)
    consistency = {"nees": ensemble_test(series, summaries, t0, "nees", 6, "nees"),
                   "nees_attitude": ensemble_test(series, summaries, t0, "nees_attitude", 3, "nees_attitude"),
                   "nis": ensemble_test(series, summaries, t0, "chi2", 3, "nis")}
    bias = spread(np.array([_final(s.bias_error) for s in series]), np.array([_final(s.cov[:, 3:]) for s in series]))
    att = spread(np.array([_final(s.att_error) for s in series]) / ARCSEC,
                 np.array([_final(s.cov[:, :3]) for s in series]) / ARCSEC ** 2)
    return consistency, {"bias_deg_h": bias, "attitude_arcsec": att}


def exit_code(outcomes: list[RunOutcome]) -> int:
    codes = [o.exit_code for o in outcomes]
    if EXIT_BAD_INPUT in codes:
        return EXIT_BAD_INPUT
    if any(o.broken for o in outcomes):
        return EXIT_BROKEN
    return EXIT_PASS if all(c == EXIT_PASS for c in codes) else EXIT_FAIL


def aggregate(profile_name: str, labels: list[str], fsw: str, link: str, outcomes: list[RunOutcome]) -> Ensemble:
    outcomes = sorted(outcomes, key=lambda o: o.seed)
    runs = [{"seed": o.seed, "exit_code": o.exit_code, "passed": o.exit_code == EXIT_PASS, "broken": o.broken,
             "broken_reason": (o.summary or {}).get("broken"), "out_dir": o.out_dir, "wall_s": o.wall_s,
             "failed_criteria": [c["name"] for c in (o.summary or {}).get("criteria", []) if not c["passed"]]}
            for o in outcomes]
    consistency, spreads = attitude_ensemble(outcomes)
    code = exit_code(outcomes)
    nees = consistency.get("nees", {})
    if code == EXIT_PASS and nees.get("samples") and not nees["mean_in_run_bounds"]:
        code = EXIT_FAIL        # junit's ensemble NEES case fails: so does the exit status
    return Ensemble(profile_name, fsw, link, [o.seed for o in outcomes], code == EXIT_PASS, code, runs,
                    criteria_pass_rates(labels, outcomes), consistency, spreads)
