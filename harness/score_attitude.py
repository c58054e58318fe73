"""Attitude-filter metrics (only for runs whose FSW published FSW_ATTITUDE; otherwise none at all).

Window: seconds whose estimate epoch is >= t0 (start + attitude warm-up), except *_final (the
last second with a value) and misalignment (the final estimate). Errors are magnitudes unless
named *_slope_* (signed, deg/h per hour of a straight-line fit). Axes x, y, z are body axes
(misalignment: AST2 axes). NEES / NIS means come with their 95 % chi-square interval for N
independent samples (*_bound_low/_high, *_in_bounds = 1/0) and the autocorrelation-aware one
(*_effective_*; see harness.consistency): fair for errors that decorrelate well inside the window
(attitude, NIS), too narrow for a bias error that outlasts it - a Monte Carlo judges that.

  attitude_samples, attitude_error_rms_arcsec_{x,y,z}, attitude_error_max_arcsec_{x,y,z},
  attitude_error_rms_arcsec (norm), attitude_error_max_arcsec (norm), attitude_within_3sigma_fraction,
  attitude_sigma_final_arcsec_{x,y,z};
  bias_samples, bias_error_final_deg_h_{x,y,z}, bias_error_rms_deg_h_{x,y,z}, bias_error_max_deg_h_{x,y,z},
  bias_error_max_deg_h (all axes), bias_error_slope_deg_h_per_h_{x,y,z}, bias_error_slope_max_deg_h_per_h
  (largest |slope|), bias_within_3sigma_fraction (all three axes inside), bias_sigma_final_deg_h_{x,y,z};
  nees_* (6-dof: attitude + bias), nees_attitude_* (3-dof), nis_* (3-dof, the FSW's chi2 values);
  tracker_measurements_accepted/_rejected, tracker_acceptance_ratio, tracker_rejections_pct;
  attitude_status_seconds ({"7": n, "6": n, ...}), attitude_status_good_fraction (status 7),
  attitude_status_toggles_6_7, tracker_only_seconds, tracker_only_entries, tracker_only_exits, attitude_resets;
  misalignment_error_arcsec_{x,y,z}, misalignment_error_max_arcsec, misalignment_estimate_arcsec_{x,y,z}.
"""
from __future__ import annotations

from collections import Counter

import numpy as np

from harness.attitude_series import ARCSEC, AttitudeSeries
from harness.consistency import empty_metrics, mean_test
from icd.messages import (ATT_RESET, ATT_STATUS_GOOD, ATT_STATUS_TRACKER_ONLY, ATT_STATUS_TRACKER_REJECTED,
                          ATT_TRACKER_ONLY)

AXES = ("x", "y", "z")
SECONDS_PER_HOUR = 3600.0


def _per_axis(name: str, values) -> dict:
    if values is None:
        return {f"{name}_{a}": None for a in AXES}
    return {f"{name}_{a}": float(v) if np.isfinite(v) else None for a, v in zip(AXES, values)}


def _finite_rows(x: np.ndarray, sel: np.ndarray) -> np.ndarray:
    return sel & np.all(np.isfinite(x), axis=1)


def _last_finite(x: np.ndarray) -> np.ndarray | None:
    rows = np.flatnonzero(np.all(np.isfinite(x), axis=1))
    return x[rows[-1]] if len(rows) else None


def _within_3sigma(err: np.ndarray, var: np.ndarray, rows: np.ndarray) -> float | None:
    ok = rows & np.all(np.isfinite(var) & (var > 0), axis=1)
    if not ok.any():
        return None
    return float(np.mean(np.all(np.abs(err[ok]) <= 3.0 * np.sqrt(var[ok]), axis=1)))


def attitude_error_metrics(s: AttitudeSeries, sel: np.ndarray) -> dict:
    rows = _finite_rows(s.att_error, sel)
    err = s.att_error[rows] / ARCSEC
    has = len(err) > 0
    norm = np.linalg.norm(err, axis=1)
    out = {"attitude_samples": int(len(err)),
           "attitude_error_rms_arcsec": float(np.sqrt(np.mean(norm ** 2))) if has else None,
           "attitude_error_max_arcsec": float(norm.max()) if has else None,
           "attitude_within_3sigma_fraction": _within_3sigma(s.att_error, s.cov[:, :3], rows)}
    out.update(_per_axis("attitude_error_rms_arcsec", np.sqrt(np.mean(err ** 2, axis=0)) if has else None))
    out.update(_per_axis("attitude_error_max_arcsec", np.abs(err).max(axis=0) if has else None))
    final_var = _last_finite(s.cov[:, :3])
    out.update(_per_axis("attitude_sigma_final_arcsec", None if final_var is None else np.sqrt(final_var) / ARCSEC))
    return out


def _slopes(hours: np.ndarray, err: np.ndarray) -> np.ndarray | None:
    if len(hours) < 2 or np.ptp(hours) <= 0:
        return None
    return np.polyfit(hours - hours.mean(), err, 1)[0]


def bias_metrics(s: AttitudeSeries, sel: np.ndarray) -> dict:
    berr = s.bias_error
    rows = _finite_rows(berr, sel)
    err = berr[rows]
    has = len(err) > 0
    slopes = _slopes(s.epoch[rows] / SECONDS_PER_HOUR, err) if has else None
    final, final_var = _last_finite(berr), _last_finite(s.cov[:, 3:])
    out = {"bias_samples": int(len(err)),
           "bias_error_max_deg_h": float(np.abs(err).max()) if has else None,
           "bias_error_slope_max_deg_h_per_h": float(np.abs(slopes).max()) if slopes is not None else None,
           "bias_within_3sigma_fraction": _within_3sigma(berr, s.cov[:, 3:], rows)}
    out.update(_per_axis("bias_error_final_deg_h", None if final is None else np.abs(final)))
    out.update(_per_axis("bias_error_rms_deg_h", np.sqrt(np.mean(err ** 2, axis=0)) if has else None))
    out.update(_per_axis("bias_error_max_deg_h", np.abs(err).max(axis=0) if has else None))
    out.update(_per_axis("bias_error_slope_deg_h_per_h", slopes))
    out.update(_per_axis("bias_sigma_final_deg_h", None if final_var is None else np.sqrt(final_var)))
    return out


def consistency_metrics(s: AttitudeSeries, sel: np.ndarray) -> dict:
    out = {}
    for prefix, values, dof, independent in (("nees", s.nees, 6, False), ("nees_attitude", s.nees_attitude, 3, False),
                                             ("nis", s.chi2, 3, True)):
        test = mean_test(values[sel], dof, independent)
        out.update(test.metrics(prefix) if test else empty_metrics(prefix))
    return out


def tracker_metrics(s: AttitudeSeries, sel: np.ndarray) -> dict:
    acc, rej = int(s.accepted[sel].sum()), int(s.rejected[sel].sum())
    total = acc + rej
    return {"tracker_measurements_accepted": acc, "tracker_measurements_rejected": rej,
            "tracker_acceptance_ratio": acc / total if total else None,
            "tracker_rejections_pct": 100.0 * rej / total if total else None}


def _edges(flag: np.ndarray) -> tuple[int, int]:
    d = np.diff(flag.astype(int))
    return int(np.sum(d == 1)), int(np.sum(d == -1))


def mode_metrics(s: AttitudeSeries, sel: np.ndarray) -> dict:
    status, flags = s.status[sel], s.flags[sel]
    only = ((flags & ATT_TRACKER_ONLY) != 0) | (status == ATT_STATUS_TRACKER_ONLY)
    entries, exits = _edges(only)
    pair = {ATT_STATUS_GOOD, ATT_STATUS_TRACKER_REJECTED}
    toggles = sum(1 for a, b in zip(status[:-1].tolist(), status[1:].tolist()) if a != b and {a, b} == pair)
    return {"attitude_status_seconds": {str(k): v for k, v in sorted(Counter(status.tolist()).items())},
            "attitude_status_good_fraction": float(np.mean(status == ATT_STATUS_GOOD)) if len(status) else None,
            "attitude_status_toggles_6_7": int(toggles), "tracker_only_seconds": int(only.sum()),
            "tracker_only_entries": entries, "tracker_only_exits": exits,
            "attitude_resets": int(np.sum((flags & ATT_RESET) != 0))}


def misalignment_metrics(s: AttitudeSeries) -> dict:
    final_est, final_err = _last_finite(s.misalignment), _last_finite(s.mis_error)
    out = {"misalignment_error_max_arcsec": float(np.abs(final_err).max()) if final_err is not None else None}
    out.update(_per_axis("misalignment_error_arcsec", None if final_err is None else np.abs(final_err)))
    out.update(_per_axis("misalignment_estimate_arcsec", final_est))
    return out


def attitude_metrics(s: AttitudeSeries | None, t0: float) -> dict:
    """{} when the FSW published no attitude (the run's metrics stay as before)."""
    if s is None:
        return {}
    sel = s.epoch >= t0
    out = {}
    for part in (attitude_error_metrics(s, sel), bias_metrics(s, sel), consistency_metrics(s, sel),
                 tracker_metrics(s, sel), mode_metrics(s, sel), misalignment_metrics(s)):
        out.update(part)
    return out
