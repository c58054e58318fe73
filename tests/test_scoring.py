"""Scoring against synthetic runs whose metrics have closed-form values (tests/synthetic_runs.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from harness.profile import Criterion
from harness.recording import RunRecorder
from synthetic_runs import START, Synthetic, record, score

WARMUP = 2.005          # scored pulls: positions >= 200 (MET >= START + 2.01)


def _scored(s: Synthetic, stale_excluded: bool = True) -> list[int]:
    return [p for p in range(200, s.seconds * 100)
            if p not in s.missing and not (stale_excluded and p in s.stale)]


def _run(tmp_path, s: Synthetic, criteria=(), **kw):
    path = tmp_path / "run.mcap"
    record(path, s, **kw)
    return score(path, criteria, warmup_s=WARMUP)


def test_time_tag_error_rms_and_max_closed_form(tmp_path):
    s = Synthetic(stale={700, 1300}, skip={699, 1299})
    s.tag_offset = {p: 3e-4 for p in range(2000)}
    s.tag_offset.update({1000: 1.3e-3, 50: 1.0, 700: 5.0})   # 50: warm-up; 700: truly stale
    m = _run(tmp_path, s).metrics
    n = len(_scored(s))
    assert m["time_tag_samples"] == n
    assert m["time_tag_error_max_ms"] == pytest.approx(1.3, abs=1e-6)
    assert m["time_tag_error_rms_ms"] == pytest.approx(math.sqrt(((n - 1) * 0.3 ** 2 + 1.3 ** 2) / n), abs=1e-6)
    assert m["time_tag_error_rms_all_ms"] == pytest.approx(m["time_tag_error_rms_ms"], abs=1e-12)   # all flagged valid


def test_tags_flagged_not_valid_are_left_out_and_counted_in_the_valid_fraction(tmp_path):
    s = Synthetic(stale={700})
    s.untrusted = set(range(200, 500))                    # the FSW's first 3 scored seconds
    s.tag_offset = {p: 2e-3 for p in s.untrusted} | {900: 4e-4}
    m = _run(tmp_path, s).metrics
    new = _scored(s)
    assert m["time_tag_samples"] == len(new) - 300
    assert m["time_tag_valid_fraction"] == pytest.approx((len(new) - 300) / len(new), abs=1e-12)
    assert m["time_tag_error_max_ms"] == pytest.approx(0.4, abs=1e-6)   # the untrusted 2 ms never scored
    # ... but the every-tag RMS sees them: 300 tags 2 ms off, one 0.4 ms, the rest exact
    assert m["time_tag_error_rms_all_ms"] == pytest.approx(math.sqrt((300 * 2.0 ** 2 + 0.4 ** 2) / len(new)), abs=1e-6)


def test_rate_error_one_spike_gives_max_rms_and_one_spike(tmp_path):
    spike = math.radians(0.03)
    s = Synthetic(stale={600}, skip={599}, rate_offset={1500: spike})
    m = _run(tmp_path, s).metrics
    n = len(_scored(s))
    assert m["rate_samples"] == n
    assert m["rate_error_max_deg_s"] == pytest.approx(0.03, rel=1e-5)
    assert m["rate_error_rms_deg_s"] == pytest.approx(0.03 / math.sqrt(n), rel=1e-4)
    assert m["rate_spikes"] == 1


def test_rate_reference_is_the_fsws_previous_new_sample(tmp_path):
    """A lost sample makes the FSW's next rate span two messages; scoring must use the same
    interval (with an accelerating body, the one-message interval is off by beta*0.01)."""
    m = _run(tmp_path, Synthetic(missing={900, 1400})).metrics
    assert m["rate_samples"] == len(_scored(Synthetic(missing={900, 1400})))
    assert m["rate_error_max_deg_s"] < 1e-7      # float32 rates: ~3e-9 deg/s resolution
    assert m["samples_missing"] == 2


def test_counters_are_windowed_after_warmup(tmp_path):
    s = Synthetic(stale={50, 120, 700, 1300, 1800}, skip={49, 119, 699, 1299, 1799})
    m = _run(tmp_path, s, fsw_counts_offset=4).metrics   # FSW counter starts at 4: cancels in the window
    assert (m["stale_truth"], m["stale_detected"], m["stale_miscount"]) == (3, 3, 0)
    assert (m["skipped_truth"], m["skipped_detected"], m["skipped_miscount"]) == (3, 3, 0)
    assert m["stale_missed"] == m["skipped_missed"] == 0


def test_missed_counts_when_the_fsw_undercounts(tmp_path):
    s = Synthetic(seconds=4, stale={300, 310}, skip={299, 309}, faults=["corrupt"] * 3)
    m = _run(tmp_path, s, fsw_stale_scale=0).metrics          # this FSW never counts a stale pull
    assert (m["stale_truth"], m["stale_detected"], m["stale_missed"], m["stale_miscount"]) == (2, 0, 2, 2)
    assert (m["frames_corrupted_injected"], m["frames_corrupted"], m["frames_corrupted_missed"]) == (3, 2, 1)


def test_messages_per_second_histograms_and_link_counts(tmp_path):
    s = Synthetic(messages={START + 1: 101, START + 3: 99, START + 4: 101, START + 10: 99},
                  faults=["corrupt", "corrupt", "drop", "duplicate", ""])
    m = _run(tmp_path, s).metrics
    assert m["messages_per_second"] == {"99": 2, "100": 15, "101": 1}     # START+1 is in warm-up
    assert m["messages_per_second_fsw"] == m["messages_per_second"]
    assert (m["messages_per_second_min"], m["messages_per_second_max"]) == (99, 101)
    assert m["messages_per_second_mismatch"] == 0
    assert (m["frames_corrupted_injected"], m["frames_dropped_injected"], m["frames_duplicated_injected"]) == (2, 1, 1)
    assert (m["frames_corrupted"], m["frames_lost"]) == (2, 0)
    assert m["drift_ppm_truth"] == pytest.approx(-50.0, abs=1e-3)
    assert m["drift_ppm_final"] == -50.0


def test_bursts_counted_and_spaced_from_truth(tmp_path):
    stale = {1000, 1500, 3000, 10000, 10400}       # clusters: 10-30 s and 100-104 s
    s = Synthetic(seconds=120, skip={p - 1 for p in stale}, stale=stale)
    m = _run(tmp_path, s).metrics
    assert m["bursts"] == 2
    # first anomalies: the skips at positions 999 and 9999, pulls at START+10.00 and START+100.00
    assert m["burst_spacing_s"] == pytest.approx(90.0, abs=1e-6)


def test_criteria_pass_fail_and_missing_metric(tmp_path):
    crits = [Criterion(metric="time_tag_error_max_ms", max=2.0), Criterion(metric="rate_samples", min=1e9),
             Criterion(metric="pacing_jitter_ms", max=5.0, name="pacing")]
    summary = _run(tmp_path, Synthetic(seconds=5), crits)
    assert [c.passed for c in summary.criteria] == [True, False, False]
    assert summary.criteria[1].value == summary.metrics["rate_samples"]
    assert "missing" in summary.criteria[2].name and summary.criteria[2].value is None
    assert summary.passed is False and summary.broken is None
    ok = _run(tmp_path, Synthetic(seconds=5), crits[:1])
    assert ok.passed is True
    assert (ok.profile, ok.fsw, ok.link, ok.clock, ok.seed, ok.sim_seconds) == ("synthetic", "perfect", "serial",
                                                                                "virtual", 7, 5.0)


def test_broken_runs_never_pass(tmp_path):
    crits = [Criterion(metric="time_tag_error_max_ms", max=2.0)]
    assert _run(tmp_path, Synthetic(seconds=4), crits, stop=False).broken == "incomplete run: no 'stopped' event"
    path = tmp_path / "crash.mcap"
    with RunRecorder(path, {"start_met": str(START)}) as rec:
        rec.event("fsw_crash", START + 1.5, exit_code=3, stderr="Traceback ...")
    summary = score(path, crits)
    assert summary.broken.startswith("fsw_crash: exit 3; the FSW's stderr ends: Traceback ...") and not summary.passed
    assert summary.criteria[0].value is None and not summary.criteria[0].passed


def test_no_fsw_output_makes_timing_metrics_missing(tmp_path):
    s = Synthetic(seconds=4, missing=set(range(400)))
    m = _run(tmp_path, s).metrics
    assert m["time_tag_error_rms_ms"] is None and m["rate_error_max_deg_s"] is None
    assert m["samples_missing"] == 200 and np.isfinite(m["realtime_factor"])


def test_notes_name_failing_consistency_figures_no_criterion_judges():
    from harness.scoring.notes import CalibrationGap, notes
    metrics = {"nees_samples": 100, "nees_mean": 88702.0, "nees_effective_bound_low": 5.45,
               "nees_effective_bound_high": 6.58, "nees_mean_in_effective_bounds": 0,
               "nis_samples": 100, "nis_mean": 1.0, "nis_effective_bound_low": 2.9, "nis_effective_bound_high": 3.1,
               "nis_mean_in_effective_bounds": 0, "bias_within_3sigma_fraction": 0.0,
               "attitude_within_3sigma_fraction": 0.998}
    found = notes(metrics, [], CalibrationGap(0.0, 0.0))
    assert len(found) == 3
    assert "mean 8.87e+04 outside its 95 % interval [5.45, 6.58], overconfident" in found[0]
    assert "tracker NIS mean 1 outside" in found[1] and "conservative" in found[1]
    assert found[2].startswith("gyro bias errors inside the filter's 3-sigma: 0 %")
    judged = [Criterion(metric="nees_mean", max=7.0), Criterion(metric="bias_within_3sigma_fraction", min=0.9)]
    assert len(notes(metrics, judged, CalibrationGap(0.0, 0.0))) == 1            # only NIS is left unjudged
    assert notes({}, [], CalibrationGap(839.0, 0.5))[0].startswith("uncalibrated FSW: its [fsw_params] gyro "
                                                                    "calibration is up to 839 arcsec")
    assert notes({}, [], CalibrationGap(0.5, 0.5)) == []


def test_chi2_quantile_is_scipy_stats_own_and_the_fsw_gate_its_value():
    """harness.scoring.stats.chi2_ppf avoids importing scipy.stats and the FSW's gate is a number
    in its parameter table; both must be scipy.stats.chi2.ppf's, bit for bit (the scoring's
    quantiles and dof)."""
    from scipy.stats import chi2
    from fsw_under_test.attitude.params import CHI2_THRESHOLD
    from harness.scoring.stats import chi2_ppf
    for q in ([0.025, 0.975], 0.975, [0.0125, 0.9875]):
        for dof in (1, 3, 6, 24, 480, 3 * 3600, 6 * 290_000):
            assert np.array_equal(chi2_ppf(q, dof), chi2.ppf(q, dof)), (q, dof)
    assert CHI2_THRESHOLD == chi2.ppf(1.0 - 1e-5, 3) and 25.9 < CHI2_THRESHOLD < 25.91      # "25.9 for 3 dof"
