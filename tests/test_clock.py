"""IMU clock: closed-form tau(t), exact inverse, 2,500 counts per message, 16-bit tag wrap."""
from __future__ import annotations

import numpy as np

from devices.clock import ImuClock
from devices.motion import Motion
from devices.ssiru import Ssiru
from harness.profile import ImuClockSection, Profile, RunSection

CLOCK = ImuClock(t0=10_000.0045, tau0=0.3, rate_error_ppm=-50.0, wander_ppm=20.0,
                 wander_period_s=3_000.0, wander_phase_deg=40.0)


def test_inverse_is_exact():
    t = 10_000.0 + np.random.default_rng(0).uniform(0, 200_000, 10_000)
    assert np.max(np.abs(CLOCK.t_of_tau(CLOCK.tau(t)) - t)) < 1e-8
    tau = CLOCK.tau0 + np.arange(0, 20_000_000, 997) * 0.01
    assert np.max(np.abs(CLOCK.tau(CLOCK.t_of_tau(tau)) - tau)) < 1e-8


def test_mean_rate_error_over_whole_wander_periods():
    for k in (1, 3, 10):
        T = k * CLOCK.wander_period_s
        rate = (CLOCK.tau(CLOCK.t0 + T) - CLOCK.tau(CLOCK.t0)) / T - 1.0
        assert abs(rate * 1e6 - (-50.0)) < 1e-6


def test_wander_is_the_integral_of_the_sinusoidal_rate():
    t = CLOCK.t0 + np.linspace(0, 9_000, 301)
    h = 0.5
    numeric = (CLOCK.tau(t + h) - CLOCK.tau(t - h)) / (2 * h)
    expected = 1 + 1e-6 * (-50.0 + 20.0 * np.sin(2 * np.pi * (t - CLOCK.t0) / 3_000.0 + np.radians(40.0)))
    assert np.max(np.abs(numeric - expected)) < 1e-11
    # the lag against a pure -50 ppm clock swings by 2 A P / (2 pi) peak to peak
    dev = CLOCK.tau(t) - (CLOCK.tau0 + (t - CLOCK.t0) * (1 - 50e-6))
    assert abs((dev.max() - dev.min()) - 2 * 20e-6 * 3_000 / (2 * np.pi)) < 1e-5


def _ssiru(**clock) -> tuple[Profile, Ssiru]:
    p = Profile(run=RunSection(name="clock", duration_s=10), imu_clock=ImuClockSection(**clock))
    return p, Ssiru(p, Motion.from_profile(p.motion, p.run.start_met), np.random.SeedSequence(0))


def test_messages_every_2500_counts_and_first_sample_at_phase():
    p, imu = _ssiru(rate_error_ppm=-50.0, wander_ppm=0.0, initial_count=12_345, initial_phase_s=0.003)
    b = imu.messages(imu.first_index, 1_000)
    assert b.index[0] == -100 and np.all(np.diff(b.count) == 2500)
    m0 = np.flatnonzero(b.index == 0)[0]
    assert b.count[m0] == 12_345
    assert abs(b.sample_met[m0] - (10_000 + 0.003)) < 1e-9
    # slow clock: 10 ms of IMU time take 10 ms * (1 + 50 ppm) of MET
    assert np.allclose(np.diff(b.sample_met), 0.01 / (1 - 50e-6), rtol=0, atol=1e-10)


def test_time_tag_wraps_at_65536():
    _, imu = _ssiru(initial_count=60_000)
    b = imu.messages(imu.first_index, 2_000)
    tag = b.time_tag.astype(np.int64)
    assert np.all(tag == (60_000 + 2500 * b.index) % 65536)
    assert np.all(np.mod(np.diff(tag), 65536) == 2500)
    wraps = np.flatnonzero(np.diff(tag) < 0)
    # 65,536 counts = 0.262144 s of IMU time: 26.2 messages between wraps
    assert np.allclose(np.diff(b.imu_clock[wraps]).mean(), 0.262144, atol=0.005)


def test_put_delay_is_one_sided_clipped_exponential():
    p, imu = _ssiru(put_jitter_s=2e-4, put_jitter_max_s=4e-4, latency_s=5e-4)
    b = imu.messages(imu.first_index, 50_000)
    d = b.put_met - b.sample_met - 5e-4
    assert d.min() >= -1e-12 and d.max() <= 4e-4 + 1e-12
    mu, c = 2e-4, 4e-4
    assert abs(d.mean() - mu * (1 - np.exp(-c / mu))) < 0.02 * mu          # E[min(X, c)]
    assert abs(np.mean(d >= c - 1e-12) - np.exp(-c / mu)) < 0.01            # mass at the clip
