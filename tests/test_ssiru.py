"""S-SIRU: closed-form gyro and accelerometer counters, noise statistics, wrap, failures, coding."""
from __future__ import annotations

import numpy as np
import pytest

from devices.motion import Motion
from devices.ssiru import Ssiru
from harness.profile import (AccelSection, GyroFailure, GyroSection, MotionSection, Profile, RunSection,
                             Segment)
from icd.geometry import ACCEL_AXES, GYRO_AXES, gyro_error_axes
from icd.messages import (ACCEL_LSB_M_S, GYRO_LSB_RAD, MODE_BIT_OK, MODE_PPSM_B, ImuMessage)

ZERO4 = (0.0, 0.0, 0.0, 0.0)
IDEAL = dict(bias_deg_h=ZERO4, scale_factor_ppm=ZERO4, asym_scale_factor_ppm=ZERO4,
             misalignment_arcsec=((0, 0),) * 4, arw_deg_rt_h=0.0, brw_deg_h_rt_h=0.0)
ARCSEC = np.pi / 648_000
RATE = np.radians([0.1, -0.25, 0.2])   # rad/s body rate: every gyro axis sees a non-zero rate


def make(gyros: dict | None = None, accels: dict | None = None, rate=RATE, segments=None) -> Ssiru:
    segs = segments or (Segment(duration_s=1e6, rate_deg_s=tuple(np.degrees(rate))),)
    p = Profile(run=RunSection(name="ssiru", duration_s=10), motion=MotionSection(segments=segs),
                gyros=GyroSection(**{**IDEAL, **(gyros or {})}), accels=AccelSection(**(accels or {})))
    return Ssiru(p, Motion.from_profile(p.motion, p.run.start_met), np.random.SeedSequence(7))


def unwrap(counts: np.ndarray) -> np.ndarray:
    """Unwrapped counter increments since the first message (steps are far below 32,768)."""
    steps = np.mod(np.diff(counts.astype(np.int64), axis=0) + 32768, 65536) - 32768
    return np.vstack([np.zeros((1, counts.shape[1]), np.int64), np.cumsum(steps, axis=0)])


def expected_counts(imu: Ssiru, b, sensed_rate: np.ndarray, start=ZERO4) -> np.ndarray:
    """floor(start + rate (t - t_first) / LSB) mod 65536: the closed form for a constant rate."""
    angle = sensed_rate * (b.sample_met - b.sample_met[0])[:, None]
    return np.mod(np.floor(np.asarray(start) + angle / GYRO_LSB_RAD), 65536)


def check(imu: Ssiru, sensed_rate: np.ndarray, n: int = 5_000, start=ZERO4) -> None:
    b = imu.messages(imu.first_index, n)
    err = (b.gyro.astype(np.int64) - expected_counts(imu, b, sensed_rate, start) + 32768) % 65536 - 32768
    assert np.max(np.abs(err)) <= 1          # 1 count only where rounding meets an integer
    assert np.mean(err == 0) > 0.999


def test_ideal_gyros_read_the_axis_rate():
    check(make(gyros={"counter_start": (100.0, 65_000.0, 0.0, 30_000.5)}), GYRO_AXES @ RATE,
          start=(100.0, 65_000.0, 0.0, 30_000.5))


def test_bias():
    bias = (0.55, -0.043, 0.04, -0.033)
    check(make({"bias_deg_h": bias}), GYRO_AXES @ RATE + np.radians(bias) / 3600)


def test_scale_factor():
    sf = (209.11, 357.1, 480.35, 303.6)
    check(make({"scale_factor_ppm": sf}), GYRO_AXES @ RATE * (1 + np.array(sf) * 1e-6))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_asymmetric_scale_factor_follows_the_sign_of_the_axis_rate(sign):
    asf = np.array([5.0, -3.0, 4.0, -6.0]) * 1e3     # exaggerated so that it dominates quantisation
    rate = sign * RATE
    axis_rate = GYRO_AXES @ rate
    check(make({"asym_scale_factor_ppm": tuple(asf)}, rate=rate),
          axis_rate * (1 + asf * 1e-6 * np.sign(axis_rate)))


def test_misalignment_tilts_the_axis_along_u_and_v():
    duv = np.array([(480, -272), (438, 308), (839, 266), (839, -302)], float)
    u, v = gyro_error_axes()
    axes = GYRO_AXES + duv[:, :1] * ARCSEC * u + duv[:, 1:] * ARCSEC * v
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    check(make({"misalignment_arcsec": tuple(map(tuple, duv))}), axes @ RATE)
    # and it matters: the nominal axes would be off by many counts after 50 s
    assert np.max(np.abs((axes - GYRO_AXES) @ RATE)) * 50 / GYRO_LSB_RAD > 50


def test_quantisation_does_not_accumulate_over_a_long_run():
    rate = np.radians([0.0, 360 / 12_600, 0.0])       # EA mode: 1 rev per 3.5 h
    imu = make(rate=rate)
    b = None
    for _ in range(20):                                # 20 batches, 2,000 s
        b = imu.messages(imu.next_index, 10_000)
    exact = GYRO_AXES @ rate * (b.sample_met - imu.sample_met(imu.first_index))[:, None] / GYRO_LSB_RAD
    err = (b.gyro - np.mod(np.floor(exact), 65536) + 32768) % 65536 - 32768
    assert np.max(np.abs(err)) <= 1


def test_counters_wrap_at_65536():
    rate = np.radians([2.0, 0.0, 0.0])                 # a fast slew: the counters wrap every ~0.8 s
    imu = make(rate=rate, accels={"specific_force_m_s2": (0.0, 1.0, 0.0), "noise_ug_rt_hz": 0.0,
                                  "bias_ug": ZERO4, "scale_factor_ppm": ZERO4})
    b = imu.messages(imu.first_index, 1_000)
    for counts in (b.gyro, b.accel):
        assert counts.dtype == np.uint16
        assert np.any(np.diff(counts.astype(np.int64), axis=0) < -30_000)    # wrapped
    t = b.sample_met - b.sample_met[0]
    assert np.allclose(unwrap(b.gyro), np.floor(np.outer(t, GYRO_AXES @ rate) / GYRO_LSB_RAD), atol=1)
    assert np.allclose(unwrap(b.accel), np.floor(np.outer(t, ACCEL_AXES @ [0, 1.0, 0]) / ACCEL_LSB_M_S), atol=1)


def test_accelerometer_bias_and_scale_factor():
    f, sf, bias = np.array([0.01, 0.02, -0.005]), np.array([150.0, -120.0, 90.0, -60.0]), np.array([40.0, -25, 30, -15])
    imu = make(accels={"specific_force_m_s2": tuple(f), "scale_factor_ppm": tuple(sf), "bias_ug": tuple(bias),
                       "noise_ug_rt_hz": 0.0, "counter_start": (5.0, 6.0, 7.0, 8.0)})
    b = imu.messages(imu.first_index, 20_000)
    accel = (1 + sf * 1e-6) * (ACCEL_AXES @ f) + bias * 1e-6 * 9.80665
    dv = np.outer(b.sample_met - b.sample_met[0], accel)
    expected = np.mod(np.floor(np.array([5.0, 6, 7, 8]) + dv / ACCEL_LSB_M_S), 65536)
    assert np.max(np.abs((b.accel - expected + 32768) % 65536 - 32768)) <= 1


def test_angle_random_walk_variance_grows_linearly():
    arw = 0.5                                          # deg/sqrt(h): large against the 0.05" LSB
    imu = make({"arw_deg_rt_h": arw}, rate=np.zeros(3))
    angle = unwrap(imu.messages(imu.first_index, 400_000).gyro) * GYRO_LSB_RAD
    sigma2 = (np.radians(arw) / 60) ** 2               # rad^2 per second
    for lag in (100, 400):                             # 1 s and 4 s increments
        inc = angle[lag::lag] - angle[:-lag:lag]
        assert abs(inc.var() / (sigma2 * lag * 0.01) - 1) < 0.08


def test_bias_random_walk_variance_and_integration():
    brw = 5.0                                          # deg/h/sqrt(h)
    imu = make({"brw_deg_h_rt_h": brw}, rate=np.zeros(3))
    b = imu.messages(imu.first_index, 200_000)
    lag = 1_000                                        # 10 s
    inc = b.bias_deg_h[lag::lag] - b.bias_deg_h[:-lag:lag]
    assert abs(inc.var() / (brw ** 2 * lag * 0.01 / 3600) - 1) < 0.1
    # the counters integrate that bias
    dt = np.diff(b.sample_met)[:, None]
    integral = np.vstack([np.zeros((1, 4)), np.cumsum(0.5 * (b.bias_deg_h[1:] + b.bias_deg_h[:-1]) * dt, axis=0)])
    assert np.max(np.abs(unwrap(b.gyro) - np.floor(np.radians(integral / 3600) / GYRO_LSB_RAD))) <= 1


def test_failures():
    fails = (GyroFailure(gyro="B", at_s=2.0, mode="dead"), GyroFailure(gyro="C", at_s=3.0, mode="stuck"),
             GyroFailure(gyro="D", at_s=1.0, mode="noisy", noise_factor=50.0))
    imu = make({"failures": fails, "arw_deg_rt_h": 0.05})
    b1 = imu.messages(imu.first_index, 250)      # batches straddle the failures
    b2 = imu.messages(imu.next_index, 300)
    t = np.concatenate([b1.sample_met, b2.sample_met]) - 10_000
    g = np.vstack([b1.gyro, b2.gyro]).astype(np.int64)
    status, mode = np.concatenate([b1.status, b2.status]), np.concatenate([b1.mode, b2.mode])
    dead, stuck = t >= 2.0, t >= 3.0
    assert np.all(g[dead, 1] == g[np.flatnonzero(~dead)[-1], 1])           # frozen at the last good count
    assert np.all(g[stuck, 2] == g[np.flatnonzero(~stuck)[-1], 2])
    assert np.all(np.diff(g[~stuck, 2]) != 0)                                # it was moving before
    assert np.all((status[dead] & 0x02) == 0) and np.all(status[~dead] & 0x02)
    assert np.all(status & 0x04) and np.all((status & 0xF0) == 0xF0)        # stuck: still "valid"
    assert np.all((mode[dead] & MODE_BIT_OK) == 0) and np.all(mode[~dead] & MODE_BIT_OK)
    # noisy D: increments scatter ~50x more around the true rate after t = 1 s
    resid = np.diff(unwrap(g[:, 3:]).ravel()) - (GYRO_AXES[3] @ RATE) * 0.01 / GYRO_LSB_RAD
    before, after = resid[(t[1:] < 1.0) & (t[1:] > -1.0)], resid[t[1:] > 1.0]
    expected = np.radians(0.05) / 60 * np.sqrt(0.01) / GYRO_LSB_RAD * 50
    assert abs(after.std() / expected - 1) < 0.15 and before.std() < 0.1 * after.std()


def test_encoding_matches_the_icd_and_status_bits():
    imu = make({"ppsm": "B"})
    b = imu.messages(imu.first_index, 300)
    for row in (0, 1, 150, 299):
        ref = ImuMessage(int(b.seq[row]), int(b.status[row]), int(b.mode[row]), int(b.time_tag[row]),
                         tuple(int(x) for x in b.gyro[row]), tuple(int(x) for x in b.accel[row]))
        assert b.records[row].tobytes() == ref.encode()
        assert ImuMessage.decode(b.records[row].tobytes()) == ref
    assert np.all(b.status == 0xFF) and np.all(b.mode == MODE_PPSM_B | MODE_BIT_OK)
    assert np.all(np.mod(np.diff(b.seq.astype(int)), 256) == 1)


def test_batches_do_not_change_the_output():
    one = make({"arw_deg_rt_h": 0.1, "brw_deg_h_rt_h": 1.0})
    many = make({"arw_deg_rt_h": 0.1, "brw_deg_h_rt_h": 1.0})
    a = one.messages(one.first_index, 1_000)
    parts = [many.messages(many.next_index, n) for n in (1, 333, 666)]
    assert a.records.tobytes() == b"".join(p.records.tobytes() for p in parts)
    assert np.array_equal(a.put_met, np.concatenate([p.put_met for p in parts]))
    with pytest.raises(ValueError):
        many.messages(0, 10)
