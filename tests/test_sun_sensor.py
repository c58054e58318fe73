"""Digital Sun sensor: boresight, field of view, angles against geometry, noise statistics."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from devices.sun_sensor import SunSensor, SunSensorParams

SUN_I = np.array([0.3, -0.8, 0.52])
SUN_I = SUN_I / np.linalg.norm(SUN_I)


def sensor(seed: int = 5, **kw) -> SunSensor:
    return SunSensor(SunSensorParams(**kw), np.random.default_rng(seed))


def pointing(boresight_b, sun_i=SUN_I) -> np.ndarray:
    """q_BI that puts the body vector boresight_b on the Sun (zero attitude error)."""
    rot, _ = Rotation.align_vectors([sun_i], [boresight_b])
    return rot.as_quat()


def test_the_sun_on_boresight_reads_zero_and_the_boresight_vector():
    s = sensor(noise_deg=0.0).measure(pointing([0.0, -1.0, 0.0]), SUN_I)
    assert s.valid.tolist() == [True]
    assert (s.alpha_count[0], s.beta_count[0]) == (0, 0)
    assert np.allclose(s.sun_b[0], [0.0, -1.0, 0.0], atol=1e-15)


def test_a_roll_about_body_x_moves_the_sun_along_beta_by_the_roll_angle():
    roll = np.radians([-30.0, -5.0, 0.0, 12.5, 40.0])
    q = Rotation.from_rotvec(np.outer(roll, [1.0, 0.0, 0.0])).as_quat()
    p = SunSensorParams(noise_deg=0.0)
    s = SunSensor(p, np.random.default_rng(0)).measure(q, [0.0, -1.0, 0.0])
    assert s.alpha_count.tolist() == [0] * 5
    assert s.beta_count.tolist() == np.round(np.degrees(roll) / p.lsb_deg).astype(int).tolist()
    expected = np.column_stack([np.zeros(5), -np.cos(roll), np.sin(roll)])      # R(q)^T (-Y)
    assert np.degrees(np.arccos(np.clip(np.sum(s.sun_b * expected, axis=1), -1, 1))).max() <= p.lsb_deg


@pytest.mark.parametrize("alpha, beta, valid", [(63.0, 0.0, True), (65.0, 0.0, False), (0.0, -65.0, False),
                                                (60.0, 60.0, True), (0.0, 0.0, True)])
def test_the_field_of_view_is_square_and_outside_it_the_sample_is_invalid(alpha, beta, valid):
    head = np.array([np.tan(np.radians(alpha)), np.tan(np.radians(beta)), 1.0])
    sun_b = Rotation.from_quat(SunSensorParams().mounting_q).apply(head / np.linalg.norm(head))
    s = sensor(noise_deg=0.0).measure([0.0, 0.0, 0.0, 1.0], sun_b)      # body = inertial
    assert s.valid[0] == valid
    if not valid:
        assert (s.alpha_count[0], s.beta_count[0]) == (0, 0) and np.isnan(s.sun_b[0]).all()


def test_the_sun_behind_the_head_is_invalid():
    s = sensor(noise_deg=0.0).measure([0.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0])   # Sun on +Y, head looks -Y
    assert not s.valid[0]


def test_the_noise_has_the_configured_sigma_and_no_bias():
    sigma, n = 0.05, 20_000
    p = SunSensorParams(noise_deg=sigma, lsb_deg=1e-6)                # quantisation negligible here
    q = np.tile(pointing([0.2, -1.0, 0.1] / np.linalg.norm([0.2, -1.0, 0.1])), (n, 1))
    sens = SunSensor(p, np.random.default_rng(2024))
    alpha, beta, _ = sens.true_angles(q[:1], SUN_I)
    s = sens.measure(q, SUN_I)
    err = np.degrees(np.column_stack([s.alpha_count, s.beta_count]) * np.radians(p.lsb_deg)
                     - np.column_stack([alpha, beta]))
    assert np.abs(err.mean(axis=0)).max() < 4 * sigma / np.sqrt(n)
    stat = np.sum((err / sigma) ** 2, axis=0)                          # chi-square, n dof per angle
    lo, hi = chi2.ppf([0.0005, 0.9995], n)
    assert np.all((stat > lo) & (stat < hi)), stat


def test_samples_do_not_depend_on_how_they_are_batched():
    q = np.tile(pointing([0.0, -1.0, 0.0]), (10, 1))
    whole = sensor(seed=9).measure(q, SUN_I)
    s = sensor(seed=9)
    parts = [s.measure(q[:3], SUN_I), s.measure(q[3:], SUN_I)]
    assert np.concatenate([p.alpha_count for p in parts]).tolist() == whole.alpha_count.tolist()
