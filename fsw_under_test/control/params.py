"""What the control task knows of the spacecraft, as flight parameters (docs/FLIGHT_PARAMS.md).

The defaults are the FSW's model of the bench's spacecraft (docs/DYNAMICS.md: inertia, the wheel
pyramid about +Y, four 22 N thrusters along +Z); a test keeps them equal to dynamics.messenger.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

_TILT = math.acos(1.0 / math.sqrt(3.0))
_S, _C = math.sin(_TILT), math.cos(_TILT)

INERTIA_KG_M2 = ((310.0, -6.0, 4.0), (-6.0, 640.0, -9.0), (4.0, -9.0, 600.0))
WHEEL_AXES = ((_S, _C, 0.0), (0.0, _C, _S), (-_S, _C, 0.0), (0.0, _C, -_S))
WHEEL_NULL = (0.5, -0.5, 0.5, -0.5)          # unit vector with sum(n_i g_i) = 0
WHEEL_SPIN_INERTIA = 7.5 / (6000.0 * 2.0 * math.pi / 60.0)
THRUST_AXIS = (0.0, 0.0, 1.0)
THRUSTERS = 4
TCM_ACCEL_M_S2 = 4 * 22.0 / 1107.0           # nominal: used until the burn has measured its own
VALVE_CLOSE_S = 0.010                        # the FSW's knowledge of the valve closing delay
SUN_AXIS = (0.0, -1.0, 0.0)                  # the sunshade: EA holds it on the Sun
EA_SPIN_DEG_S = 360.0 / 12_600.0             # one revolution per 3.5 h, about +Y


@dataclass(frozen=True)
class ControlParams:
    ea_spin_rad_s: float = math.radians(EA_SPIN_DEG_S)
    # EA: Sun-pointing natural frequency; the spin's rate loop has gain 2 zeta wn = 0.28 /s, a 3.6 s
    # time constant. Fig 9's dip "rises back" within a burst's ~15 s noisy part, so the flight loop
    # was faster than that; at 0.05 rad/s (14 s) the dip and the tail's plateau merge into one.
    ea_bandwidth_rad_s: float = 0.2
    hold_bandwidth_rad_s: float = 0.1        # inertial hold
    damping: float = 0.7
    null_gain_per_s: float = 0.02            # wheel momentum in the null space, driven to its bias
    null_speed_rad_s: float = 100.0          # that bias: keeps the wheels away from zero speed
    max_torque_nm: float = 0.075
    tcm_accel_m_s2: float = TCM_ACCEL_M_S2
    valve_close_s: float = VALVE_CLOSE_S
    dt_tolerance_s: float = 0.002            # Build 4.7's dt limit check (its 50 Hz path has one too)

    @classmethod
    def from_flight_params(cls, params: dict) -> "ControlParams":
        spin = params.get("ctrl_ea_spin_deg_s")
        return cls(ea_spin_rad_s=math.radians(float(spin)) if spin is not None else cls.ea_spin_rad_s,
                   ea_bandwidth_rad_s=float(params.get("ctrl_ea_bandwidth_rad_s", cls.ea_bandwidth_rad_s)),
                   hold_bandwidth_rad_s=float(params.get("ctrl_hold_bandwidth_rad_s", cls.hold_bandwidth_rad_s)),
                   tcm_accel_m_s2=float(params.get("ctrl_tcm_accel_m_s2", cls.tcm_accel_m_s2)),
                   dt_tolerance_s=float(params.get("dt_tolerance_s", cls.dt_tolerance_s)))
