"""Attitude scoring against synthetic runs with closed-form values (tests/synthetic_attitude.py)."""
from __future__ import annotations

import json
from html import escape

import numpy as np
import pytest
from scipy.signal import lfilter

from harness.analysis import analyse_recording
from harness.profile import Criterion
from harness.report.html import bias_verdict
from harness.scoring.consistency import autocorrelation_time, chi2_mean_interval, mean_test
from synthetic_attitude import ARCSEC, START, AttitudeRun, record_attitude
from synthetic_runs import Synthetic, record, score

SIGMA_ATT, SIGMA_BIAS = 5 * ARCSEC, 0.01     # the synthetic run's published sigmas


def _metrics(tmp_path, r: AttitudeRun, warmup: float = 0.0, **kw) -> dict:
    path = tmp_path / "att.mcap"
    record_attitude(path, r, **kw)
    return score(path, (), warmup_s=warmup).metrics


def test_known_attitude_offset_gives_exact_arcsec_per_axis(tmp_path):
    err = np.tile(np.array([10.0, -20.0, 5.0]) * ARCSEC, (60, 1))
    err[30] = np.array([0.0, 0.0, 40.0]) * ARCSEC            # one excursion about z
    m = _metrics(tmp_path, AttitudeRun(seconds=60, att_error=err))
    assert m["attitude_samples"] == 60
    assert m["attitude_error_max_arcsec_x"] == pytest.approx(10.0, abs=2e-3)
    assert m["attitude_error_max_arcsec_y"] == pytest.approx(20.0, abs=2e-3)
    assert m["attitude_error_max_arcsec_z"] == pytest.approx(40.0, abs=2e-3)
    assert m["attitude_error_rms_arcsec_x"] == pytest.approx(10.0 * np.sqrt(59 / 60), abs=2e-3)
    assert m["attitude_error_rms_arcsec_z"] == pytest.approx(np.sqrt((59 * 25 + 1600) / 60), abs=2e-3)
    assert m["attitude_error_max_arcsec"] == pytest.approx(40.0, abs=2e-3)
    assert m["attitude_within_3sigma_fraction"] == pytest.approx(0.0)   # 20 arcsec > 3 x 5 on y


def test_bias_error_final_rms_max_and_slope(tmp_path):
    t = np.arange(7200.0)                          # 2 h, warm-up of 1 h
    slope = 0.006                                  # deg/h per hour
    err = np.column_stack([0.004 + slope * t / 3600.0, np.full(7200, -0.003), np.zeros(7200)])
    m = _metrics(tmp_path, AttitudeRun(seconds=7200, bias_error=err), warmup=3600.0)
    assert m["bias_samples"] == 3600               # epochs >= START + 3600 - 0.55 (epoch = second + 0.55)
    assert m["bias_error_final_deg_h_x"] == pytest.approx(0.004 + slope * 7199 / 3600, abs=1e-6)
    assert m["bias_error_max_deg_h_y"] == pytest.approx(0.003, abs=1e-6)
    assert m["bias_error_rms_deg_h_z"] == pytest.approx(0.0, abs=1e-6)
    assert m["bias_error_slope_deg_h_per_h_x"] == pytest.approx(slope, rel=1e-3)
    assert m["bias_error_slope_deg_h_per_h_y"] == pytest.approx(0.0, abs=1e-5)
    assert m["bias_error_slope_max_deg_h_per_h"] == pytest.approx(slope, rel=1e-3)
    assert m["bias_error_max_deg_h"] == pytest.approx(0.004 + slope * 2, abs=1e-5)
    assert m["bias_within_3sigma_fraction"] == pytest.approx(1.0)     # all under 3 x 0.01
    assert m["bias_sigma_final_deg_h_x"] == pytest.approx(SIGMA_BIAS, rel=1e-6)


def test_nees_of_one_and_two_sigma_errors_is_exact(tmp_path):
    """1 sigma on each attitude axis and 2 sigma on each bias axis: NEES = 3 + 12 = 15 exactly."""
    n = 50
    m = _metrics(tmp_path, AttitudeRun(seconds=n, att_error=np.full((n, 3), SIGMA_ATT),
                                       bias_error=np.full((n, 3), 2 * SIGMA_BIAS)))
    assert m["nees_mean"] == pytest.approx(15.0, rel=1e-4)
    assert m["nees_attitude_mean"] == pytest.approx(3.0, rel=1e-4)
    assert m["nees_samples"] == n
    assert (m["nees_bound_low"], m["nees_bound_high"]) == pytest.approx(chi2_mean_interval(6, n))
    assert m["nees_mean_in_bounds"] == 0 and m["nees_attitude_mean_in_bounds"] == 1


def test_chi2_interval_matches_tables():
    # chi-square table: chi2(6) 2.5 % / 97.5 % = 1.2373 / 14.449; chi2(300) by Wilson-Hilferty
    assert chi2_mean_interval(6, 1) == pytest.approx((1.2373, 14.449), abs=1e-3)
    k, z = 300, 1.959964
    wh = [k * (1 - 2 / (9 * k) + s * z * np.sqrt(2 / (9 * k))) ** 3 / 100 for s in (-1, 1)]
    assert chi2_mean_interval(3, 100) == pytest.approx(wh, rel=1e-3)


def _ensemble(rng, n: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
    return (rng.standard_normal((n, 3)) * SIGMA_ATT * scale,
            rng.standard_normal((n, 3)) * SIGMA_BIAS * scale)


def test_consistent_ensemble_inside_bounds_and_overconfident_one_outside(tmp_path):
    rng = np.random.default_rng(11)
    att, bias = _ensemble(rng, 600, 1.0)
    good = _metrics(tmp_path, AttitudeRun(seconds=600, att_error=att, bias_error=bias,
                                          chi2=rng.chisquare(3, 600)))
    assert good["nees_mean_in_bounds"] == 1 and good["nees_mean_in_effective_bounds"] == 1
    assert good["nees_attitude_mean_in_bounds"] == 1
    assert good["nis_mean_in_bounds"] == 1
    att, bias = _ensemble(rng, 600, 1.5)            # errors 1.5x the filter's sigma: NEES ~ 13.5
    bad = _metrics(tmp_path, AttitudeRun(seconds=600, att_error=att, bias_error=bias,
                                         chi2=1.5 ** 2 * rng.chisquare(3, 600)))
    assert bad["nees_mean"] == pytest.approx(13.5, rel=0.1)
    assert bad["nees_mean_in_bounds"] == 0 and bad["nees_mean_in_effective_bounds"] == 0
    assert bad["nis_mean_in_bounds"] == 0


def test_autocorrelation_time_of_ar1_and_correlated_nees():
    """AR(1) with phi: tau = (1 + phi) / (1 - phi). A consistent but slowly varying error fails the
    independent-sample interval and passes the effective one."""
    rng = np.random.default_rng(5)
    phi, n = 0.9, 40_000
    x = np.zeros(n)
    noise = rng.standard_normal(n)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + noise[k]
    assert autocorrelation_time(x) == pytest.approx((1 + phi) / (1 - phi), rel=0.15)
    # 20 runs of a consistent 6-dof error, AR(1) with phi = 0.995 (unit marginal variance)
    phi = 0.995
    w = rng.standard_normal((20, 4000, 6)) * np.sqrt(1 - phi ** 2)
    w[:, 0] = rng.standard_normal((20, 6))
    e = lfilter([1.0], [1.0, -phi], w, axis=1)
    tests = [mean_test(np.sum(run ** 2, axis=1), 6) for run in e]
    assert all(t.effective_samples < 100 for t in tests)
    assert sum(t.mean_in_bounds for t in tests) <= 8             # the independent interval is too narrow
    assert sum(t.mean_in_effective_bounds for t in tests) >= 17  # ~95 % expected


def test_tracker_status_modes_and_misalignment(tmp_path):
    n = 100
    status = np.where(np.arange(n) % 2 == 0, 7, 6)
    status[40:50] = 3
    flags = np.zeros(n, int)
    flags[40:50] = 0x02
    flags[[20, 70]] |= 0x01
    m = _metrics(tmp_path, AttitudeRun(seconds=n, status=status, flags=flags, accepted=7, rejected=3,
                                       mis_error=np.array([0.5, -0.3, 0.2])), warmup=10.0)
    sel = np.arange(n) >= 10                      # epochs >= START + 10
    assert m["tracker_measurements_accepted"] == 7 * sel.sum()
    assert m["tracker_acceptance_ratio"] == pytest.approx(0.7)
    assert m["tracker_rejections_pct"] == pytest.approx(30.0)
    assert m["tracker_only_seconds"] == 10 and m["tracker_only_entries"] == 1 and m["tracker_only_exits"] == 1
    assert m["attitude_resets"] == 2
    assert m["attitude_status_seconds"] == {"3": 10, "6": 40, "7": 40}
    assert m["attitude_status_toggles_6_7"] == 29 + 49      # 10..39 and 50..99 alternate
    assert m["misalignment_error_arcsec_x"] == pytest.approx(0.5, abs=1e-4)
    assert m["misalignment_error_arcsec_y"] == pytest.approx(0.3, abs=1e-4)
    assert m["misalignment_error_max_arcsec"] == pytest.approx(0.5, abs=1e-4)
    assert m["misalignment_estimate_arcsec_x"] == pytest.approx(1333.9, abs=1e-3)


def test_attitude_warmup_from_the_recorded_profile(tmp_path):
    text = "[run]\nname = 's'\nduration_s = 1\n[scoring]\nwarmup_s = 5\nattitude_warmup_s = 50\n"
    m = _metrics(tmp_path, AttitudeRun(seconds=80), warmup=5.0, profile_text=text)
    assert m["attitude_warmup_s"] == 50.0 and m["attitude_scored_from_met"] == START + 50.0
    assert m["attitude_samples"] == 30


def test_criteria_on_interval_metrics(tmp_path):
    path = tmp_path / "att.mcap"
    n = 50
    record_attitude(path, AttitudeRun(seconds=n, att_error=np.full((n, 3), SIGMA_ATT),
                                      bias_error=np.full((n, 3), 2 * SIGMA_BIAS)))
    crit = (Criterion(metric="nees_mean_in_bounds", min=1), Criterion(metric="nees_attitude_mean_in_bounds", min=1))
    s = score(path, crit)
    assert [c.passed for c in s.criteria] == [False, True]


def test_runs_without_attitude_gain_no_metric(tmp_path):
    path = tmp_path / "run.mcap"
    record(path, Synthetic(seconds=3))
    m = score(path, ()).metrics
    assert not any(k.startswith(("attitude", "bias_", "nees", "nis_", "tracker_", "misalignment")) for k in m)


def test_report_embeds_attitude_figures_and_saves_the_series(tmp_path):
    from harness.report import load_series
    path = tmp_path / "att.mcap"
    err = np.tile(np.array([10.0, -20.0, 5.0]) * ARCSEC, (30, 1))
    record_attitude(path, AttitudeRun(seconds=30, att_error=err))
    _, paths = analyse_recording(path, tmp_path / "out")
    html = paths["report"].read_text()
    assert "<h2>Attitude filter</h2>" in html
    assert html.count("data:image/png") == 5 + 6          # stage-1 figures + attitude figures
    series = load_series(paths["attitude_series"])
    assert np.allclose(series.att_error[:, 1] / ARCSEC, -20.0, atol=2e-3)
    plain = tmp_path / "plain.mcap"
    record(plain, Synthetic(seconds=3))
    _, plain_paths = analyse_recording(plain, tmp_path / "plain")
    assert "Attitude filter" not in plain_paths["report"].read_text() and "attitude_series" not in plain_paths


def test_a_report_without_figures_keeps_every_section_metric_and_verdict(tmp_path):
    """--no-figures: no image, the same summary.json (its wall time aside), the attitude section's
    verdict and table still there, and a line saying the plots were not drawn."""
    path = tmp_path / "att.mcap"
    record_attitude(path, AttitudeRun(seconds=30, bias_error=np.full((30, 3), 2 * SIGMA_BIAS)))
    drawn, drawn_paths = analyse_recording(path, tmp_path / "drawn")
    bare, bare_paths = analyse_recording(path, tmp_path / "bare", figures=False)
    html = bare_paths["report"].read_text()
    assert "data:image/png" not in html and html.count("Not drawn: the run was asked for no figures") == 2
    assert "<h2>Attitude filter</h2>" in html and escape(bias_verdict(bare.metrics)) in html
    assert "<h2>Closed loop</h2>" not in html                 # an open-loop run has no control section
    same = lambda p: {k: v for k, v in json.loads(p.read_text()).items() if k != "wall_seconds"}  # noqa: E731
    assert same(bare_paths["summary"]) == same(drawn_paths["summary"])
    assert bare_paths["attitude_series"].read_bytes() == drawn_paths["attitude_series"].read_bytes()


def test_seconds_without_a_bias_estimate_are_left_out(tmp_path):
    """Tracker-only seconds publish no bias (NaN): they add no sample, the others are still scored,
    also when a whole scoring batch (32 s) has none."""
    bias = np.zeros((40, 3))
    bias[:35] = np.nan                            # as in a gyro dropout
    m = _metrics(tmp_path, AttitudeRun(seconds=40, bias_error=bias + 0.001))
    assert m["bias_samples"] == 5 and m["bias_error_max_deg_h"] == pytest.approx(0.001, abs=1e-9)
