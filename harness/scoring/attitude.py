"""Attitude-filter metrics, streamed (only for runs whose FSW published FSW_ATTITUDE; else none at all).

Window: seconds whose estimate epoch is >= t0 (start + attitude warm-up), except *_final (the
last second with a value) and misalignment (the final estimate). Errors are magnitudes unless
named *_slope_* (signed, deg/h per hour of a straight-line fit). Axes x, y, z are body axes
(misalignment: AST2 axes). NEES / NIS means come with their 95 % chi-square interval for N
independent samples (*_bound_low/_high, *_in_bounds = 1/0) and the autocorrelation-aware one
(*_effective_*; see harness.scoring.consistency): fair for errors that decorrelate well inside the
window (attitude, NIS), too narrow for a bias error that outlasts it - a Monte Carlo judges that.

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

from harness.scoring.attitude_join import ARCSEC, bias_error, nees3, nees6
from harness.scoring.consistency import StreamingMeanTest
from harness.scoring.stats import LinearTrend, Moments
from icd.messages import (ATT_RESET, ATT_STATUS_GOOD, ATT_STATUS_TRACKER_ONLY, ATT_STATUS_TRACKER_REJECTED,
                          ATT_TRACKER_ONLY)

AXES = ("x", "y", "z")
SECONDS_PER_HOUR = 3600.0


def _per_axis(name: str, values) -> dict:
    if values is None:
        return {f"{name}_{a}": None for a in AXES}
    return {f"{name}_{a}": float(v) if np.isfinite(v) else None for a, v in zip(AXES, values)}


class _Inside3Sigma:
    """Fraction of rows whose error lies within 3 sigma on every axis (rows with a usable sigma)."""

    def __init__(self) -> None:
        self.rows = self.inside = 0

    def add(self, err: np.ndarray, var: np.ndarray) -> None:
        with np.errstate(invalid="ignore"):
            ok = np.all(np.isfinite(var) & (var > 0), axis=1)
            self.rows += int(ok.sum())
            self.inside += int(np.sum(np.all(np.abs(err[ok]) <= 3.0 * np.sqrt(var[ok]), axis=1)))

    def fraction(self) -> float | None:
        return self.inside / self.rows if self.rows else None


def _last_finite(x: np.ndarray) -> np.ndarray | None:
    rows = np.flatnonzero(np.all(np.isfinite(x), axis=1))
    return x[rows[-1]] if len(rows) else None


class AttitudeScore:
    """Fed harness.scoring.attitude_join.ROW arrays in time order."""

    def __init__(self, t0: float) -> None:
        self.t0 = t0
        self.seen = False
        self.att, self.att_norm = Moments(3), Moments(1)
        self.bias = Moments(3)
        self.trend = LinearTrend(3)
        self.att_3s, self.bias_3s = _Inside3Sigma(), _Inside3Sigma()
        self.tests = {"nees": StreamingMeanTest(6), "nees_attitude": StreamingMeanTest(3),
                      "nis": StreamingMeanTest(3, independent=True)}
        self.accepted = self.rejected = 0
        self.status: Counter = Counter()
        self.toggles = self.only_seconds = self.entries = self.exits = self.resets = 0
        self._prev_status: int | None = None
        self._prev_only: bool | None = None
        self.final: dict[str, np.ndarray | None] = dict.fromkeys(("att_var", "bias_err", "bias_var", "mis", "mis_err"))

    def add(self, rows: np.ndarray) -> None:
        if not len(rows):
            return
        self.seen = True
        self._finals(rows)
        sel = rows[rows["epoch"] >= self.t0]
        if not len(sel):
            return
        self._errors(sel)
        for name, values in (("nees", nees6(sel)), ("nees_attitude", nees3(sel)), ("nis", sel["chi2"])):
            self.tests[name].add(values)
        self.accepted += int(sel["accepted"].sum())
        self.rejected += int(sel["rejected"].sum())
        self._modes(sel)

    def _finals(self, rows: np.ndarray) -> None:
        berr = bias_error(rows)
        for name, value in (("att_var", rows["cov"][:, :3]), ("bias_err", berr), ("bias_var", rows["cov"][:, 3:]),
                            ("mis", rows["misalignment"]), ("mis_err", rows["misalignment"] - rows["mis_truth"])):
            last = _last_finite(value)
            if last is not None:
                self.final[name] = last

    def _errors(self, sel: np.ndarray) -> None:
        att = sel["att_error"]
        ok = np.all(np.isfinite(att), axis=1)
        err = att[ok] / ARCSEC
        self.att.add(err)
        self.att_norm.add(np.linalg.norm(err, axis=1))
        self.att_3s.add(att[ok], sel["cov"][ok, :3])
        berr = bias_error(sel)
        ok = np.all(np.isfinite(berr), axis=1)
        self.bias.add(berr[ok])
        self.trend.add(sel["epoch"][ok] / SECONDS_PER_HOUR, berr[ok])
        self.bias_3s.add(berr[ok], sel["cov"][ok, 3:])

    def _modes(self, sel: np.ndarray) -> None:
        status = sel["status"].astype(int)
        only = ((sel["flags"] & ATT_TRACKER_ONLY) != 0) | (status == ATT_STATUS_TRACKER_ONLY)
        self.status.update(Counter(status.tolist()))
        prev_status = np.concatenate([[status[0] if self._prev_status is None else self._prev_status], status[:-1]])
        pair = ((prev_status == ATT_STATUS_GOOD) & (status == ATT_STATUS_TRACKER_REJECTED)) | \
               ((prev_status == ATT_STATUS_TRACKER_REJECTED) & (status == ATT_STATUS_GOOD))
        self.toggles += int(pair.sum())
        prev_only = np.concatenate([[only[0] if self._prev_only is None else self._prev_only], only[:-1]])
        self.entries += int(np.sum(only & ~prev_only))
        self.exits += int(np.sum(prev_only & ~only))
        self.only_seconds += int(only.sum())
        self.resets += int(np.sum((sel["flags"] & ATT_RESET) != 0))
        self._prev_status, self._prev_only = int(status[-1]), bool(only[-1])

    def metrics(self) -> dict:
        """{} when the FSW published no attitude (the run's metrics stay as before)."""
        if not self.seen:
            return {}
        out = self._attitude_metrics()
        out.update(self._bias_metrics())
        for name, test in self.tests.items():
            out.update(test.metrics(name))
        total = self.accepted + self.rejected
        out.update({"tracker_measurements_accepted": self.accepted, "tracker_measurements_rejected": self.rejected,
                    "tracker_acceptance_ratio": self.accepted / total if total else None,
                    "tracker_rejections_pct": 100.0 * self.rejected / total if total else None})
        n_status = sum(self.status.values())
        out.update({"attitude_status_seconds": {str(k): v for k, v in sorted(self.status.items())},
                    "attitude_status_good_fraction": self.status[ATT_STATUS_GOOD] / n_status if n_status else None,
                    "attitude_status_toggles_6_7": self.toggles, "tracker_only_seconds": self.only_seconds,
                    "tracker_only_entries": self.entries, "tracker_only_exits": self.exits,
                    "attitude_resets": self.resets})
        mis, mis_err = self.final["mis"], self.final["mis_err"]
        out["misalignment_error_max_arcsec"] = float(np.abs(mis_err).max()) if mis_err is not None else None
        out.update(_per_axis("misalignment_error_arcsec", None if mis_err is None else np.abs(mis_err)))
        out.update(_per_axis("misalignment_estimate_arcsec", mis))
        return out

    def _attitude_metrics(self) -> dict:
        has = self.att.n > 0
        out = {"attitude_samples": self.att.n,
               "attitude_error_rms_arcsec": float(self.att_norm.rms()[0]) if has else None,
               "attitude_error_max_arcsec": float(self.att_norm.max()[0]) if has else None,
               "attitude_within_3sigma_fraction": self.att_3s.fraction()}
        out.update(_per_axis("attitude_error_rms_arcsec", self.att.rms()))
        out.update(_per_axis("attitude_error_max_arcsec", self.att.max()))
        var = self.final["att_var"]
        out.update(_per_axis("attitude_sigma_final_arcsec", None if var is None else np.sqrt(var) / ARCSEC))
        return out

    def _bias_metrics(self) -> dict:
        has = self.bias.n > 0
        slopes = self.trend.slope()
        final, var = self.final["bias_err"], self.final["bias_var"]
        out = {"bias_samples": self.bias.n,
               "bias_error_max_deg_h": float(self.bias.max().max()) if has else None,
               "bias_error_slope_max_deg_h_per_h": float(np.abs(slopes).max()) if slopes is not None else None,
               "bias_within_3sigma_fraction": self.bias_3s.fraction()}
        out.update(_per_axis("bias_error_final_deg_h", None if final is None else np.abs(final)))
        out.update(_per_axis("bias_error_rms_deg_h", self.bias.rms()))
        out.update(_per_axis("bias_error_max_deg_h", self.bias.max()))
        out.update(_per_axis("bias_error_slope_deg_h_per_h", slopes))
        out.update(_per_axis("bias_sigma_final_deg_h", None if var is None else np.sqrt(var)))
        return out
