"""Dispersions per seed, the new truths, ensemble aggregation on synthetic runs, and `hil montecarlo`
end to end (3 seeds of a short profile; the 20-seed acceptance ensemble is not run here)."""
from __future__ import annotations

import json
import multiprocessing
import xml.etree.ElementTree as ET
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from devices.gyro_model import misaligned_axes
from fsw_under_test.attitude.gyro_rates import GyroCalibration, body_increments
from fsw_under_test.imu import ImuUnwrapper
from harness.cli import main
from harness.analysis import analyse_recording
from harness.dispersions import body_bias_deg_h, disperse, relative_misalignment_arcsec, true_gyro_axes
from harness.ensemble import RunOutcome, aggregate
from harness.profile import ProfileError, parse_profile
from harness.scenario import Scenario
from harness.scoring.consistency import autocorrelation_time, chi2_mean_interval
from run_pool import cores
from synthetic_attitude import ARCSEC, AttitudeRun, record_attitude

BASE = '[run]\nname = "mc"\nduration_s = 3.0\n[gyros]\nbrw_deg_h_rt_h = 0.0\n'
DISPERSED = BASE + "[dispersions]\ngyro_bias_deg_h = 0.1\ntracker_misalignment_arcsec = 20.0\n"


def test_draws_are_deterministic_per_seed_and_have_the_stated_sigma():
    p = parse_profile(DISPERSED)
    a, b = disperse(p, 7), disperse(p, 7)
    assert a[0] == b[0] and a[1] == b[1]
    assert disperse(p, 8)[1]["gyro_bias_deg_h"] != a[1]["gyro_bias_deg_h"]
    draws = np.array([disperse(p, s)[1]["gyro_bias_deg_h"] for s in range(1500)])
    assert draws.std() == pytest.approx(0.1, rel=0.05) and abs(draws.mean()) < 0.01
    assert np.allclose(np.array(a[0].gyros.bias_deg_h) - p.gyros.bias_deg_h, a[1]["gyro_bias_deg_h"])
    assert a[1]["gyro_scale_factor_ppm"] == [0.0] * 4          # no dispersion stated: none drawn
    assert disperse(parse_profile(BASE), 7) == (parse_profile(BASE), {})


TIMING = ("[dispersions]\nimu_clock_rate_error_abs_ppm_uniform = [10.0, 80.0]\nput_jitter_s_uniform = [0.0, 3.0e-4]\n"
          "first_pull_delay_s_uniform = [0.0, 0.002]\ninitial_phase_s_uniform = [0.0, 0.01]\n")


def test_timing_ranges_are_drawn_uniformly_and_leave_the_gaussian_draws_alone():
    gauss, timed = parse_profile(DISPERSED), parse_profile(DISPERSED + TIMING.replace("[dispersions]\n", ""))
    seeds = range(2000)
    profiles = [disperse(timed, s)[0] for s in seeds]
    rate = np.array([q.imu_clock.rate_error_ppm for q in profiles])
    for values, lo, hi in ((np.abs(rate), 10.0, 80.0), ([q.imu_clock.put_jitter_s for q in profiles], 0.0, 3e-4),
                           ([q.bus.first_pull_delay_s for q in profiles], 0.0, 0.002),
                           ([q.imu_clock.initial_phase_s for q in profiles], 0.0, 0.01)):
        v = (np.asarray(values) - lo) / (hi - lo)                 # U(0, 1) if drawn as stated
        assert v.min() >= 0 and v.max() <= 1
        assert np.histogram(v, bins=10, range=(0, 1))[0].min() > 150     # 200 expected per bin
    assert 0.45 < np.mean(rate > 0) < 0.55                               # both signs
    assert all(disperse(timed, s)[0].gyros == disperse(gauss, s)[0].gyros for s in range(5))
    assert disperse(timed, 3)[0] == disperse(timed, 3)[0]
    with pytest.raises(ProfileError, match="first_pull_delay_s_uniform"):
        parse_profile(BASE + "[dispersions]\nfirst_pull_delay_s_uniform = [0.0, 0.006]\n")


def test_scenario_uses_the_seeds_devices():
    p = parse_profile(DISPERSED)
    sc = Scenario(p, seed=4)
    truth = next(iter(sc.major_frames(1))).truth
    assert np.allclose(truth.gyro_bias_deg_h, sc.profile.gyros.bias_deg_h, atol=1e-9)
    assert not np.allclose(truth.gyro_bias_deg_h, p.gyros.bias_deg_h, atol=1e-3)


def test_body_bias_truth_uses_true_axes_and_working_gyros():
    """b = A_true c + p n (n: parity vector, A_true^T n = 0): the 4-gyro body bias is c whatever p;
    once gyro A dies the 3-gyro solution shows c + p A3^-1 n3 (no scale factors here: see below)."""
    mis = ((480, -272), (438, 308), (839, 266), (839, -302))
    axes = misaligned_axes(mis)
    c, p_amp = np.array([0.2, -0.1, 0.05]), 0.3
    n = np.linalg.svd(axes.T)[2][-1]
    b = axes @ c + p_amp * n
    text = BASE + f"bias_deg_h = {[float(x) for x in b]}\nscale_factor_ppm = [0.0, 0.0, 0.0, 0.0]\n" \
        "asym_scale_factor_ppm = [0.0, 0.0, 0.0, 0.0]\n" + "[[gyros.failures]]\ngyro = 'A'\nat_s = 1.5\nmode = 'dead'\n"
    text += f"[fsw_params]\ngyro_misalignment_arcsec = {[float(x) for x in np.ravel(mis)]}\n"   # calibrated
    frames = list(Scenario(parse_profile(text)).major_frames(3))
    assert np.allclose(frames[0].truth.bias_body_deg_h, c, atol=1e-9)
    expected = c + p_amp * np.linalg.solve(axes[1:], n[1:])
    assert np.allclose(frames[2].truth.bias_body_deg_h, expected, atol=1e-9)
    nominal = np.linalg.lstsq(misaligned_axes(np.zeros((4, 2))), b, rcond=None)[0]
    assert np.abs(nominal - c).max() > 1e-4         # nominal axes would be the wrong truth


def test_an_uncalibrated_fsw_s_bias_truth_holds_its_calibration_error_times_the_rate():
    """Misaligned, scaled gyros and an FSW loaded with no calibration: what its body rate shows
    beyond the true rate is pinv(A_nominal) [(1 + s) A_true w + b] - w, constant in a steady spin."""
    mis = ((480, -272), (438, 308), (839, 266), (839, -302))
    b, sf = np.array([0.3, -0.2, 0.1, 0.25]), np.array([200.0, -150.0, 100.0, 50.0])
    text = ('[run]\nname = "u"\nduration_s = 3.0\n[gyros]\nbrw_deg_h_rt_h = 0.0\n'
            f"bias_deg_h = {b.tolist()}\nscale_factor_ppm = {sf.tolist()}\nmisalignment_arcsec = {[list(m) for m in mis]}\n"
            "asym_scale_factor_ppm = [0.0, 0.0, 0.0, 0.0]\n")
    profile = parse_profile(text)
    frame = next(iter(Scenario(profile).major_frames(1)))
    w = np.degrees(np.asarray(frame.truth.att_rate[0], float)) * 3600.0           # deg/h, steady spin
    along = misaligned_axes(mis) @ w
    expected = np.linalg.pinv(misaligned_axes(np.zeros((4, 2)))) @ ((1 + sf * 1e-6) * along + b) - w
    assert np.allclose(frame.truth.bias_body_deg_h, expected, atol=1e-9)
    calibrated = np.linalg.lstsq(misaligned_axes(mis), b / (1 + sf * 1e-6), rcond=None)[0]
    assert np.abs(expected - calibrated).max() > 0.05     # the calibration error times 0.03 deg/s


@pytest.mark.parametrize("calibrated", [True, False])
def test_body_bias_truth_is_what_the_gyro_path_measures_with_the_calibration_loaded(calibrated):
    """Noise-free gyros with a 2 % scale factor and 1 deg/h biases, read through the FSW's own
    calibration and least squares: their mean body rate minus the true rate is the truth bias.
    Calibrated: the biases divided by the scale factors (undivided would be 0.01 deg/h off).
    Uncalibrated (no [fsw_params]): the scale-factor and misalignment errors times the rate too."""
    text = ('[run]\nname = "b"\nduration_s = 200.0\n[gyros]\narw_deg_rt_h = 0.0\nbrw_deg_h_rt_h = 0.0\n'
            'bias_deg_h = [1.0, -1.0, 1.0, 1.0]\nscale_factor_ppm = [20000.0, 0.0, 10000.0, 0.0]\n'
            'asym_scale_factor_ppm = [0.0, 5000.0, 0.0, 0.0]\n')
    g = parse_profile(text).gyros
    if calibrated:
        text += (f"[fsw_params]\ngyro_misalignment_arcsec = {np.ravel(g.misalignment_arcsec).tolist()}\n"
                 f"gyro_scale_factor_ppm = {list(g.scale_factor_ppm)}\ngyro_asym_scale_factor_ppm = {list(g.asym_scale_factor_ppm)}\n")
    sc = Scenario(parse_profile(text))
    cal = GyroCalibration.from_flight_params(np.ravel(g.misalignment_arcsec), g.scale_factor_ppm,
                                             g.asym_scale_factor_ppm) if calibrated else GyroCalibration()
    unwrapper, angles, sampled, truth = ImuUnwrapper(), [], {}, None
    for frame in sc.major_frames(200):
        truth = frame.truth
        sampled.update(zip(truth.msg_index.tolist(), truth.msg_sample_met))
        read = dict(zip(truth.pull_seq.tolist(), truth.pull_index.tolist()))
        obs = unwrapper.observe(frame.pulls)
        angles += [(read[seq], angle) for seq, angle in zip(obs.pull_seq.tolist(), obs.gyro_angle)]
    (first, a0), (last, a1) = angles[0], angles[-1]
    measured = body_increments(a1 - a0, np.ones(4, bool), cal)[0] / (sampled[last] - sampled[first])
    bias = (measured - np.radians(sc.profile.motion.segments[0].rate_deg_s)) * 180 / np.pi * 3600
    assert np.allclose(bias, truth.bias_body_deg_h, atol=2e-3)
    unscaled = body_bias_deg_h(truth.gyro_bias_deg_h, true_gyro_axes(sc.profile), np.ones(4, bool))
    assert np.abs(unscaled - truth.bias_body_deg_h).max() > (5e-3 if calibrated else 0.5)


def test_relative_misalignment_closed_forms():
    assert np.allclose(relative_misalignment_arcsec((0, 0, 0), (1333.4, -640.9, -428.3)),
                       (1333.4, -640.9, -428.3), atol=1e-9)
    # AST1 10" about body x, AST2 nominal: AST2 (boresight body +x, axes rotated 90 deg about y)
    # sees -10" about its own z
    assert np.allclose(relative_misalignment_arcsec((10, 0, 0), (0, 0, 0)), (0, 0, -10), atol=1e-3)


def _outcome(d: Path, scale: float, seed: int, seconds: int) -> RunOutcome:
    text = BASE + '[[criteria]]\nmetric = "attitude_error_max_arcsec"\nmax = 15.0\n'
    rng = np.random.default_rng(100 + seed)
    run = AttitudeRun(seconds=seconds, att_error=rng.standard_normal((seconds, 3)) * 5 * ARCSEC * scale,
                      bias_error=rng.standard_normal((seconds, 3)) * 0.01 * scale,
                      chi2=scale ** 2 * rng.chisquare(3, seconds))
    d.mkdir()
    record_attitude(d / "run.mcap", run, profile_text=text)
    summary, _ = analyse_recording(d / "run.mcap", d)          # what a run writes: summary and series
    return RunOutcome(seed, 0 if summary.passed else 1, str(d), 1.0, summary.to_dict())


def _outcomes(tmp_path, scale: float, n_runs: int = 3, seconds: int = 400) -> list[RunOutcome]:
    """n_runs synthetic runs (seeded: the same arguments give the same runs), each scored and written
    as a run writes it (summary, series and report), in worker processes one per core (each run's
    report figures take seconds)."""
    folders = [tmp_path / f"s{scale}_{seed}" for seed in range(n_runs)]
    with ProcessPoolExecutor(min(n_runs, cores()), mp_context=multiprocessing.get_context("fork")) as workers:
        return list(workers.map(_outcome, folders, [scale] * n_runs, range(n_runs), [seconds] * n_runs))


@pytest.fixture(scope="module")
def consistent_runs(tmp_path_factory) -> list[RunOutcome]:
    """_outcomes(scale 1.0) with its defaults, read (never changed) by more than one test."""
    return _outcomes(tmp_path_factory.mktemp("consistent"), 1.0)


def test_ensemble_nees_inside_for_consistent_runs_and_outside_for_overconfident(consistent_runs, tmp_path):
    good = aggregate("mc", ["att"], "synthetic", "serial", consistent_runs)
    nees = good.consistency["nees"]
    assert nees["samples"] == 3 * 400 and nees["mean_in_run_bounds"] == 1 and nees["mean_in_bounds"] == 1
    assert nees["runs"] == 3 and (nees["run_bound_low"], nees["run_bound_high"]) == pytest.approx(
        (chi2.ppf(0.025, 18) / 3, chi2.ppf(0.975, 18) / 3))
    assert nees["per_second_fraction_in_bounds"] > 0.9
    assert good.consistency["nis"]["mean_in_bounds"] == 1
    bad = aggregate("mc", ["att"], "synthetic", "serial", _outcomes(tmp_path, 2.0))
    assert bad.consistency["nees"]["mean"] == pytest.approx(24.0, rel=0.1)
    assert bad.consistency["nees"]["mean_in_run_bounds"] == 0
    assert bad.consistency["nees"]["per_second_fraction_in_bounds"] < 0.2
    assert bad.criteria[0]["passed_runs"] < 3 and bad.exit_code == 1


def test_run_interval_holds_for_errors_correlated_beyond_the_window():
    """A consistent filter whose errors decorrelate over 3000 s (a bias error), scored over 600 s
    in 20 runs: the runs-as-samples interval covers the ensemble mean NEES about 95 % of the time;
    the effective-sample one (autocorrelation estimated inside each window) is far too narrow."""
    rng = np.random.default_rng(5)
    ensembles, runs, seconds, dof, tau = 300, 20, 600, 6, 3000.0
    phi = np.exp(-1.0 / tau)
    z = rng.standard_normal((ensembles, runs, dof))
    nees = np.empty((ensembles, runs, seconds))
    for k in range(seconds):             # stationary AR(1), unit variance per component
        z = phi * z + np.sqrt(1 - phi ** 2) * rng.standard_normal(z.shape) if k else z
        nees[:, :, k] = np.sum(z ** 2, axis=2)
    low, high = chi2_mean_interval(dof, runs)
    means = nees.mean(axis=(1, 2))
    run_coverage = np.mean((means >= low) & (means <= high))
    n_eff = np.array([[seconds / autocorrelation_time(nees[e, r]) for r in range(runs)] for e in range(40)])
    eff = [chi2_mean_interval(dof, n) for n in n_eff.sum(axis=1)]
    eff_coverage = np.mean([lo <= m <= hi for (lo, hi), m in zip(eff, means[:40])])
    assert run_coverage >= 0.93
    assert eff_coverage < 0.8


def test_final_error_spread_against_sigma(tmp_path):
    e = aggregate("mc", ["att"], "synthetic", "serial", _outcomes(tmp_path, 1.0, n_runs=8, seconds=20))
    sp = e.final_error_spread["bias_deg_h"]
    assert sp["runs"] == 8 and sp["filter_sigma_rms"] == pytest.approx([0.01] * 3, rel=1e-5)
    errors = np.array(sp["errors"])
    assert sp["rms_over_sigma"] == pytest.approx(np.sqrt(np.mean(errors ** 2, axis=0)) / 0.01, rel=1e-5)
    assert sp["ratio_bound_low"] < 1.0 < sp["ratio_bound_high"]


SHORT = """[run]
name = "mc-short"
duration_s = 5.0
[dispersions]
gyro_bias_deg_h = 0.05
[[criteria]]
name = "no valid IMU sample rejected"
metric = "rejected_samples"
max = 0
"""


def test_hil_montecarlo_three_seeds_end_to_end(tmp_path, capsys):
    profile = tmp_path / "short.toml"
    profile.write_text(SHORT)
    out = tmp_path / "mc"
    code = main(["montecarlo", str(profile), "--fsw", "build49", "--seeds", "3", "--first-seed", "5",
                 "--jobs", "2", "--out", str(out), "--no-progress", "--no-figures"])
    ensemble = json.loads((out / "ensemble.json").read_text())
    assert [r["seed"] for r in ensemble["runs"]] == [5, 6, 7]
    assert (out / "profile.toml").read_text() == SHORT        # the copy every run read
    assert all((out / f"seed_{s}" / "summary.json").exists() for s in (5, 6, 7))
    seeds = {json.loads((out / f"seed_{s}" / "summary.json").read_text())["seed"] for s in (5, 6, 7)}
    assert seeds == {5, 6, 7}
    assert ensemble["criteria"][0]["runs"] == 3
    assert code == ensemble["exit_code"] and code in (0, 1)
    suite = ET.parse(out / "junit.xml").getroot().find("testsuite")
    assert any("pass rate" in case.get("name") for case in suite.iter("testcase"))
    assert "Monte Carlo mc-short" in (out / "ensemble.html").read_text()


def test_hil_montecarlo_broken_run_exits_3_and_bad_args_2(tmp_path):
    profile = tmp_path / "short.toml"
    profile.write_text(SHORT)
    out = tmp_path / "mc"
    assert main(["montecarlo", str(profile), "--fsw-cmd", "false", "--seeds", "1", "--out", str(out),
                 "--no-progress", "--no-figures"]) == 3
    assert json.loads((out / "ensemble.json").read_text())["runs"][0]["broken"] is True
    assert main(["montecarlo", str(profile), "--fsw", "build99", "--seeds", "2"]) == 2
    with pytest.raises(SystemExit) as err:
        main(["montecarlo", str(profile), "--seeds", "0"])
    assert err.value.code == 2


@pytest.mark.parametrize("scale, reading", [(1.0, "inside"), (3.0, "OUTSIDE")])
def test_the_ensemble_report_leads_with_its_verdict_and_the_interval_it_judges_by(request, tmp_path, scale, reading):
    from harness.ensemble_report import write_ensemble
    outcomes = request.getfixturevalue("consistent_runs") if scale == 1.0 else _outcomes(tmp_path, scale)
    ensemble = aggregate("mc", ["att"], "synthetic", "serial", outcomes)
    html = write_ensemble(ensemble, outcomes, tmp_path)["report"].read_text()
    nees = ensemble.consistency["nees"]
    judged = (f"ensemble NEES mean {nees['mean']:.3g} {reading} its 95 % interval "
              f"[{nees['run_bound_low']:.3g}, {nees['run_bound_high']:.3g}] with the 3 runs")
    runs_pass = all(o.exit_code == 0 for o in outcomes)
    verdict = "PASS" if runs_pass and reading == "inside" else "FAIL"
    clean = sum(o.exit_code == 0 for o in outcomes)
    assert f"{clean} of 3 runs passed every criterion" in html
    banner = html.index(f"Monte Carlo mc: {verdict}")
    assert banner < html.index(judged) < html.index("<table")           # verdict and interval come first
    assert html.count("diagnostic:") == 2 * 3                            # two labelled intervals per test
    assert "mean_in_bounds" not in html                                  # no raw flags beside the verdict
