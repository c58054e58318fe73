"""The harness's handle on the truth: one call per 50 Hz control cycle, arrays for the IMU.

    dyn = Dynamics(messenger_like(), InitialState(met=start))
    truth = dyn.step(CycleCommand(wheel_torque_nm=(...), thruster_on_s=(...)))   # one cycle
    imu = dyn.sample(sample_mets)                                              # any instants since

Cycle k spans [t0 + k dt, t0 + (k + 1) dt] (dt = cycle_s, times computed, never summed). Its
command is held over it: motor torques saturated at its start as Basilisk's
ReactionWheelStateEffector::ConfigureRWRequests does (clip to +/- max torque; none that would
spin a wheel at or beyond its speed limit faster), thruster on-times through dynamics.thrusters.
RK4 (dynamics.rigid_body) in substeps of at most dt / substeps, split at valve transitions. Pure Python floats in a fixed
order: the same inputs give bit-identical outputs.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from dynamics.history import SampledTruth, TruthHistory
from dynamics.params import DynamicsParams
from dynamics.rigid_body import H, V, W, body_inertia_without_spin, make_stepper
from dynamics.tachometer import TachReading, Tachometers
from dynamics.thrusters import Valves, ValveState


@dataclass(frozen=True)
class InitialState:
    met: float
    q_bi: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    omega_b: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wheel_speed_rad_s: tuple[float, ...] | None = None      # relative to the body; None: all 0


@dataclass(slots=True)
class CycleCommand:
    wheel_torque_nm: Sequence[float]           # motor torque asked of each wheel
    thruster_on_s: Sequence[float] = ()        # on-time of each thruster from the cycle's start


@dataclass(slots=True)
class CycleTruth:
    met: float                                 # the cycle's end
    q_bi: tuple[float, ...]
    omega_b: tuple[float, ...]
    wheel_speed_rad_s: tuple[float, ...]       # true, relative to the body
    wheel_torque_nm: tuple[float, ...]         # motor torque applied over the cycle (saturated)
    valves_open: tuple[bool, ...]              # at the cycle's end
    dv_inertial: tuple[float, ...]             # CoM velocity change from thrust since the start


@dataclass(frozen=True)
class DynamicsState:
    """Everything step(), sample() and read_tachometers() depend on: restore() continues
    bit-identically."""
    t0: float
    k: int
    y: tuple
    c: tuple
    valves: ValveState
    tach_last: tuple
    history: tuple


class Dynamics:
    def __init__(self, params: DynamicsParams, initial: InitialState) -> None:
        self.p, self.t0, self.k, self.n = params, float(initial.met), 0, len(params.wheels)
        self.coast, self.thrust = make_stepper(params, thrust=False), make_stepper(params, thrust=True)
        self.y, self.c = self._initial_state(initial), (0.0, 0.0, 0.0)
        self.h_step = params.cycle_s / params.substeps
        self.limits = tuple((w.max_torque_nm, w.max_speed_rad_s) for w in params.wheels)
        self.min_torque = min((w.max_torque_nm for w in params.wheels), default=0.0)
        self.min_speed = min((w.max_speed_rad_s for w in params.wheels), default=0.0)
        self.wheels = tuple((*w.axis, 1.0 / w.spin_inertia_kg_m2) for w in params.wheels)
        self.r_imu = tuple(float(x) for x in params.body.imu_position_m)
        self.valves = Valves(params.thrusters, params.body.mass_kg, params.cycle_s)
        self.tach = Tachometers([w.tach_pulses_per_rev for w in params.wheels], self.t0, self.y[H + self.n:])
        self.history = TruthHistory(self.t0, self.y[:H] + self.c, self.r_imu, params.history_s, params.cycle_s)
        self.ext0 = (*(float(x) for x in params.body.disturbance_torque_nm), 0.0, 0.0, 0.0)
        self.speeds = self.wheel_speeds()
        self.g_last = self._centripetal_accel(self.y)
        self._no_thrusters = (0.0,) * len(params.thrusters)

    def _initial_state(self, s: InitialState) -> tuple:
        q = np.array(s.q_bi, float)
        q /= np.linalg.norm(q)
        w = np.array(s.omega_b, float)
        speeds = s.wheel_speed_rad_s or (0.0,) * len(self.p.wheels)
        h = [wh.spin_inertia_kg_m2 * (om + float(np.dot(wh.axis, w))) for wh, om in zip(self.p.wheels, speeds)]
        return (*q.tolist(), *w.tolist(), *(0.0,) * 6, *h, *(0.0,) * len(h))

    @property
    def met(self) -> float:
        return self.t0 + self.k * self.p.cycle_s

    def wheel_speeds(self, y: tuple | None = None) -> tuple[float, ...]:
        y = self.y if y is None else y
        wx, wy, wz = y[W:W + 3]
        return tuple(h * inv_j - (gx * wx + gy * wy + gz * wz)
                     for (gx, gy, gz, inv_j), h in zip(self.wheels, y[H:H + self.n]))

    def _saturate(self, cmd: Sequence[float]) -> tuple[float, ...]:
        u = tuple(map(float, cmd))
        if self.n and max(map(abs, u)) <= self.min_torque and max(map(abs, self.speeds)) < self.min_speed:
            return u                                       # the usual cycle: nothing to limit
        out = []
        for (u_max, w_max), u, om in zip(self.limits, cmd, self.speeds):
            u = min(max(float(u), -u_max), u_max)
            out.append(0.0 if abs(om) >= w_max and om * u >= 0.0 else u)
        return tuple(out)

    def _integrate(self, y: tuple, span: float, u: tuple, ext: tuple) -> tuple:
        kernel = self.thrust if (ext[3] or ext[4] or ext[5]) else self.coast
        steps = 1 if span <= self.h_step * (1.0 + 1e-9) else math.ceil(span / self.h_step - 1e-9)
        for _ in range(steps):
            y = kernel(y, span / steps, u, ext)
        return y

    def step(self, cmd: CycleCommand) -> CycleTruth:
        """Integrate one control cycle with its command held; the truth at its end."""
        dt = self.p.cycle_s
        t0, t1 = self.t0 + self.k * dt, self.t0 + (self.k + 1) * dt
        u, y0 = self._saturate(cmd.wheel_torque_nm), self.y
        on = cmd.thruster_on_s if len(cmd.thruster_on_s) else self._no_thrusters
        if len(u) != self.n or len(on) != len(self._no_thrusters):
            raise ValueError(f"a command has {self.n} wheel torques and {len(self._no_thrusters)} on-times "
                             "(none for all off)")
        if self.valves.busy() or any(on):
            self.valves.command(t0, on)
            y, (ex, ey, ez) = y0, self.ext0[:3]
            for a, b, wr in self.valves.segments(t0, t1):
                self.history.force_change(a, wr[3:])
                y = self._integrate(y, b - a, u, (ex + wr[0], ey + wr[1], ez + wr[2], wr[3], wr[4], wr[5]))
        elif self.p.substeps == 1:
            y = self.coast(y0, dt, u, self.ext0)
        else:
            y = self._integrate(y0, dt, u, self.ext0)
        self.c = self._centripetal(y, dt)
        self.y, self.k = y, self.k + 1
        self.speeds = self.wheel_speeds(y)
        self.history.add(t1, y[:H] + self.c)
        return CycleTruth(t1, y[:4], y[W:W + 3], self.speeds, u, tuple(self.valves.state.open), y[V:V + 3])

    def _centripetal_accel(self, y: tuple) -> tuple[float, float, float]:
        rx, ry, rz = self.r_imu
        wx, wy, wz = y[W:W + 3]
        ox, oy, oz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
        return (wy * oz - wz * oy, wz * ox - wx * oz, wx * oy - wy * ox)

    def _centripetal(self, y: tuple, dt: float) -> tuple:
        """c + integral of w x (w x r) over the cycle, trapezoidal (it is ~1e-7 m/s^2 and smooth)."""
        (a0, a1, a2), (b0, b1, b2) = self.g_last, self._centripetal_accel(y)
        self.g_last, c, half = (b0, b1, b2), self.c, 0.5 * dt
        return (c[0] + half * (a0 + b0), c[1] + half * (a1 + b1), c[2] + half * (a2 + b2))

    def read_tachometers(self) -> TachReading:
        """The wheel tachometers now (the last cycle's end): counts and speed since the last read."""
        return self.tach.read(self.met, self.y[H + self.n:])

    def sample(self, met) -> SampledTruth:
        """Truth at instants within the kept history (history_s back) up to the last cycle's end."""
        return self.history.sample(met)

    # --- snapshot ------------------------------------------------------------------------------
    def snapshot(self) -> DynamicsState:
        return DynamicsState(self.t0, self.k, self.y, self.c, self.valves.state.copy(), self.tach.last, self.history.state())

    def restore(self, s: DynamicsState) -> None:
        self.t0, self.k, self.y, self.c, self.tach.last = s.t0, s.k, s.y, s.c, s.tach_last
        self.speeds, self.g_last = self.wheel_speeds(), self._centripetal_accel(self.y)
        self.valves.restore(s.valves)
        self.history.restore(s.history)

    # --- conserved quantities (checks and scoring; numpy, not per cycle) -------------------------
    def angular_momentum_b(self) -> np.ndarray:
        """Total angular momentum, body axes: I' w + sum g h."""
        y = self.y
        g = np.array([w.axis for w in self.p.wheels], float).reshape(-1, 3)
        return body_inertia_without_spin(self.p) @ np.array(y[W:W + 3]) + g.T @ np.array(y[H:H + self.n])

    def angular_momentum_inertial(self) -> np.ndarray:
        return Rotation.from_quat(self.y[:4]).apply(self.angular_momentum_b())

    def kinetic_energy(self) -> float:
        """w.I'w/2 + sum h^2 / 2J: the body's and the wheels' rotational energy."""
        w = np.array(self.y[W:W + 3])
        h = np.array(self.y[H:H + self.n])
        j = np.array([wh.spin_inertia_kg_m2 for wh in self.p.wheels])
        return float(0.5 * w @ body_inertia_without_spin(self.p) @ w + np.sum(0.5 * h * h / j))
