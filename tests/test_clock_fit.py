"""The window-bracket time-tag corrector (fsw_under_test.clock_fit, .ours) against emulator truth.

Runs feed the real scenario's pulls to the FSW objects without a link (not under test here; the
runs of the module go to worker processes, one per core) and compare each published time tag
with the true sampling MET of the message read.
"""
from __future__ import annotations

import math
import multiprocessing
import pickle
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from fsw_inputs import NO_TRACKERS, frame_inputs
from run_pool import cores, param, selected
from fsw_under_test.build49 import Build49
from fsw_under_test.bracket_likelihood import bracket_terms
from fsw_under_test.clock_fit import FitConfig, WindowBracketFit
from fsw_under_test.ours import Ours
from harness.dispersions import disperse
from harness.profile import Profile, load_profile, parse_profile
from harness.scenario import Scenario
from icd.messages import SAMPLE_TAG_VALID

PROFILES = Path(__file__).resolve().parents[1] / "profiles"
LOST_PULL_PROBABILITY = 0.01     # noisy-bus emulation in process: dropped + corrupted frames
SCORED_S = 300.0                 # profile runs are cut this long after their warm-up (test time)


@dataclass
class Tags:
    second: np.ndarray      # second of each tagged sample
    error: np.ndarray       # FSW tag - true sampling MET, s
    drift_ppm: np.ndarray   # per second, as published
    valid: np.ndarray       # SAMPLE_TAG_VALID of each sample


def run(fsws: list, profile: Profile, duration_s: float | None = None, lost: float = 0.0,
        valid_only: bool = True) -> list[Tags]:
    """Feed the same pulls to every FSW; per FSW, the tag errors of the samples flagged
    SAMPLE_TAG_VALID (of every sample with valid_only False)."""
    rng = np.random.default_rng(7)
    rows = [([], [], [], []) for _ in fsws]
    for frame in Scenario(profile).major_frames(duration_s):
        t = frame.truth
        sample_met = dict(zip(t.msg_index.tolist(), t.msg_sample_met))
        index_of = dict(zip(t.pull_seq.tolist(), t.pull_index.tolist()))
        pulls = frame_inputs(frame)[0]
        pulls = pulls[[rng.random() >= lost for _ in pulls]]
        for fsw, (sec, err, drift, valid) in zip(fsws, rows):
            report = fsw.on_second(frame.second, pulls, NO_TRACKERS, [])
            drift.append(report.drift_ppm)
            for s in report.samples:
                flagged = bool(s["flags"] & SAMPLE_TAG_VALID)
                if (flagged or not valid_only) and index_of[int(s["pull_seq"])] in sample_met:
                    sec.append(frame.second)
                    err.append(s["time_tag"] - sample_met[index_of[int(s["pull_seq"])]])
                    valid.append(flagged)
    return [Tags(np.array(s), np.array(e), np.array(d), np.array(v, bool)) for s, e, d, v in rows]


def rms_after_warmup(tags: Tags, profile: Profile) -> float:
    keep = tags.second >= profile.run.start_met + profile.scoring.warmup_s
    return float(np.sqrt(np.mean(tags.error[keep] ** 2)))


# --- the likelihood against its closed form ---------------------------------------------

def test_bracket_terms_match_the_exponential_delay_probability():
    """log P(lo < delta + d <= hi), d ~ Exp(mu), from the CDF directly; derivatives by differences."""
    mu, lo, hi = 1.1e-4, np.full(5, -0.004), np.full(5, 0.006)
    delta = np.array([-0.0045, -0.0041, 0.0, 0.0055, 0.00599])
    cdf = lambda x: np.where(x > 0, 1.0 - np.exp(-np.maximum(x, 0.0) / mu), 0.0)
    value, d1, d2 = bracket_terms(delta, lo, hi, 1.0 / mu)
    np.testing.assert_allclose(value, np.log(cdf(hi - delta) - cdf(lo - delta)), rtol=1e-9, atol=1e-12)
    h = 1e-9
    v_plus, d1_plus, _ = bracket_terms(delta + h, lo, hi, 1.0 / mu)
    v_minus, d1_minus, _ = bracket_terms(delta - h, lo, hi, 1.0 / mu)
    np.testing.assert_allclose(d1, (v_plus - v_minus) / (2 * h), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(d2, (d1_plus - d1_minus) / (2 * h), rtol=1e-3, atol=1.0)


# --- accuracy and Build 4.9 on the bench's profiles --------------------------------------

PROFILE_LIMITS_S = {          # ours, RMS after the profile's warm-up
    "paper_burst": 10e-6,
    "fast_clock": 12e-6,      # 7-10 us over seeds; the tail precedes the burst here
    "zero_jitter": 5e-6,
    "rollover_stress": 15e-6,
    "noisy_bus": 50e-6,       # warm-up 250 s: scored from one burst on, before the second
}


def profile_tags(name: str):
    profile = load_profile(PROFILES / f"{name}.toml")
    lost = LOST_PULL_PROBABILITY if name == "noisy_bus" else 0.0
    duration = min(profile.run.duration_s, profile.scoring.warmup_s + SCORED_S)
    ours, b49 = run([Ours(), Build49()], profile, duration, lost=lost)
    return name, profile, ours, b49


@pytest.fixture(scope="module")
def runs(request):
    """The in-process runs the selected tests of this module read, on every core at once (each
    run is one process's Python; the tests wait for their own): fixture name -> param -> future."""
    jobs = {"profile_run": profile_tags, "corner_run": corner_tags, "sweep_run": sweep_tags}
    futures: dict[str, dict] = {name: {} for name in jobs}
    with ProcessPoolExecutor(cores(), mp_context=multiprocessing.get_context("fork")) as pool:
        for item in selected(request):
            for name in set(jobs) & set(item.fixturenames):
                value = param(item, name)
                if value not in futures[name]:
                    futures[name][value] = pool.submit(jobs[name], value)
        yield futures


def _result(request, runs):
    """The requesting fixture's run (fixture name and param), awaited."""
    return runs[request.fixturename][request.param].result()


@pytest.fixture(scope="module", params=sorted(PROFILE_LIMITS_S))
def profile_run(request, runs):
    return _result(request, runs)


def test_ours_within_limit_and_never_worse_than_build49(profile_run):
    name, profile, ours, b49 = profile_run
    rms, rms49 = rms_after_warmup(ours, profile), rms_after_warmup(b49, profile)
    assert rms <= PROFILE_LIMITS_S[name], f"{name}: ours {rms * 1e6:.2f} us RMS"
    assert rms <= rms49, f"{name}: ours {rms * 1e6:.2f} us, Build 4.9 {rms49 * 1e6:.2f} us"


def true_rate_ppm(profile: Profile, elapsed_s: np.ndarray) -> np.ndarray:
    """dtau/dt - 1 of the profile's IMU clock, elapsed_s after its first sample."""
    c = profile.imu_clock
    phase = 2 * np.pi * elapsed_s / c.wander_period_s + np.radians(c.wander_phase_deg)
    return c.rate_error_ppm + c.wander_ppm * np.sin(phase)


def test_published_drift_matches_the_profile_clock(profile_run):
    name, profile, ours, _ = profile_run
    end = len(ours.drift_ppm) - profile.imu_clock.initial_phase_s
    assert ours.drift_ppm[-1] == pytest.approx(true_rate_ppm(profile, np.array(end)), abs=0.1)


def test_tracks_a_wander_four_times_the_default():
    """2 ppm of thermal wander (default 0.5): the tags stay within tens of microseconds and the
    published rate follows the true rate (closer as the window fills with bursts)."""
    profile = parse_profile('[run]\nname = "wander"\nduration_s = 1000.0\n'
                            '[imu_clock]\nwander_ppm = 2.0\nwander_phase_deg = 0.0\n')
    (tags,) = run([Ours()], profile)
    after = tags.second >= profile.run.start_met + 450
    assert np.sqrt(np.mean(tags.error[after] ** 2)) < 25e-6
    elapsed = np.arange(len(tags.drift_ppm)) + 1.0 - profile.imu_clock.initial_phase_s
    true_ppm = true_rate_ppm(profile, elapsed)
    error = np.abs(tags.drift_ppm - true_ppm)
    assert error[elapsed > 300].max() < 0.5 and error[elapsed > 750].max() < 0.05
    assert np.ptp(true_ppm[elapsed > 300]) > 0.7      # the wander really moved that much


# --- causality and bounded memory --------------------------------------------------------

def test_tags_of_a_second_do_not_depend_on_later_data():
    profile = parse_profile('[run]\nname = "causal"\nduration_s = 250.0\nseed = 11\n')
    (full,) = run([Ours()], profile, 250.0, valid_only=False)
    (cut,) = run([Ours()], profile, 220.0, valid_only=False)
    n = len(cut.error)
    assert np.all(full.second[:n] == cut.second) and full.second[n] > cut.second[-1]
    np.testing.assert_array_equal(full.error[:n], cut.error)


def test_state_stays_bounded_over_a_long_run():
    profile = parse_profile('[run]\nname = "long"\nduration_s = 600.0\n[imu_clock]\nrate_error_ppm = -150.0\n')
    fsw = Ours(FitConfig(capacity=1500, window_s=300.0))     # bursts every 67 s
    sizes, sizes_state = [], []
    for i, frame in enumerate(Scenario(profile).major_frames()):
        fsw.on_second(frame.second, frame_inputs(frame)[0], NO_TRACKERS, [])
        if i in (250, 599):
            sizes.append(len(pickle.dumps(fsw)))
            sizes_state.append(fsw.fit.state_size())
    assert fsw.fit.buffer.size == 1500           # the ring is full: older constraints overwritten
    assert sizes_state[0] == sizes_state[1]
    assert abs(sizes[1] - sizes[0]) < 0.01 * sizes[0]
    assert abs(fsw.fit.rate_error_ppm + 150.0) < 1.0


def test_recentring_keeps_the_clock_polynomial_and_its_rate():
    """The fit re-expresses delta(v) about the newest data each refit (a Taylor shift of every
    coefficient): the MET of any IMU time, and the published rate (the derivative), must not
    move; the rate checked against a central difference of met_of."""
    fit = WindowBracketFit()
    fit.anchor, fit._last_tau = (0.0, 1000.0), 900.0
    fit.beta = np.array([3e-3, 8e-3, -2e-6, 5e-8, -3e-9, 1e-10])[:len(fit.beta)]
    taus = np.array([0.0, 250.0, 900.0, 1500.0])
    before, rate = fit.met_of(taus), fit.rate_error_ppm
    fit._recentre(640.0)
    np.testing.assert_allclose(fit.met_of(taus), before, rtol=0, atol=1e-12)
    assert fit.rate_error_ppm == pytest.approx(rate, abs=1e-9)
    h = 1.0
    dt_dtau = (fit.met_of(900.0 + h) - fit.met_of(900.0 - h)) / (2 * h)
    assert fit.rate_error_ppm == pytest.approx((1.0 / dt_dtau - 1.0) * 1e6, abs=1e-4)


def test_fit_is_uncalibrated_until_it_has_seen_a_burst():
    fit = WindowBracketFit()
    for second in range(2):                          # 2 s of clean windows, no burst
        k = np.arange(1, 101) + 100 * second
        fit.observe(10_000 + 0.01 * k, 0.01 * k - 0.0055, np.ones(100, bool), np.zeros(100, int))
        fit.update()
    assert not fit.calibrated and math.isfinite(float(fit.met_of(1.0)))


# --- clocks nobody tuned it to (issue 9): the clock sweep's corners ----------------------

def clock_corner(rate_ppm: float, duration_s: float, jitter_s: float = 3.0e-4, first_pull_s: float = 2.0e-3) -> Profile:
    return parse_profile(f'[run]\nname = "corner"\nduration_s = {duration_s}\nseed = 300\n'
                         f'[imu_clock]\nrate_error_ppm = {rate_ppm}\nput_jitter_s = {jitter_s}\n'
                         f'[bus]\nfirst_pull_delay_s = {first_pull_s}\n')


# rate (ppm): run length and the MET after which most tags must be trusted (s), that share.
# Jitter 0.3 ms and first-pull delay 2 ms, the sweep's worst; runs as short as the bursts allow
# (a burst every 10 ms / rate: 125 s at 80 ppm, 500 s at 20 ppm).
CORNERS = {80.0: (1200.0, 700.0, 0.5), -80.0: (1200.0, 700.0, 0.5),
           20.0: (2600.0, 2000.0, 0.5), -20.0: (2600.0, 2000.0, 0.3)}


def corner_tags(rate: float):
    profile = clock_corner(rate, CORNERS[rate][0])
    (tags,) = run([Ours()], profile, valid_only=False)
    return rate, profile, tags


@pytest.fixture(scope="module", params=sorted(CORNERS))
def corner_run(request, runs):
    return _result(request, runs)


def test_tags_flagged_valid_are_within_10_us_rms_from_the_start(corner_run):
    """Every tag the FSW flags SAMPLE_TAG_VALID, lock-in included: the flag, not a warm-up, hides
    the untrusted ones (the scorer counts only flagged tags)."""
    rate, _, tags = corner_run
    e = tags.error[tags.valid]
    assert len(e) and np.sqrt(np.mean(e ** 2)) <= 10e-6, f"{rate} ppm: {np.sqrt(np.mean(e ** 2)) * 1e6:.2f} us RMS"


def test_tags_before_lock_in_are_flagged_not_valid(corner_run):
    rate, profile, tags = corner_run
    first = tags.second < profile.run.start_met + 30.0       # no burst yet: nothing fixes the offset
    assert not tags.valid[first].any()
    assert np.abs(tags.error[~tags.valid]).max() > 100e-6    # and what it hid was worth hiding


def test_most_tags_are_trusted_once_the_window_holds_bursts(corner_run):
    rate, profile, tags = corner_run
    _, scored_from, share = CORNERS[rate]
    late = tags.second >= profile.run.start_met + scored_from
    assert tags.valid[late].mean() >= share, f"{rate} ppm: {tags.valid[late].mean():.2f} of the tags valid"


# --- the dispersed sweep (issue 9): the profile's own first seeds, none chosen ---------------

SWEEP_SEEDS = 3       # of profiles/clock_sweep.toml; the bench runs more: bench/corrector_accuracy.py --sweep 20


def sweep_tags(k: int):
    """The k-th seed's clock as `hil montecarlo` would draw it (rate, put jitter, first-pull delay, phase)."""
    base = load_profile(PROFILES / "clock_sweep.toml")
    seed = base.run.seed + k
    dispersed, _ = disperse(base, seed)
    profile = dispersed.model_copy(update={"dispersions": None, "run": dispersed.run.model_copy(update={"seed": seed})})
    (tags,) = run([Ours()], profile, valid_only=False)
    return seed, profile, tags


@pytest.fixture(scope="module", params=range(SWEEP_SEEDS))
def sweep_run(request, runs):
    return _result(request, runs)


def test_tags_are_within_10_us_rms_over_the_dispersed_sweep_flagged_or_not(sweep_run):
    """The profile's criteria: the scorer's figure (flagged tags after the warm-up), every tag's
    (the flag can hide nothing) and at least half of the tags flagged."""
    seed, profile, tags = sweep_run
    scored = tags.second >= profile.run.start_met + profile.scoring.warmup_s
    flagged = tags.error[scored & tags.valid]
    rms, share = float(np.sqrt(np.mean(flagged ** 2))), len(flagged) / int(scored.sum())
    every = float(np.sqrt(np.mean(tags.error[scored] ** 2)))
    clock = f"seed {seed}, {profile.imu_clock.rate_error_ppm:.1f} ppm"
    assert rms <= 10e-6 and every <= 10e-6 and share >= 0.5, \
        f"{clock}: {rms * 1e6:.2f} us RMS flagged, {every * 1e6:.2f} us every tag, {share:.2f} of the tags flagged"
