"""1 Hz attitude task against emulator truth: consistency, bias, gating, reset, tracker-only mode,
three-gyro operation, quantised tracker covariance (AAS 06-086, Build 4.9 performance, Fig 15).

IMU time tags are the truth sampling instants (msg_sample_met): the time-tag correctors are tested
elsewhere. Gyro calibration flight parameters are the profile's true values (a perfect ground
calibration), so the bias state sees only the gyro biases.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from devices.gyro_model import misaligned_axes
from harness.profile import parse_profile
from harness.scenario import Scenario
from fsw_inputs import frame_inputs
from icd.bulk import from_record, to_records
from icd.messages import GYRO_LSB_RAD, GYRO_VALID_BITS, QUATERNION_LSB, TrackerMessage
from fsw_under_test.attitude import AttitudeEstimator, EstimatorParams, ImuSamples, Status
from fsw_under_test.attitude.build47_flaws import Build47Estimator
from fsw_under_test.attitude.gyro_rates import GyroCalibration
from fsw_under_test.attitude.tracker_meas import Measurements, TrackerParams

ARCSEC = np.pi / 648_000
START = 10_000
FINE_LSB = (1e-12, 1e-12, 1e-11)            # covariance coding fine enough to be exact
SIGMA_CROSS2 = (4.5 * ARCSEC) ** 2


def profile(extra: str = "", ast1: str = f"cov_lsb_rad2 = {list(FINE_LSB)}", gyros: str = ""):
    return parse_profile(f'[run]\nname = "att"\nduration_s = 3600\n{extra}\n'
                         f'[trackers.ast1]\n{ast1}\n[gyros]\n{gyros}\n')


def params_for(prof, cov_scale=FINE_LSB, cov_bias=(0.0, 0.0, 0.0)) -> EstimatorParams:
    g = prof.gyros
    cal = GyroCalibration.from_flight_params(g.misalignment_arcsec, g.scale_factor_ppm, g.asym_scale_factor_ppm)
    return EstimatorParams(calibration=cal, tracker=TrackerParams(tuple(cov_scale), tuple(cov_bias)))


class Feeder:
    """Scenario frames -> estimator inputs: new messages only, counters unwrapped, truth tags."""

    def __init__(self) -> None:
        self.last_index, self.raw, self.counts = None, None, None

    def second(self, frame) -> tuple[ImuSamples, list]:
        """(samples, [(tracker name, TrackerMessage)]) of one major frame."""
        t, samples = frame.truth, []
        pulls, records, names = frame_inputs(frame)
        trackers = [(name, from_record(TrackerMessage, r)) for name, r in zip(names, records)]
        for k, pull in enumerate(pulls):
            idx = int(t.pull_index[k])
            if idx == self.last_index:
                continue                                     # stale pull
            imu = pull["imu"]
            raw = imu["gyro"].astype(np.int64)
            step = (raw - self.raw + 32768) % 65536 - 32768 if self.raw is not None else 0
            self.counts = raw.astype(float) if self.raw is None else self.counts + step
            self.raw, self.last_index = raw, idx
            met = float(t.msg_sample_met[t.msg_index == idx][0])
            valid = np.array([bool(imu["status"] & b) for b in GYRO_VALID_BITS])
            samples.append((met, self.counts * GYRO_LSB_RAD, valid))
        return samples_of(samples), trackers


def samples_of(rows: list[tuple]) -> ImuSamples:
    """ImuSamples of (met, gyro angles, gyro valid) rows, none rejected."""
    if not rows:
        return ImuSamples.empty()
    met, angle, valid = zip(*rows)
    return ImuSamples(np.array(met), np.array(angle), np.array(valid), np.zeros(len(rows), bool))


def run(prof, est, seconds, mutate=None, on_second=None):
    """Run est over the scenario; mutate(second_index, samples, trackers) may alter the inputs."""
    feeder, outs, truths = Feeder(), [], []
    for frame in Scenario(prof).major_frames(seconds):
        i = frame.second - START
        if on_second:
            on_second(i, est)
        samples, trackers = feeder.second(frame)
        if mutate:
            samples, trackers = mutate(i, samples, trackers)
        names = [name for name, _ in trackers]
        outs.append(est.step(frame.second, samples, names, to_records(TrackerMessage, [m for _, m in trackers])))
        truths.append(frame.truth)
    return outs, truths


def att_error(out, truth) -> np.ndarray:
    """Rotation vector estimate^-1 * truth (body, rad) at the end of the second."""
    return (Rotation.from_quat(out.q).inv() * Rotation.from_quat(truth.att_q[-1])).as_rotvec()


def body_bias_truth(prof, truth, valid=(True,) * 4) -> np.ndarray:
    axes = misaligned_axes(prof.gyros.misalignment_arcsec)[list(valid)]
    return np.linalg.lstsq(axes, truth.gyro_bias_deg_h[list(valid)], rcond=None)[0]


@pytest.fixture(scope="module")
def ea_run():
    prof = profile()
    est = AttitudeEstimator(params_for(prof))
    return prof, est, *run(prof, est, 600)


def test_attitude_error_is_consistent_with_covariance(ea_run):
    prof, est, outs, truths = ea_run
    picks = range(60, 600, 30)                      # ~independent samples after convergence
    nees = [att_error(outs[i], truths[i]) @ (att_error(outs[i], truths[i]) / outs[i].cov_diag[:3]) for i in picks]
    n = len(nees)
    lo, hi = chi2.ppf(0.005, 3 * n) / n, chi2.ppf(0.995, 3 * n) / n
    assert lo < np.mean(nees) < hi, (np.mean(nees), lo, hi)
    assert all(o.status == Status.GOOD for o in outs)


def test_bias_converges_to_truth_within_3_sigma(ea_run):
    prof, est, outs, truths = ea_run
    err = outs[-1].bias_deg_h - body_bias_truth(prof, truths[-1])
    sigma = np.sqrt(outs[-1].cov_diag[3:]) * 180 / np.pi * 3600
    assert np.all(np.abs(err) < 3 * sigma), (err, sigma)
    assert np.all(np.abs(err) < 0.02), err
    assert abs(body_bias_truth(prof, truths[-1])[0]) > 0.1        # a real bias was there to find


def _rotate(msg, angle_arcsec_body):
    q = Rotation.from_quat(np.array(msg.q) * QUATERNION_LSB) * Rotation.from_rotvec(np.asarray(angle_arcsec_body) * ARCSEC)
    q = q.as_quat()
    q = -q if q[3] < 0 else q
    return replace(msg, q=tuple(int(x) for x in np.round(q / QUATERNION_LSB)))


def test_chi_square_gate_rejects_a_wrong_measurement():
    prof = profile()
    bad_second = 120

    def mutate(i, samples, trackers):
        if i == bad_second:
            trackers[4] = (trackers[4][0], _rotate(trackers[4][1], (60.0, 0.0, 0.0)))
        return samples, trackers

    outs, truths = run(prof, AttitudeEstimator(params_for(prof)), 130, mutate)
    o = outs[bad_second]
    assert (o.accepted, o.rejected) == (9, 1) and o.status == Status.GOOD   # the latest one was fine
    assert sum(x.rejected for x in outs) == 1
    err = att_error(o, truths[bad_second]) / ARCSEC
    assert np.all(np.abs(err[:2]) < 3 * np.sqrt(o.cov_diag[:2]) / ARCSEC)


def test_reset_after_50_s_without_an_accepted_measurement_forces_the_next_one_in():
    prof = profile()
    shift = 100                                       # from then on every measurement is 300" off

    def mutate(i, samples, trackers):
        if i >= shift:
            trackers = [(n, _rotate(m, (300.0, 0.0, 0.0))) for n, m in trackers]
        return samples, trackers

    outs, truths = run(prof, AttitudeEstimator(params_for(prof)), 200, mutate)
    resets = [i for i, o in enumerate(outs) if o.reset]
    # last acceptance at epoch shift - 0.1: the first measurement more than 50 s later (shift + 50.0)
    # resets the filter and is itself forced in; the rest agree with it
    assert resets == [shift + 50]
    assert all(o.status == Status.TRACKER_REJECTED and o.rejected == 10 for o in outs[shift:shift + 50])
    assert all(o.status == Status.GOOD and o.rejected == 0 for o in outs[shift + 50:])
    err = att_error(outs[-1], truths[-1]) / ARCSEC   # now following the (shifted) tracker
    assert abs(err[0] + 300.0) < 5.0, err


def test_outage_longer_than_50_s_resets_once_on_the_first_valid_measurement():
    prof = profile(ast1=f"cov_lsb_rad2 = {list(FINE_LSB)}\noutages = [[100.0, 180.0]]")
    outs, truths = run(prof, AttitudeEstimator(params_for(prof)), 260)
    resets = [i for i, o in enumerate(outs) if o.reset]
    first_valid = next(i for i in range(100, 260) if outs[i].status & 0x2)
    assert 178 <= first_valid <= 181 and resets == [first_valid]
    assert all(o.status == Status.IMU_ONLY for o in outs[101:first_valid])
    assert outs[first_valid].status == Status.GOOD and outs[first_valid].rejected == 0
    err = np.array([att_error(o, t) for o, t in zip(outs[first_valid + 30:], truths[first_valid + 30:])]) / ARCSEC
    sig = np.sqrt(np.array([o.cov_diag[:3] for o in outs[first_valid + 30:]])) / ARCSEC
    assert np.mean(np.sum((err / sig) ** 2, axis=1)) < chi2.ppf(0.999, 3)


def test_outage_shorter_than_50_s_does_not_reset():
    prof = profile(ast1=f"cov_lsb_rad2 = {list(FINE_LSB)}\noutages = [[100.0, 140.0]]")
    outs, _ = run(prof, AttitudeEstimator(params_for(prof)), 160)
    assert not any(o.reset for o in outs)
    assert all(o.status == Status.GOOD for o in outs[142:])


def test_tracker_only_mode_with_two_failed_gyros():
    fail = 'failures = [{gyro = "A", at_s = 60.0, mode = "dead"}, {gyro = "C", at_s = 61.5, mode = "dead"}]'
    prof = profile(gyros=fail)
    outs, truths = run(prof, AttitudeEstimator(params_for(prof)), 120)
    assert all(o.status == Status.GOOD for o in outs[:60])
    assert all(o.status == Status.TRACKER_ONLY for o in outs[62:])
    errs = np.array([att_error(o, t) for o, t in zip(outs[62:], truths[62:])]) / ARCSEC
    # the latest measurement carried 0.1 s on the tracker rate: about tracker noise (4.5, 4.5, 41)
    assert np.all(np.abs(errs).max(axis=0) < [20, 20, 170]), np.abs(errs).max(axis=0)
    rate_err = np.array([o.rate - t.att_rate[-1] for o, t in zip(outs[62:], truths[62:])]) / ARCSEC
    # LS slope over 10 samples 0.1 s apart: sigma = sigma_meas * sqrt(12 / 990) / 0.1 s
    sigma = np.array([4.5, 4.5, 41.0]) * np.sqrt(12 / 990) / 0.1
    assert np.all(np.abs(rate_err).max(axis=0) < 4 * sigma), (np.abs(rate_err).max(axis=0), sigma)


def test_tracker_only_mode_during_a_gyro_data_outage_and_back():
    prof = profile()

    def mutate(i, samples, trackers):
        return (ImuSamples.empty() if 100 <= i < 130 else samples), trackers

    outs, truths = run(prof, AttitudeEstimator(params_for(prof)), 200, mutate)
    assert [o.status for o in outs[100:130]] == [Status.TRACKER_ONLY] * 30
    assert all(o.status == Status.GOOD for o in outs[130:])
    assert outs[130].accepted == 10                  # restart: first one forced, the rest consistent
    err = np.array([att_error(o, t) for o, t in zip(outs[160:], truths[160:])]) / ARCSEC
    sig = np.sqrt(np.array([o.cov_diag[:3] for o in outs[160:]])) / ARCSEC
    assert np.mean(np.sum((err / sig) ** 2, axis=1)) < chi2.ppf(0.999, 3)
    bias_err = outs[-1].bias_deg_h - body_bias_truth(prof, truths[-1])
    assert np.all(np.abs(bias_err) < 0.05), bias_err          # the bias was kept across the outage


def test_three_gyro_operation_after_one_failure():
    prof = profile(gyros='failures = [{gyro = "A", at_s = 100.0, mode = "dead"}]')
    outs, truths = run(prof, AttitudeEstimator(params_for(prof)), 500)
    assert all(o.status == Status.GOOD for o in outs)
    three = (False, True, True, True)
    before, after = body_bias_truth(prof, truths[99]), body_bias_truth(prof, truths[-1], three)
    assert np.max(np.abs(after - before)) > 0.2      # the gyro set changed the body-frame bias
    err = outs[-1].bias_deg_h - after
    sigma = np.sqrt(outs[-1].cov_diag[3:]) * 180 / np.pi * 3600
    assert np.all(np.abs(err) < 3 * sigma) and np.all(np.abs(err) < 0.02), (err, sigma)
    e = att_error(outs[-1], truths[-1])
    assert e @ (e / outs[-1].cov_diag[:3]) < chi2.ppf(0.999, 3)


# --- Fig 15: quantised cross-boresight covariance ----------------------------------------------
# Each reported sigma is spread 10 %; with lsb = 1.79 sigma^2 a term rounds to 0 when the sigma is
# reported 5.5 % low or more (29 % of the time), so one measurement in two has a zero term.
QUANT_LSB = 1.788 * SIGMA_CROSS2
QUANT_AST1 = f"cov_lsb_rad2 = [{QUANT_LSB}, {QUANT_LSB}, {QUANT_LSB}]\nreported_sigma_spread = 0.1"
WARMUP = 100


def _quantised_run(est_cls, final_bias):
    """Converge with readable covariances, then load the flight parameters under test (a filter
    started on zero variances locks onto a falsely certain bias: see the report)."""
    prof = profile(ast1=QUANT_AST1)
    fixed = params_for(prof, (QUANT_LSB,) * 3, (QUANT_LSB / 2, QUANT_LSB / 2, 0.0))
    final = params_for(prof, (QUANT_LSB,) * 3, final_bias)
    est = est_cls(fixed)

    def load(i, e):
        if i == WARMUP:
            e.load_params(replace(final, process_noise_factor=e.p.process_noise_factor))

    outs, _ = run(prof, est, WARMUP + 300, on_second=load)
    acc = sum(o.accepted for o in outs[WARMUP:])
    rej = sum(o.rejected for o in outs[WARMUP:])
    return rej / (acc + rej), np.array([int(o.status) for o in outs[WARMUP:]]), outs


def test_quantised_covariance_rejects_about_half_and_toggles_6_7():
    frac, status, outs = _quantised_run(AttitudeEstimator, (0.0, 0.0, 0.0))
    assert 0.35 < frac < 0.65, frac
    assert set(status) == {6, 7} and 0.35 < np.mean(status == 6) < 0.65
    assert np.sum(np.diff(status) != 0) > 100                    # toggling, not two regimes
    assert not any(o.reset for o in outs)


def test_covariance_fix_flight_parameters_remove_the_rejections():
    frac, status, _ = _quantised_run(AttitudeEstimator, (QUANT_LSB / 2, QUANT_LSB / 2, 0.0))
    assert frac < 0.02, frac
    assert np.mean(status == 7) > 0.98


def test_build47_propagates_on_tracker_rates_and_has_no_tracker_only_mode():
    fail = 'failures = [{gyro = "A", at_s = 30.0, mode = "dead"}, {gyro = "C", at_s = 30.0, mode = "dead"}]'
    prof = profile(gyros=fail)
    est = Build47Estimator(params_for(prof))
    outs, truths = run(prof, est, 60)
    assert all(o.status & 0x4 for o in outs)                     # never "IMU bad"
    assert est.tracker_rate_intervals > 25 * 99
    assert est.p.process_noise_factor == 10.0
    err = np.array([att_error(o, t) for o, t in zip(outs[35:], truths[35:])]) / ARCSEC
    assert np.all(np.isfinite(err)) and np.max(np.abs(err)) < 600


def test_quantised_covariance_from_the_start_neither_locks_out_nor_resets():
    """Zero-variance measurements cannot start the filter nor be gated before it has converged:
    started on quantised covariances it still rejects about half (Fig 15) and stays healthy."""
    prof = profile(ast1=QUANT_AST1)
    outs, truths = run(prof, AttitudeEstimator(params_for(prof, (QUANT_LSB,) * 3)), 300)
    assert not any(o.reset for o in outs)
    acc, rej = sum(o.accepted for o in outs[60:]), sum(o.rejected for o in outs[60:])
    assert 0.35 < rej / (acc + rej) < 0.65, rej / (acc + rej)
    err = np.array([att_error(o, t) for o, t in zip(outs[60:], truths[60:])]) / ARCSEC
    assert np.all(np.sqrt(np.mean(err[:, :2] ** 2, axis=0)) < 4.5), err   # under the tracker's cross noise
    bias_err = outs[-1].bias_deg_h - body_bias_truth(prof, truths[-1])
    assert np.all(np.abs(bias_err[:2]) < 0.05), bias_err


def test_a_zero_variance_measurement_cannot_initialise_the_filter():
    prof = profile()

    def mutate(i, samples, trackers):            # the first 3 s report a zero cross-boresight term
        if i < 3:
            trackers = [(n, replace(m, cov=(0, m.cov[1], m.cov[2]))) for n, m in trackers]
        return samples, trackers

    outs, truths = run(prof, AttitudeEstimator(params_for(prof)), 6, mutate)
    assert all(np.isnan(o.q).all() and o.rejected == 10 and o.accepted == 0 for o in outs[:3])
    assert outs[3].accepted == 10
    e = att_error(outs[5], truths[5])
    assert e @ (e / outs[5].cov_diag[:3]) < chi2.ppf(0.999, 3)


def test_build47_substituted_rate_is_a_one_second_least_squares_fit_with_its_covariance():
    """Quaternions 0.1 s apart over the last second, 41" noise: the slope's spread matches its reported covariance,
    the closed form sigma sqrt(12 / (n (n^2 - 1))) / dt (a two-point difference would be 5x worse)."""
    rng, rate, sigma = np.random.default_rng(3), np.array([0.0, 5e-4, 0.0]), 41.0 * ARCSEC
    r = np.eye(3) * sigma ** 2
    fits = []
    for _ in range(400):
        q = Rotation.from_rotvec([rate * 0.1 * k + rng.normal(0, sigma, 3) for k in range(12)]).as_quat()
        ms = Measurements(np.array(["ast1"] * 12), 0.1 * np.arange(12), q, q, np.tile(r, (12, 1, 1)),
                          np.full((12, 3), sigma ** 2))
        fit_rate, fit_cov = Build47Estimator.tracker_rates_at(ms, np.array([1.15]))
        fits.append((fit_rate[0], fit_cov[0]))
    slopes = np.array([f[0] for f in fits])
    closed = sigma * np.sqrt(12 / (11 * 120)) / 0.1        # 11 epochs span the last second
    assert np.allclose(np.sqrt(np.diag(fits[0][1])), closed, rtol=1e-6)
    assert np.allclose(slopes.std(axis=0), closed, rtol=0.15), (slopes.std(axis=0), closed)
    assert np.allclose(slopes.mean(axis=0), rate, atol=4 * closed / np.sqrt(400))


def test_gyro_propagation_adds_no_walk_at_second_boundaries():
    """Noise-free, quantised gyros on the true IMU timing (samples never on the second boundary)
    and a zero bias known exactly: 600 s of gyro-only propagation must keep the attitude to the
    gyros' quantisation. Carrying each second's extrapolation to the boundary into the next
    second would lock one interval's quantisation error, scaled up, in every second: a walk of
    ~0.5 arcsec here."""
    prof = profile(gyros="arw_deg_rt_h = 0.0\nbrw_deg_h_rt_h = 0.0\nbias_deg_h = [0.0, 0.0, 0.0, 0.0]")

    def known_bias(i, est):
        if i == 2:
            est.filter.bias = (0.0, 0.0, 0.0)

    def trackers_first_second_only(i, samples, trackers):
        return samples, trackers if i < 2 else []

    outs, truths = run(prof, AttitudeEstimator(params_for(prof)), 600, trackers_first_second_only, known_bias)
    def inertial_error(i):     # the body-frame error turns with the spin; q_true q_est^-1 does not
        return (Rotation.from_quat(truths[i].att_q[-1]) * Rotation.from_quat(outs[i].q).inv()).as_rotvec()

    drift = [(inertial_error(i) - inertial_error(2)) / ARCSEC for i in range(2, 600)]
    late_rms = np.sqrt(np.mean(np.square(drift[-200:]), axis=0))
    assert np.all(late_rms < 0.04), late_rms
    assert all(o.status == Status.IMU_ONLY for o in outs[2:])
