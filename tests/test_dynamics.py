"""The truth dynamics against closed-form results: conservation, principal-axis torque, wheel
momentum exchange, friction decay, limits, tachometer, valve latency, dV, determinism, snapshot."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dynamics import (BodyParams, CycleCommand, Dynamics, DynamicsParams, InitialState, ThrusterParams,
                      WheelParams, messenger_like)

DT = 0.02
DIAG = (310.0, 640.0, 600.0)
J = 7.5 / 628.3185307179587
T0 = 5000.0


def body(diag=DIAG, **kw) -> BodyParams:
    return BodyParams(mass_kg=1100.0, inertia_kg_m2=((diag[0], 0.0, 0.0), (0.0, diag[1], 0.0), (0.0, 0.0, diag[2])), **kw)


def wheel_y(**kw) -> WheelParams:
    args = dict(axis=(0.0, 1.0, 0.0), spin_inertia_kg_m2=J, max_torque_nm=0.075, max_speed_rad_s=628.3)
    args.update(kw)
    return WheelParams(**args)


def run(dyn: Dynamics, cycles: int, torque=(), thrusters=()) -> list:
    return [dyn.step(CycleCommand(torque, thrusters)) for _ in range(cycles)]


def j_eff(i_body: float, j: float = J) -> float:
    """Effective inertia of a wheel's speed relative to a free body about a principal axis."""
    return 1.0 / (1.0 / j + 1.0 / (i_body - j))


def test_torque_free_motion_conserves_inertial_momentum_and_energy():
    wheels = tuple(WheelParams(axis=w.axis, spin_inertia_kg_m2=w.spin_inertia_kg_m2, max_torque_nm=0.075,
                               max_speed_rad_s=628.3) for w in messenger_like().wheels)   # frictionless
    p = DynamicsParams(body=messenger_like().body, wheels=wheels)
    dyn = Dynamics(p, InitialState(T0, omega_b=(0.02, 0.05, -0.03), wheel_speed_rad_s=(300.0, -150.0, 80.0, 20.0)))
    h0, e0, w0 = dyn.angular_momentum_inertial(), dyn.kinetic_energy(), np.array(dyn.y[4:7])
    run(dyn, 10_000, torque=(0.0,) * 4)                         # 200 s, several nutation periods
    assert np.linalg.norm(np.array(dyn.y[4:7]) - w0) > 1e-3    # the body did tumble
    assert np.linalg.norm(dyn.angular_momentum_inertial() - h0) < 1e-11 * np.linalg.norm(h0)
    assert abs(dyn.kinetic_energy() - e0) < 1e-11 * e0


def test_constant_torque_about_a_principal_axis_gives_omega_t_over_i():
    torque = 0.01
    dyn = Dynamics(DynamicsParams(body=body(disturbance_torque_nm=(0.0, torque, 0.0))), InitialState(T0))
    truth = run(dyn, 5000)[-1]                                   # 100 s
    t = 100.0
    assert truth.omega_b == pytest.approx((0.0, torque * t / DIAG[1], 0.0), abs=1e-15)
    angle = torque * t * t / (2.0 * DIAG[1])
    expected = Rotation.from_rotvec([0.0, angle, 0.0]).as_quat()
    assert np.allclose(truth.q_bi, expected, atol=1e-13)


def test_wheel_torque_spins_the_body_the_other_way_and_conserves_momentum():
    u, t = 0.02, 10.0
    dyn = Dynamics(DynamicsParams(body=body(), wheels=(wheel_y(),)), InitialState(T0))
    truth = run(dyn, 500, torque=(u,))[-1]
    assert truth.omega_b[1] == pytest.approx(-u * t / (DIAG[1] - J), rel=1e-12)
    assert truth.wheel_speed_rad_s[0] == pytest.approx(u * t * (1.0 / J + 1.0 / (DIAG[1] - J)), rel=1e-12)
    assert np.abs(dyn.angular_momentum_b()).max() < 1e-15


@pytest.mark.parametrize("viscous, coulomb", [(2e-4, 0.0), (0.0, 1e-3), (2e-4, 1e-3)])
def test_friction_spins_a_free_wheel_down_in_closed_form(viscous, coulomb):
    w0, band = 15.0, 0.05                # Coulomb alone stops it after ~180 s
    dyn = Dynamics(DynamicsParams(body=body(), wheels=(wheel_y(viscous_nm_s=viscous, coulomb_nm=coulomb,
                                                               coulomb_band_rad_s=band),)),
                   InitialState(T0, wheel_speed_rad_s=(w0,)))
    speeds = np.array([tr.wheel_speed_rad_s[0] for tr in run(dyn, 10_000, torque=(0.0,))])
    t = DT * np.arange(1, len(speeds) + 1)
    je = j_eff(DIAG[1])
    if coulomb == 0.0:
        expected = w0 * np.exp(-viscous * t / je)
    elif viscous == 0.0:
        expected = w0 - coulomb * t / je
    else:
        expected = (w0 + coulomb / viscous) * np.exp(-viscous * t / je) - coulomb / viscous
    outside = expected > band
    assert outside.sum() > 1000
    assert np.allclose(speeds[outside], expected[outside], rtol=1e-9, atol=1e-9)
    if coulomb:                          # it stops: decays inside the band, never reverses
        assert speeds.min() >= 0.0 and speeds[-1] < 1e-6


def test_a_torque_command_beyond_the_limit_is_clipped():
    dyn = Dynamics(DynamicsParams(body=body(), wheels=(wheel_y(max_torque_nm=0.075),)), InitialState(T0))
    truths = run(dyn, 100, torque=(1.0,))
    assert {tr.wheel_torque_nm[0] for tr in truths} == {0.075}
    assert truths[-1].omega_b[1] == pytest.approx(-0.075 * 2.0 / (DIAG[1] - J), rel=1e-12)


def test_the_speed_limit_stops_motor_torque_that_would_spin_the_wheel_faster():
    w_max = 100.0
    dyn = Dynamics(DynamicsParams(body=body(), wheels=(wheel_y(max_speed_rad_s=w_max, coulomb_nm=1e-3),)),
                   InitialState(T0, wheel_speed_rad_s=(w_max - 1.0,)))
    truths = run(dyn, 2000, torque=(0.075,))
    speeds = np.array([tr.wheel_speed_rad_s[0] for tr in truths])
    step = 0.075 * DT / j_eff(DIAG[1])                            # one cycle at full torque
    assert speeds.max() < w_max + step and speeds[-500:].min() > w_max - 2 * step
    assert 0.0 in {tr.wheel_torque_nm[0] for tr in truths}
    assert run(dyn, 1, torque=(-0.075,))[0].wheel_torque_nm[0] == -0.075   # slowing down is allowed


def test_tachometer_counts_pulses_of_the_relative_angle():
    w, n = 37.0, 2048
    dyn = Dynamics(DynamicsParams(body=body(), wheels=(wheel_y(tach_pulses_per_rev=n),)),
                   InitialState(T0, wheel_speed_rad_s=(w,)))
    readings = []
    for _ in range(500):
        run(dyn, 1, torque=(0.0,))
        readings.append(dyn.read_tachometers())
    t = DT * np.arange(1, 501)
    pulses = np.floor(w * t * n / (2 * math.pi))
    assert [r.count[0] for r in readings] == (pulses % 65536).astype(int).tolist()
    lsb = 2 * math.pi / (n * DT)
    speeds = np.array([r.speed_rad_s[0] for r in readings])
    assert np.allclose(speeds / lsb, np.round(speeds / lsb)) and np.abs(speeds - w).max() <= lsb
    assert abs(speeds.mean() - w) <= lsb / len(speeds)


def thruster_craft(on_delay=0.013, off_delay=0.007, **kw) -> Dynamics:
    thr = ThrusterParams(position_m=kw.pop("position_m", (0.0, 0.0, 0.0)), direction=(0.0, 0.0, 1.0), thrust_n=22.0,
                         on_delay_s=on_delay, off_delay_s=off_delay, **kw)
    return Dynamics(DynamicsParams(body=body(), thrusters=(thr,)), InitialState(T0))


def test_valve_latency_delays_the_force_by_exactly_the_latency():
    dyn = thruster_craft()
    a = 22.0 / 1100.0
    run(dyn, 10, thrusters=(0.0,))
    run(dyn, 50, thrusters=(DT,))                                 # commanded open from T0 + 0.2 for 1 s
    run(dyn, 10, thrusters=(0.0,))
    t_on, t_off = T0 + 0.2 + 0.013, T0 + 1.2 + 0.007
    t = np.linspace(T0 + 0.1, T0 + 1.4, 1301)
    expected = a * np.clip(np.minimum(t, t_off) - t_on, 0.0, None)
    s = dyn.sample(t)
    assert np.allclose(s.dv_imu_b[:, 2], expected, rtol=0, atol=1e-14)
    assert np.allclose(s.accel_imu_b[:, 2], np.where((t >= t_on) & (t < t_off), a, 0.0), atol=1e-14)


def test_a_short_pulse_opens_late_and_closes_late_and_a_shorter_one_never_opens():
    a = 22.0 / 1100.0
    dyn = thruster_craft()
    run(dyn, 5, thrusters=(0.0,))
    run(dyn, 1, thrusters=(0.011,))                              # 11 ms pulse
    run(dyn, 5, thrusters=(0.0,))
    assert dyn.y[12] == pytest.approx(a * (0.011 - 0.013 + 0.007), rel=1e-12)
    dyn = thruster_craft()
    run(dyn, 1, thrusters=(0.004,))                              # under on - off delay (6 ms)
    run(dyn, 5, thrusters=(0.0,))
    assert dyn.y[10:13] == (0.0, 0.0, 0.0)


def test_dv_of_a_constant_thrust_is_f_t_over_m_along_the_misaligned_axis():
    tilt = 0.01
    dyn = thruster_craft(on_delay=0.01, off_delay=0.01, thrust_scale=1.02, misalignment_rad=(tilt, 0.0, 0.0))
    truth = run(dyn, 500, thrusters=(DT,))[-1]                   # 10 s commanded, still open at the end
    t_on = 10.0 - 0.01
    dv = 22.0 * 1.02 * t_on / 1100.0
    assert np.allclose(truth.dv_inertial, dv * np.array([0.0, -math.sin(tilt), math.cos(tilt)]), rtol=1e-12, atol=1e-15)
    assert np.abs(truth.omega_b).max() == 0.0                      # through the CoM: no torque


def test_an_offset_thruster_torques_the_body_by_r_cross_f():
    dyn = thruster_craft(on_delay=0.0, off_delay=0.0, position_m=(0.5, 0.0, 0.0))
    truth = run(dyn, 100, thrusters=(DT,))[-1]                   # 2 s
    assert truth.omega_b == pytest.approx((0.0, -0.5 * 22.0 * 2.0 / DIAG[1], 0.0), rel=1e-12)


def test_sampled_truth_between_cycles_follows_a_steady_spin_in_closed_form():
    w, r = 0.01, (0.4, -0.2, 0.3)
    dyn = Dynamics(DynamicsParams(body=body(imu_position_m=r)), InitialState(T0, omega_b=(0.0, w, 0.0)))
    run(dyn, 100)
    t = T0 + np.array([1.0, 1.0037, 1.5111, 1.99999, 2.0])
    s = dyn.sample(t)
    dt = t - T0
    assert np.allclose(s.body_angle_b, np.outer(dt, [0.0, w, 0.0]), atol=1e-15)
    assert np.allclose(s.q_bi, Rotation.from_rotvec(np.outer(dt, [0.0, w, 0.0])).as_quat(), atol=1e-14)
    centripetal = -w * w * np.array([r[0], 0.0, r[2]])
    assert np.allclose(s.accel_imu_b, centripetal, atol=1e-16)
    assert np.allclose(s.dv_imu_b, np.outer(dt, centripetal), atol=1e-16)
    with pytest.raises(ValueError):
        dyn.sample([T0 + 2.01])


def random_commands(seed: int, cycles: int) -> list[CycleCommand]:
    rng = np.random.default_rng(seed)
    torque = rng.normal(0.0, 0.03, (cycles, 4))
    on = np.where(rng.random((cycles, 4)) < 0.05, rng.uniform(0.0, DT, (cycles, 4)), 0.0)
    return [CycleCommand(tuple(u), tuple(o)) for u, o in zip(torque.tolist(), on.tolist())]


def test_two_runs_with_the_same_commands_are_bit_identical():
    cmds = random_commands(7, 1500)
    outs = []
    for _ in range(2):
        dyn = Dynamics(messenger_like(), InitialState(T0, omega_b=(0.0, 5e-4, 0.0), wheel_speed_rad_s=(50.0, 0, 0, -20.0)))
        truths = [dyn.step(c) for c in cmds]
        outs.append((truths, dyn.sample(np.linspace(dyn.met - 1.0, dyn.met, 333)), dyn.read_tachometers()))
    (a, sa, ta), (b, sb, tb) = outs
    assert a == b and ta == tb
    assert all(np.array_equal(x, y) for x, y in zip(vars(sa).values(), vars(sb).values()))
    assert any(any(tr.valves_open) for tr in a)                  # the thrusters did fire


def test_a_restored_snapshot_continues_bit_identically():
    cmds = random_commands(11, 600)
    dyn = Dynamics(messenger_like(), InitialState(T0, omega_b=(1e-4, 5e-4, 0.0)))
    for c in cmds[:300]:
        dyn.step(c)
    snap = dyn.snapshot()
    first = [dyn.step(c) for c in cmds[300:]]
    other = Dynamics(messenger_like(), InitialState(0.0))          # a different start: restore sets all
    other.restore(snap)
    assert [other.step(c) for c in cmds[300:]] == first
    t = np.linspace(dyn.met - 1.5, dyn.met, 77)
    assert np.array_equal(other.sample(t).dv_imu_b, dyn.sample(t).dv_imu_b)


def test_a_command_of_the_wrong_size_is_refused():
    dyn = Dynamics(messenger_like(), InitialState(T0))
    with pytest.raises(ValueError, match="4 wheel torques"):
        dyn.step(CycleCommand((0.0,) * 3))
    with pytest.raises(ValueError, match="4 on-times"):
        dyn.step(CycleCommand((0.0,) * 4, (0.02,)))


def test_a_coulomb_band_too_narrow_for_the_step_is_refused():
    with pytest.raises(ValueError, match="Coulomb band"):
        DynamicsParams(body=body(), wheels=(wheel_y(coulomb_nm=1e-3, coulomb_band_rad_s=1e-4),))


def test_sampling_between_cycle_ends_agrees_with_an_integration_on_a_finer_grid():
    """Torque-free tumble with spinning wheels: sample() of a 20 ms run at the mid-cycles against
    the cycle ends of a 10 ms run with 4 substeps (a different, finer integration)."""
    def craft(cycle_s, substeps):
        p = messenger_like(cycle_s=cycle_s, substeps=substeps, thrusters=())
        return Dynamics(p, InitialState(T0, omega_b=(0.01, 0.02, -0.015), wheel_speed_rad_s=(200.0, -90.0, 40.0, 5.0)))
    coarse, fine = craft(0.02, 1), craft(0.01, 4)
    run(coarse, 50, torque=(0.0,) * 4)
    mids = [tr for tr in run(fine, 100, torque=(0.0,) * 4)][0::2]              # T0 + 0.01, 0.03, ...
    s = coarse.sample([tr.met for tr in mids])
    assert np.abs(s.omega_b - np.array([tr.omega_b for tr in mids])).max() < 1e-9
    q_fine = np.array([tr.q_bi for tr in mids])
    q_fine = np.where(q_fine[:, 3:] < 0, -q_fine, q_fine)
    assert np.abs(s.q_bi - q_fine).max() < 1e-9
