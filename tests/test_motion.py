"""Scripted truth motion (devices.motion): acceleration-limited turns and the structural mode,
against numerical integration and an ODE solver (independent of the closed forms)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from devices.motion import Motion
from devices.structural_mode import StructuralMode
from harness.profile import ProfileError, parse_profile

ARCSEC = np.pi / 648_000.0
RATE = np.radians(0.29)
# hold, +X turn, hold, +Y, -Y straight through zero, hold, (+0.6 Y +0.8 Z) skew turn, then rest
RATES = np.array([[0, 0, 0], [RATE, 0, 0], [0, 0, 0], [0, RATE, 0], [0, -RATE, 0], [0, 0, 0],
                  [0, 0.6 * RATE, 0.8 * RATE]])
DURATIONS = [20.0, 100.0, 20.0, 60.0, 60.0, 20.0, 50.0]
ACCEL = np.radians(0.02)
MODE = StructuralMode(0.8, 0.01, (0.15, 0.05, 0.08))
START = 1000.0


def _motion(mode=None, accel=ACCEL) -> Motion:
    return Motion(START, (0, 0, 0, 1), DURATIONS, RATES, mode, accel)


def _trapezoid(t, f):
    return np.vstack([np.zeros((1, f.shape[1])), np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t)[:, None], axis=0)])


def test_ramped_turns_keep_their_angles_and_the_acceleration_limit():
    ramped, stepped = _motion(), _motion(accel=None)
    bounds = START + np.cumsum(DURATIONS)
    steps = np.linalg.norm(np.diff(np.vstack([RATES, np.zeros(3)]), axis=0), axis=1)
    outside = bounds + steps / ACCEL / 2 + 1e-6               # just after each ramp
    np.testing.assert_allclose(ramped.body_angle(outside), stepped.body_angle(outside), atol=1e-12)
    t = np.arange(START - 5, bounds[-1] + 30, 0.005)
    rate = ramped.body_rate(t)
    accel = np.linalg.norm(np.diff(rate, axis=0), axis=1) / 0.005
    assert accel.max() <= ACCEL * (1 + 1e-9) and accel.max() > 0.99 * ACCEL
    end = ramped.attitude([bounds[-1] + 30]) * stepped.attitude([bounds[-1] + 30]).inv()
    assert end.magnitude()[0] < 1e-12                          # the same final attitude


@pytest.mark.parametrize("mode", [None, MODE], ids=["rigid", "with-mode"])
def test_angles_and_attitude_are_the_integrals_of_the_body_rate(mode):
    m = _motion(mode)
    t = np.arange(START - 2, START + 340, 0.002)
    rate = m.body_rate(t)
    axes = np.array([[1, 0, 0], [0.6, 0.8, 0], [0, 0.6, 0.8]])
    signed, absolute = m.axis_angle(t, axes), m.axis_angle(t, axes, absolute=True)
    np.testing.assert_allclose(signed - signed[0], _trapezoid(t, rate @ axes.T), atol=0.01 * ARCSEC)
    if mode is None:        # |a.w| exact through the -Y reversal (the mode's share in holds is left out)
        np.testing.assert_allclose(absolute - absolute[0], _trapezoid(t, np.abs(rate @ axes.T)), atol=0.01 * ARCSEC)
    coarse = t[::5]                                             # midpoint rule, 10 ms steps
    mid = m.body_rate(0.5 * (coarse[1:] + coarse[:-1]))
    q, worst = m.attitude(coarse[:1]).as_quat()[0], 0.0
    for k, turn in enumerate(Rotation.from_rotvec(mid * np.diff(coarse)[:, None]).as_quat()):
        q = (Rotation.from_quat(q) * Rotation.from_quat(turn)).as_quat()
        if k % 1000 == 999:
            worst = max(worst, (m.attitude(coarse[k + 1:k + 2])[0].inv() * Rotation.from_quat(q)).magnitude())
    assert worst < (0.01 if mode is None else 0.5) * ARCSEC     # the mode is first order (tens of arcsec)


def _ode_mode(rigid: Motion, t_eval, jumps=()):
    """eta from eta'' + 2 zeta w eta' + w^2 eta = -gain alpha, alpha the rigid body's (numerically
    between rate steps; a rate step d_omega, an impulse of alpha, makes eta' jump by -gain d_omega)."""
    w, z, g = 2 * np.pi * MODE.frequency_hz, MODE.damping_ratio, np.array(MODE.gain)

    def f(tt, y):
        alpha = 0.0 if jumps else (rigid.body_rate([tt + 1e-6])[0] - rigid.body_rate([tt - 1e-6])[0]) / 2e-6
        return np.concatenate([y[3:], -2 * z * w * y[3:] - w * w * y[:3] - g * alpha])
    y, t0, out = np.zeros(6), t_eval[0], []
    for t_jump, d_omega in list(jumps) + [(t_eval[-1] + 1, np.zeros(3))]:
        seg = t_eval[(t_eval >= t0) & (t_eval < t_jump)]
        if len(seg):
            sol = solve_ivp(f, (t0, seg[-1]), y, t_eval=seg, max_step=0.02, rtol=1e-10, atol=1e-14)
            out.append(sol.y[:3].T)
        if t_jump <= t_eval[-1]:
            sol = solve_ivp(f, (t0, t_jump), y, max_step=0.02, rtol=1e-10, atol=1e-14)
            y = sol.y[:, -1].copy()
            y[3:] -= g * d_omega
            t0 = t_jump
    return np.vstack(out)


@pytest.mark.parametrize("accel", [ACCEL, None], ids=["ramped", "stepped"])
def test_the_mode_is_the_damped_oscillator_driven_by_the_rigid_acceleration(accel):
    rigid, flexed = _motion(None, accel), _motion(MODE, accel)
    t = np.arange(START, START + 250, 0.05) + 0.013
    bounds = START + np.cumsum(DURATIONS)
    jumps = [] if accel is not None else [(b, d) for b, d in zip(bounds, np.diff(np.vstack([RATES, np.zeros(3)]), axis=0))
                                          if b < t[-1]]
    eta = flexed.body_angle(t) - rigid.body_angle(t)
    expected = _ode_mode(rigid, t, jumps)
    assert np.abs(eta).max() > (0.5 if accel else 10.0) * ARCSEC       # it really rings
    np.testing.assert_allclose(eta, expected, atol=1e-3 * np.abs(eta).max())
    # the trackers' attitude carries the same eta (first order)
    tilt = (rigid.attitude(t).inv() * flexed.attitude(t)).as_rotvec()
    np.testing.assert_allclose(tilt, eta, atol=1e-9)


BASE = '[run]\nname = "m"\nduration_s = 100.0\n'


@pytest.mark.parametrize("motion, message", [
    ('max_accel_deg_s2 = 0.02\n[[motion.segments]]\nduration_s = 5.0\nrate_deg_s = [0.29, 0, 0]\n',
     r"segments\[0\]: 5 s is too short"),
    ('max_accel_deg_s2 = 0.02\n[[motion.segments]]\nduration_s = 50.0\nrate_deg_s = [0.29, 0, 0]\n'
     '[[motion.segments]]\nduration_s = 50.0\nrate_deg_s = [0, 0.29, 0]\n', r"segments\[1\]: a ramp joins rates about one axis"),
])
def test_ramps_that_do_not_fit_are_refused_naming_the_segment(motion, message):
    with pytest.raises(ProfileError, match=message):
        parse_profile(BASE + "[motion]\n" + motion)


def test_the_mode_is_refused_in_the_closed_loop():
    with pytest.raises(ProfileError, match="structural_mode"):
        parse_profile(BASE + "[closed_loop]\n[motion.structural_mode]\nfrequency_hz = 0.8\ndamping_ratio = 0.01\n"
                      "gain = [0.1, 0.1, 0.1]\n")
