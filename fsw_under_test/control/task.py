"""The control task: ground commands, the mode, one wheel (and thruster) command per 50 Hz cycle.

Per cycle: the build's own 50 Hz IMU processing (rates50) gives the rate, the 1 Hz attitude task's
latest bias estimate is taken off it (the controller holds "IMU rate - estimated bias" at the
command, as the paper says), the attitude estimate is propagated with it for inertial hold, and the
law (law.py) turns it into wheel torques. FSW_CONTROL reports each second what the task believed.
"""
from __future__ import annotations

import math

import numpy as np
from fsw_under_test.control.guidance import CYCLE_S, Burn
from fsw_under_test.control.law import ControlLaw
from fsw_under_test.control.params import ControlParams
from fsw_under_test.control.rates50 import Build47CycleImu, CountCycleImu, GyroSolver, read_pull
from fsw_under_test.attitude import EstimatorParams
from fsw_under_test.attitude import quat
from icd.geometry import SUN_SENSOR_MATRIX
from icd.messages import (CMD_BIAS_ESTIMATION, CMD_MODE, CMD_TCM, CONTROL_BIAS_ESTIMATION, CONTROL_BURNING,
                          CONTROL_CUT_OFF, CONTROL_SUN_VALID, MODE_EA, MODE_INERTIAL, MODE_TCM, QUATERNION_LSB,
                          SUN_ANGLE_LSB_RAD, FswAttitude, FswControl, GroundCommand, Message, SunSensorMessage,
                          ThrusterCommand, WheelCommand, WheelTach)

DEG_H = math.pi / 180.0 / 3600.0
SUN_MOUNT = tuple(map(tuple, np.round(SUN_SENSOR_MATRIX).tolist()))   # R_BS rows: +Z_S -> -Y_B
NO_THRUST = (0.0, 0.0, 0.0, 0.0)


def sun_vector(m: SunSensorMessage) -> tuple[float, float, float] | None:
    """The body Sun vector from the head's two angles (None when the head reports invalid)."""
    if not m.status & 1:
        return None
    x, y = math.tan(m.alpha * SUN_ANGLE_LSB_RAD), math.tan(m.beta * SUN_ANGLE_LSB_RAD)
    norm = math.sqrt(x * x + y * y + 1.0)
    head = (x / norm, y / norm, 1.0 / norm)
    return tuple(r[0] * head[0] + r[1] * head[1] + r[2] * head[2] for r in SUN_MOUNT)


class ControlTask:
    def __init__(self, imu: CountCycleImu | Build47CycleImu, p: ControlParams) -> None:
        self.imu, self.p, self.law = imu, p, ControlLaw(p)
        self.mode, self.bias_estimation = MODE_EA, True
        self.bias = (0.0, 0.0, 0.0)             # rad/s, from the latest FSW_ATTITUDE
        self.q: quat.Quat | None = None         # attitude estimate, propagated per cycle
        self.hold_q: quat.Quat | None = None
        self.rate = (0.0, 0.0, 0.0)             # latest 50 Hz rate (held over a cycle without one)
        self.sun: tuple | None = None
        self.speeds = NO_THRUST
        self.burn: Burn | None = None
        self._rate_sum, self._cycles = [0.0, 0.0, 0.0], 0
        self.active = False                     # set by the first cycle: open-loop runs never see one

    @classmethod
    def for_build(cls, build47: bool, params: dict) -> "ControlTask":
        p = ControlParams.from_flight_params(params)
        gyros = GyroSolver(EstimatorParams.from_flight_params(params).calibration)   # the attitude task's
        return cls(Build47CycleImu(p.dt_tolerance_s, gyros) if build47 else CountCycleImu(gyros), p)

    # --- inputs ----------------------------------------------------------------------------
    def command(self, c: GroundCommand) -> None:
        if c.opcode == CMD_BIAS_ESTIMATION:
            self.bias_estimation = bool(c.arg[0])
        elif c.opcode == CMD_MODE:
            self._enter(int(c.arg[0]))
        elif c.opcode == CMD_TCM:
            self._enter(MODE_TCM)
            self.burn = Burn(float(c.arg[0]), float(c.arg[1]), self.p.tcm_accel_m_s2, self.p.valve_close_s)

    def _enter(self, mode: int) -> None:
        if mode in (MODE_INERTIAL, MODE_TCM) and self.mode == MODE_EA or self.hold_q is None:
            self.hold_q = self.q
        self.mode = mode

    def attitude(self, att: FswAttitude) -> None:
        """The 1 Hz estimate at the end of the frame: the bias the controller takes off, the attitude it propagates."""
        if all(map(math.isfinite, att.bias)):
            self.bias = tuple(b * DEG_H for b in att.bias) if self.bias_estimation else (0.0, 0.0, 0.0)
        if any(att.q):
            self.q = tuple(v * QUATERNION_LSB for v in att.q)

    # --- the 50 Hz cycle --------------------------------------------------------------------
    def cycle(self, second: int, cycle: int, pulls: list[bytes], sun: SunSensorMessage | None,
              tach: WheelTach | None) -> list[Message]:
        """THRUSTER_CMD (while burning) and WHEEL_CMD for the next cycle."""
        met = second + CYCLE_S * (cycle + 1)
        self.active = True
        readings = [read_pull(p) for p in pulls]
        imu = self.imu.cycle([r for r in readings if r is not None])
        if imu.rate is not None:
            self.rate = imu.rate
        (wx, wy, wz), (bx, by, bz) = self.rate, self.bias
        rate = (wx - bx, wy - by, wz - bz)
        total = self._rate_sum
        total[0] += rate[0]
        total[1] += rate[1]
        total[2] += rate[2]
        self._cycles += 1
        if self.q is not None:
            self.q = quat.mul(self.q, quat.from_rotvec((rate[0] * CYCLE_S, rate[1] * CYCLE_S, rate[2] * CYCLE_S)))
        if sun is not None:
            self.sun = sun_vector(sun)
        if tach is not None:
            self.speeds = tuple(tach.speed)
        out: list[Message] = []
        if self.burn is not None and not self.burn.cut_off:
            on = self.burn.cycle(met, imu.dv)
            out.append(ThrusterCommand(second, cycle, (on,) * 4))
            if self.burn.cut_off:
                self.mode = MODE_INERTIAL
        torques = self.law.ea(self.sun, rate, self.speeds) if self.mode == MODE_EA else \
            self.law.hold(self._hold_error(), rate, self.speeds)
        out.append(WheelCommand(second, cycle, self.mode, torques))
        return out

    def _hold_error(self) -> tuple[float, float, float]:
        if self.q is None or self.hold_q is None:
            return (0.0, 0.0, 0.0)
        return quat.as_rotvec(quat.relative(self.q, self.hold_q))   # body axes: estimate -> held

    def second(self, second: int) -> FswControl:
        n = max(self._cycles, 1)
        rate = tuple(s / n for s in self._rate_sum) if self._cycles else (math.nan,) * 3
        self._rate_sum, self._cycles = [0.0, 0.0, 0.0], 0
        burn = self.burn
        flags = (CONTROL_BIAS_ESTIMATION if self.bias_estimation else 0) | (CONTROL_SUN_VALID if self.sun else 0)
        if burn is not None:
            flags |= CONTROL_CUT_OFF if burn.cut_off else CONTROL_BURNING
        return FswControl(second, self.mode, flags, rate, self.sun or (math.nan,) * 3,
                          burn.dv if burn else math.nan, burn.cutoff_met if burn else math.nan)
