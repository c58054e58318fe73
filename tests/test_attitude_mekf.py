"""MEKF building blocks against closed-form results: composition, gyro least squares, covariance
propagation (Farrenkopf), update, tracker measurement decoding."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from devices.gyro_model import misaligned_axes
from icd.messages import QUATERNION_LSB, TRACKER_VALID, TrackerMessage
from fsw_under_test.attitude.gyro_rates import GyroCalibration, body_increments, noise_shape
from fsw_under_test.attitude.mekf import GyroNoise, Mekf, chi_square, compose_increments
from fsw_under_test.attitude.tracker_meas import TrackerParams, decode_tracker

ARCSEC = np.pi / 648_000
DEG_H = np.pi / 180 / 3600


def test_composed_increments_match_the_sequential_product():
    inc = np.random.default_rng(1).normal(size=(10, 3)) * 1e-4       # 0.1 s of a tumbling body
    seq = Rotation.identity()
    for v in inc:
        seq = seq * Rotation.from_rotvec(v)
    err = (seq.inv() * Rotation.from_rotvec(compose_increments(inc))).magnitude()
    assert err < 1e-11 < 1e-9 < (seq.inv() * Rotation.from_rotvec(inc.sum(axis=0))).magnitude()


def test_body_increments_invert_the_calibrated_gyro_model_with_any_three_gyros():
    mis = ((480, -272), (438, 308), (839, 266), (839, -302))
    sf, asf = np.array([209.11, 357.1, 480.35, 303.6]), np.array([5.0, -3.0, 4.0, -6.0])
    axes = misaligned_axes(mis)                                  # the emulator's own truth axes
    phi = np.array([[1e-4, 5e-4, -2e-4], [-3e-4, 1e-4, 4e-4]])
    s = phi @ axes.T
    sensed = (1 + sf * 1e-6) * s + asf * 1e-6 * np.abs(s)
    cal = GyroCalibration.from_flight_params(mis, sf, asf)
    for valid in ([1, 1, 1, 1], [0, 1, 1, 1], [1, 1, 0, 1]):
        got = body_increments(sensed, np.array([valid, valid], bool), cal)
        assert np.allclose(got, phi, atol=1e-15, rtol=1e-12)
    assert np.isnan(body_increments(sensed, np.array([[1, 0, 0, 1]] * 2, bool), cal)).all()
    assert np.allclose(noise_shape(np.ones(4, bool), GyroCalibration()), 0.75 * np.eye(3))


def test_covariance_propagation_matches_the_closed_form_gyro_model():
    noise = GyroNoise.from_flight_units(0.01, 0.05)
    p0 = np.diag([1e-10] * 3 + [(0.5 * DEG_H) ** 2] * 3)
    f = Mekf(Rotation.identity(), np.zeros(3), p0.copy(), 0.0, noise)
    shape = 0.75 * np.eye(3)
    for _ in range(100):                                       # 10 s at rest in 0.1 s steps
        f.propagate(np.zeros((10, 3)), np.full(10, 0.01), shape)
    t, sv2, su2 = 10.0, noise.arw ** 2, noise.brw ** 2
    att = 1e-10 + (0.5 * DEG_H) ** 2 * t ** 2 + 0.75 * (sv2 * t + su2 * t ** 3 / 3)
    cross = -(0.5 * DEG_H) ** 2 * t - 0.75 * su2 * t ** 2 / 2
    assert np.allclose(np.diag(f.P)[:3], att, rtol=1e-6)
    assert np.allclose(f.P[0, 3], cross, rtol=1e-6)
    assert np.allclose(np.diag(f.P)[3:], (0.5 * DEG_H) ** 2 + 0.75 * su2 * t, rtol=1e-9)


def test_propagation_with_a_known_bias_follows_the_true_rotation():
    omega, bias = np.array([0.0, np.radians(0.3), 0.0]), np.array([1e-6, -2e-6, 3e-6])
    f = Mekf(Rotation.identity(), bias, np.eye(6) * 1e-12, 0.0, GyroNoise(0.0, 0.0))
    f.propagate(np.tile((omega + bias) * 0.01, (100, 1)), np.full(100, 0.01), np.eye(3))
    assert (f.q.inv() * Rotation.from_rotvec(omega * 1.0)).magnitude() < 1e-12
    assert np.isclose(f.met, 1.0)


def test_update_is_the_linear_kalman_update_for_a_small_error():
    p = np.diag([4.0, 9.0, 16.0, 1.0, 1.0, 1.0]) * ARCSEC ** 2
    p[0, 3] = p[3, 0] = 1.0 * ARCSEC ** 2
    f = Mekf(Rotation.identity(), np.zeros(3), p.copy(), 0.0, GyroNoise(0.0, 0.0))
    r = np.eye(3) * 4.0 * ARCSEC ** 2
    z = np.array([2.0, -3.0, 4.0]) * ARCSEC
    nu, s = f.innovation(Rotation.from_rotvec(z), r)
    assert np.isclose(chi_square(nu, s), 4 / 8 + 9 / 13 + 16 / 20)
    f.update(nu, s, r)
    assert np.allclose(f.q.as_rotvec() / ARCSEC, [1.0, -3 * 9 / 13, 4 * 16 / 20], atol=1e-6)
    assert np.isclose(f.bias[0] / ARCSEC, 1.0 * 2.0 / 8.0)         # through the cross-covariance
    assert np.isclose(f.P[0, 0] / ARCSEC ** 2, 4 * 4 / 8)


def test_tracker_measurement_covariance_epoch_and_frame():
    q = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_quat()
    msg = TrackerMessage(1, TRACKER_VALID, 100.3, tuple(int(x) for x in np.round(q / QUATERNION_LSB)), (0, 3, 400))
    params = TrackerParams(cov_scale=(1e-11, 2e-11, 1e-10), cov_bias=(5e-11, 0.0, 0.0), latency_s=0.1)
    m = decode_tracker("ast2", msg, params)
    assert m.valid and np.isclose(m.epoch, 100.2)
    assert (m.q.inv() * Rotation.from_quat(q)).magnitude() < 1e-8
    var = np.array([5e-11, 6e-11, 4e-8])                         # x_T, y_T, z_T (boresight)
    assert np.allclose(m.variance, var)
    # AST2 boresight z_T is body +X, x_T is body -Z (icd.geometry): the large term lands on X
    assert np.allclose(np.diag(m.r), [4e-8, 6e-11, 5e-11])
    invalid = decode_tracker("ast1", TrackerMessage(1, 0, 1.0, (0, 0, 0, 0), (65535,) * 3), params)
    assert not invalid.valid
