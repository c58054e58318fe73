"""The FSW's 50 Hz control task against closed forms: each build's own IMU processing of a cycle's
two messages (AAS 06-086 Table 2 for Build 4.7), the control law's torques, the TCM cut-off, the
ground commands, and the FSW's spacecraft model against the dynamics' numbers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics import messenger_like
from fsw_under_test.attitude import AttitudeEstimator, EstimatorParams
from fsw_under_test.control import params as sc
from fsw_under_test.control.guidance import Burn
from fsw_under_test.control.law import ControlLaw
from fsw_under_test.control.params import ControlParams
from fsw_under_test.control.rates50 import Build47CycleImu, CountCycleImu, read_pull
from fsw_under_test.control.task import ControlTask, sun_vector
from icd.geometry import ACCEL_AXES, GYRO_AXES
from icd.messages import (ACCEL_LSB_M_S, CMD_BIAS_ESTIMATION, CMD_MODE, CMD_TCM, GYRO_LSB_RAD, MODE_INERTIAL,
                          MODE_TCM, SUN_ANGLE_LSB_RAD, GroundCommand, ImuMessage, ImuPull, SunSensorMessage, WheelTach)

RATE = np.array([1e-3, -2e-3, 5e-4])           # rad/s, body
ACCEL = np.array([0.0, 0.0, 0.08])             # m/s^2, body
D_GYRO = GYRO_AXES @ RATE * 0.01 / GYRO_LSB_RAD    # counts per 10 ms (float: the counters floor the sum)
D_ACCEL = ACCEL_AXES @ ACCEL * 0.01 / ACCEL_LSB_M_S


def message(k: int) -> bytes:
    """S-SIRU message k of a steady rate and acceleration: counters floor(k * increment), mod 2^16."""
    gyro = tuple(int(math.floor(k * d)) % 65536 for d in D_GYRO)
    accel = tuple(int(math.floor(k * d)) % 65536 for d in D_ACCEL)
    return ImuMessage(k % 256, 0xFF, 0x02, (2500 * k) % 65536, gyro, accel).encode()


def pulls(indices: list[int], first_met: float = 100.01) -> list[bytes]:
    """Pull j reads message indices[j] at MET first_met + 0.01 j."""
    return [ImuPull(j, first_met + 0.01 * j, message(k)).encode() for j, k in enumerate(indices)]


def readings(indices):
    return [read_pull(p) for p in pulls(indices)]


def test_count_based_cycles_give_the_true_rate_through_stale_and_skipped_messages():
    imu = CountCycleImu()
    r = readings([0, 1, 2, 3, 3, 5, 6, 7, 8, 9])      # a stale pull (3 twice) and a skip (4)
    tolerance = 3 * GYRO_LSB_RAD / 0.01                # the counters' flooring, over 10 ms
    cycles = [imu.cycle(r[k:k + 2]) for k in range(0, 10, 2)]
    for out in cycles:
        assert out.rate == pytest.approx(RATE, abs=tolerance)
    # no gaps: the dV of messages 0..9 is all counted, whatever the pulls did
    assert sum(np.dot(c.dv, [0, 0, 1]) for c in cycles) == pytest.approx(0.08 * 0.09, abs=3 * ACCEL_LSB_M_S)


def test_build47_cycles_double_a_skip_and_lose_the_rejected_samples_dv():
    """Table 2, two messages a cycle: a stale message (tag 0) is rejected with the next one, the one
    after only serves as a reference (no retention of the last good angles), a skip's dTheta is
    divided by 10 ms; the cycle's rate is the mean of the rates it computed."""
    imu = Build47CycleImu(0.002)
    r = readings([0, 1, 2, 3, 3, 4, 5, 6, 7, 9])
    cycles = [imu.cycle(r[k:k + 2]) for k in range(0, 10, 2)]
    tolerance = 3 * GYRO_LSB_RAD / 0.01
    assert cycles[0].rate == pytest.approx(RATE, abs=tolerance)          # 0 -> 1
    assert cycles[1].rate == pytest.approx(RATE, abs=tolerance)          # 1 -> 2, 2 -> 3
    assert cycles[2].rate is None                                        # 3 stale, 4 after it: both rejected
    assert cycles[3].rate == pytest.approx(RATE, abs=tolerance)          # 5 a reference only, 5 -> 6
    assert cycles[4].rate == pytest.approx(1.5 * RATE, abs=tolerance)    # 6 -> 7 and the skip 7 -> 9 (doubled)
    # dV: 3 -> 4 and 4 -> 5 are lost with the rejected samples: 7 of the 9 message steps counted
    assert sum(np.dot(c.dv, [0, 0, 1]) for c in cycles) == pytest.approx(0.08 * 0.07, abs=3 * ACCEL_LSB_M_S)


def test_the_fsw_spacecraft_model_is_the_dynamics_one():
    p = messenger_like()
    assert np.allclose(sc.INERTIA_KG_M2, p.body.inertia_kg_m2)
    assert np.allclose(sc.WHEEL_AXES, [w.axis for w in p.wheels], atol=1e-15)
    assert sc.WHEEL_SPIN_INERTIA == pytest.approx(p.wheels[0].spin_inertia_kg_m2)
    assert np.allclose(np.array(sc.WHEEL_AXES).T @ sc.WHEEL_NULL, 0.0, atol=1e-15)   # no body torque
    thrust = sum(t.thrust_n for t in p.thrusters) / p.body.mass_kg
    assert sc.TCM_ACCEL_M_S2 == pytest.approx(thrust) and sc.VALVE_CLOSE_S == p.thrusters[0].off_delay_s


def test_wheel_torques_produce_the_demanded_body_torque():
    law = ControlLaw(ControlParams(null_gain_per_s=0.0))
    tau = (1e-3, -2e-3, 5e-4)
    u = np.array(law.wheel_torques(tau, [0.0] * 4))
    body = -np.array(sc.WHEEL_AXES).T @ u                      # the motors' reaction on the body
    assert body == pytest.approx(tau, abs=1e-15)


def test_ea_law_turns_the_sun_axis_onto_the_sun_and_holds_the_spin():
    law = ControlLaw(ControlParams())
    spin = ControlParams().ea_spin_rad_s
    u = law.ea((0.001, -1.0, 0.0), (0.0, spin, 0.0), (0.0,) * 4)       # Sun off towards +X, spin right
    body = -np.array(sc.WHEEL_AXES).T @ np.array(u)
    # d x s = (-Y) x (0.001 X - Y) = +0.001 Z: turning about +Z takes -Y towards +X (within the wheels' limit)
    assert body[2] == pytest.approx(600.0 * ControlParams().ea_bandwidth_rad_s ** 2 * 0.001, rel=0.02)
    u = law.ea((0.0, -1.0, 0.0), (0.0, spin * 1.01, 0.0), (0.0,) * 4)  # spinning fast: slow down about +Y
    assert (-np.array(sc.WHEEL_AXES).T @ np.array(u))[1] < 0


def test_tcm_cuts_off_when_the_measured_dv_with_the_valve_tail_reaches_the_target():
    burn = Burn(target_m_s=0.1, max_burn_s=100.0, nominal_accel=0.08, valve_close_s=0.01)
    on, t = [], 0.0
    while not burn.cut_off:
        t += 0.02
        on.append(burn.cycle(t, (0.0, 0.0, 0.08 * 0.02 if len(on) else 0.0)))
    # the dV counted, the last on-time and the closing delay at 0.08 m/s^2 make the target
    assert burn.dv + 0.08 * (on[-1] + 0.01) == pytest.approx(0.1, abs=1e-12)
    assert all(x == 0.02 for x in on[:-1]) and 0 <= on[-1] < 0.02


def test_bias_estimation_off_zeroes_the_estimate_and_holds_it():
    est = AttitudeEstimator(EstimatorParams())
    from fsw_under_test.attitude.mekf import GyroNoise, Mekf
    est.filter = Mekf((0.0, 0.0, 0.0, 1.0), (1e-6, 2e-6, 3e-6), np.eye(6) * 1e-6, 100.0,
                      GyroNoise.from_flight_units(0.0003, 0.0005))
    est.set_bias_estimation(False)
    assert est.filter.bias == (0.0, 0.0, 0.0)
    assert np.all(est.filter.P[3:, :] == 0) and np.all(est.filter.P[:, 3:] == 0)
    used, *_ = est._measure(100.0, (1e-4, 0.0, 0.0, 1.0), (1e-10, 0, 0, 0, 1e-10, 0, 0, 0, 1e-10), True)
    assert used and est.filter.bias == (0.0, 0.0, 0.0)


def test_ground_commands_switch_mode_start_a_burn_and_stop_bias_estimation():
    task = ControlTask.for_build(False, {})
    task.q = (0.0, 0.0, 0.0, 1.0)
    task.command(GroundCommand(0, CMD_MODE, 10.0, (float(MODE_INERTIAL), 0.0, 0.0)))
    assert task.mode == MODE_INERTIAL and task.hold_q == (0.0, 0.0, 0.0, 1.0)
    task.command(GroundCommand(1, CMD_TCM, 11.0, (2.0, 30.0, 0.0)))
    assert task.mode == MODE_TCM and task.burn.target_m_s == 2.0
    out = task.cycle(11, 0, pulls([0, 1]), None, WheelTach(0, (0,) * 4, (0.0,) * 4))
    assert [type(m).__name__ for m in out] == ["ThrusterCommand", "WheelCommand"] and out[0].on_time == (0.02,) * 4
    task.command(GroundCommand(2, CMD_BIAS_ESTIMATION, 12.0, (0.0, 0.0, 0.0)))
    assert not task.bias_estimation


def test_sun_vector_from_the_head_angles():
    # the head's +Z is body -Y (the sunshade), its +X body +X: alpha > 0 leans the Sun towards +X
    assert sun_vector(SunSensorMessage(0, 1, 0, 0)) == pytest.approx((0.0, -1.0, 0.0))
    a = sun_vector(SunSensorMessage(0, 1, 100, 0))
    assert a[0] == pytest.approx(math.sin(100 * SUN_ANGLE_LSB_RAD), rel=1e-6) and a[1] < 0
    assert sun_vector(SunSensorMessage(0, 0, 5, 5)) is None
