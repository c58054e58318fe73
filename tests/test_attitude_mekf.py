"""MEKF building blocks against closed-form results: composition, gyro least squares, covariance
propagation (Farrenkopf), update, tracker measurement decoding, the quaternion kernel."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from devices.gyro_model import misaligned_axes
from icd.bulk import to_records
from icd.messages import QUATERNION_LSB, TRACKER_VALID, TrackerMessage
from fsw_under_test.attitude import quat
from fsw_under_test.attitude.gyro_rates import GyroCalibration, body_increments, noise_shape
from fsw_under_test.attitude.increments import Increments, Prefix
from fsw_under_test.attitude.mekf import GyroNoise, Mekf
from fsw_under_test.attitude.tracker_meas import TrackerParams, decode_trackers

ARCSEC = np.pi / 648_000
DEG_H = np.pi / 180 / 3600


def test_composed_increments_match_the_sequential_product():
    inc = np.random.default_rng(1).normal(size=(10, 3)) * 1e-4       # 0.1 s of a tumbling body
    seq = Rotation.identity()
    for v in inc:
        seq = seq * Rotation.from_rotvec(v)
    composed = Increments.of(inc, np.full(10, 0.01)).rotvec((0.0, 0.0, 0.0))
    err = (seq.inv() * Rotation.from_rotvec(composed)).magnitude()
    assert err < 1e-11 < 1e-9 < (seq.inv() * Rotation.from_rotvec(inc.sum(axis=0))).magnitude()


def second_order(a: np.ndarray) -> np.ndarray:
    """The composition formula itself: sum a_j + 1/2 sum_j (sum_{i<j} a_i) x a_j."""
    return a.sum(axis=0) + 0.5 * np.cross(np.cumsum(a, axis=0) - a, a).sum(axis=0)


@given(st.integers(2, 40), st.integers(0, 2 ** 32 - 1))
@settings(max_examples=60, deadline=None)
def test_increment_sums_compose_any_split_for_any_bias(n, seed):
    """Any run cut anywhere, as prefix ranges or pieces joined with then(): the same rotation
    vector, for any bias, as the formula applied to the bias-corrected increments."""
    rng = np.random.default_rng(seed)
    inc, dt, bias = rng.normal(size=(n, 3)) * 1e-3, rng.uniform(0.002, 0.03, n), rng.normal(size=3) * 1e-2
    expected = second_order(inc - np.outer(dt, bias))
    p, q = sorted(rng.choice(np.arange(1, n), size=2))
    prefix = Prefix(inc, dt)
    joined = prefix.range(0, p).then(prefix.range(p, q)).then(prefix.range(q, n))
    pieces = Increments((0.0, 0.0, 0.0), 0.0)
    for v, d in zip(inc, dt):
        pieces = pieces.then(Increments(tuple(v), float(d)))
    for run in (Increments.of(inc, dt), joined, pieces):
        assert np.allclose(run.rotvec(tuple(bias)), expected, rtol=1e-12, atol=1e-18)
        assert np.isclose(run.t, dt.sum(), rtol=1e-14)


def test_quaternion_kernel_is_scipy_rotation():
    rng = np.random.default_rng(5)
    for _ in range(200):
        a, b = Rotation.from_rotvec(rng.normal(size=3)), Rotation.from_rotvec(rng.normal(size=3) * 10 ** rng.uniform(-8, 0))
        pa, pb = tuple(a.as_quat()), tuple(b.as_quat())
        assert np.allclose(quat.mul(pa, pb), (a * b).as_quat(), rtol=0, atol=1e-15)
        assert np.allclose(quat.mul_rows(np.array([pa]), np.array(pb))[0], (a * b).as_quat(), rtol=0, atol=1e-15)
        assert np.allclose(quat.as_rotvec(pb), b.as_rotvec(), rtol=1e-14, atol=1e-22)
        assert np.allclose(quat.as_rotvec_rows(np.array([pb]))[0], b.as_rotvec(), rtol=1e-14, atol=1e-22)
        assert np.allclose(quat.from_rotvec(tuple(b.as_rotvec())), b.as_quat(), rtol=0, atol=1e-15)
        assert np.allclose(np.reshape(quat.matrix(pa), (3, 3)), a.as_matrix(), rtol=0, atol=1e-15)
        assert np.allclose(quat.relative(pa, pb), (a.inv() * b).as_quat(), rtol=0, atol=1e-15)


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
    f = Mekf(quat.IDENTITY, (0.0, 0.0, 0.0), p0.copy(), 0.0, noise)
    shape = tuple(0.75 * np.eye(3).ravel())                     # row-major 9 floats
    for _ in range(100):                                       # 10 s at rest in 0.1 s steps
        f.propagate(Increments.of(np.zeros((10, 3)), np.full(10, 0.01)), shape)
    t, sv2, su2 = 10.0, noise.arw ** 2, noise.brw ** 2
    att = 1e-10 + (0.5 * DEG_H) ** 2 * t ** 2 + 0.75 * (sv2 * t + su2 * t ** 3 / 3)
    cross = -(0.5 * DEG_H) ** 2 * t - 0.75 * su2 * t ** 2 / 2
    assert np.allclose(np.diag(f.P)[:3], att, rtol=1e-6)
    assert np.allclose(f.P[0, 3], cross, rtol=1e-6)
    assert np.allclose(np.diag(f.P)[3:], (0.5 * DEG_H) ** 2 + 0.75 * su2 * t, rtol=1e-9)


def test_propagation_with_a_known_bias_follows_the_true_rotation():
    omega, bias = np.array([0.0, np.radians(0.3), 0.0]), np.array([1e-6, -2e-6, 3e-6])
    f = Mekf(quat.IDENTITY, tuple(bias), np.eye(6) * 1e-12, 0.0, GyroNoise(0.0, 0.0))
    f.propagate(Increments.of(np.tile((omega + bias) * 0.01, (100, 1)), np.full(100, 0.01)), tuple(np.eye(3).ravel()))
    assert (Rotation.from_quat(f.q).inv() * Rotation.from_rotvec(omega * 1.0)).magnitude() < 1e-12
    assert np.isclose(f.met, 1.0)


def test_update_is_the_linear_kalman_update_for_a_small_error():
    p = np.diag([4.0, 9.0, 16.0, 1.0, 1.0, 1.0]) * ARCSEC ** 2
    p[0, 3] = p[3, 0] = 1.0 * ARCSEC ** 2
    f = Mekf(quat.IDENTITY, (0.0, 0.0, 0.0), p.copy(), 0.0, GyroNoise(0.0, 0.0))
    r = np.eye(3) * 4.0 * ARCSEC ** 2
    z = np.array([2.0, -3.0, 4.0]) * ARCSEC
    inn = f.innovation(tuple(Rotation.from_rotvec(z).as_quat()), r.ravel().tolist())
    assert np.isclose(inn.chi2, 4 / 8 + 9 / 13 + 16 / 20)
    f.update(inn)
    assert np.allclose(Rotation.from_quat(f.q).as_rotvec() / ARCSEC, [1.0, -3 * 9 / 13, 4 * 16 / 20], atol=1e-6)
    assert np.isclose(f.bias[0] / ARCSEC, 1.0 * 2.0 / 8.0)         # through the cross-covariance
    assert np.isclose(f.P[0, 0] / ARCSEC ** 2, 4 * 4 / 8)


def test_tracker_measurement_covariance_epoch_and_frame():
    q = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_quat()
    msg = TrackerMessage(1, TRACKER_VALID, 100.3, tuple(int(x) for x in np.round(q / QUATERNION_LSB)), (0, 3, 400))
    params = TrackerParams(cov_scale=(1e-11, 2e-11, 1e-10), cov_bias=(5e-11, 0.0, 0.0), latency_s=0.1)
    invalid = TrackerMessage(1, 0, 1.0, (0, 0, 0, 0), (65535,) * 3)
    m = decode_trackers(["ast1", "ast2"], to_records(TrackerMessage, [invalid, msg]), params)
    assert len(m) == 1 and m.name[0] == "ast2" and np.isclose(m.epoch[0], 100.2)     # the invalid one dropped
    assert (Rotation.from_quat(m.q[0]).inv() * Rotation.from_quat(q)).magnitude() < 1e-8
    var = np.array([5e-11, 6e-11, 4e-8])                         # x_T, y_T, z_T (boresight)
    assert np.allclose(m.variance[0], var)
    # AST2 boresight z_T is body +X, x_T is body -Z (icd.geometry): the large term lands on X
    assert np.allclose(np.diag(m.r[0]), [4e-8, 6e-11, 5e-11])


def test_block_covariance_algebra_is_the_6x6_matrix_algebra():
    """Propagation Phi P Phi^T + Q and the Joseph update (I - K H) P (I - K H)^T + K R K^T, as
    6 x 6 numpy products, against the filter's block-by-block plain-float version."""
    rng = np.random.default_rng(3)
    noise = GyroNoise.from_flight_units(0.01, 0.05, factor=10.0)
    for _ in range(20):
        m = rng.normal(size=(6, 6)) * np.array([1e-5] * 3 + [1e-8] * 3)
        p = m @ m.T + np.diag([1e-11] * 3 + [1e-17] * 3)
        f = Mekf(quat.IDENTITY, tuple(rng.normal(size=3) * 1e-6), p, 0.0, noise)
        inc, dt = rng.normal(size=(10, 3)) * 1e-3, np.full(10, 0.01)
        shape = np.linalg.inv(rng.normal(size=(4, 3)).T @ rng.normal(size=(4, 3)) + 3 * np.eye(3))
        shape = (shape + shape.T) / 2
        run = Increments.of(inc, dt)
        phi = np.array(run.rotvec(f.bias))
        big_phi = np.eye(6)
        big_phi[:3, :3] = Rotation.from_rotvec(phi).as_matrix().T
        h = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]]) / 2
        t = run.t
        big_phi[:3, 3:] = -t * (np.eye(3) - h)
        sv2, su2 = noise.arw ** 2, noise.brw ** 2
        q = noise.factor * np.block([[(sv2 * t + su2 * t ** 3 / 3) * shape, -su2 * t ** 2 / 2 * shape],
                                     [-su2 * t ** 2 / 2 * shape, su2 * t * shape]])
        f.propagate(run, tuple(shape.ravel()))
        expected = big_phi @ p @ big_phi.T + q
        assert np.allclose(f.P, expected, rtol=1e-10, atol=1e-12 * np.abs(expected).max())
        p, r = f.P, np.diag(rng.uniform(1, 4, 3)) * 1e-11
        inn = f.innovation(tuple(Rotation.from_rotvec(rng.normal(size=3) * 1e-5).as_quat()), r.ravel().tolist())
        gain = p[:, :3] @ np.linalg.inv(p[:3, :3] + r)
        ikh = np.eye(6) - np.hstack([gain, np.zeros((6, 3))])
        f.update(inn)
        expected = ikh @ p @ ikh.T + gain @ r @ gain.T
        assert np.allclose(f.P, expected, rtol=1e-9, atol=1e-12 * np.abs(expected).max())
        assert np.array_equal(f.P, f.P.T)
