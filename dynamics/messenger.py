"""MESSENGER-like numbers for the truth models, and where each comes from (docs/DYNAMICS.md).

From public sources: launch mass about 1,107 kg of which about 600 kg propellant (press kit,
2004); sunshade on -Y (AAS 06-086, Fig 1); "Teldix reaction wheels" (AAS 06-086, no numbers);
EA spin about Y at one revolution per 3.5 h (AAS 06-086). Everything else is REPRESENTATIVE,
chosen to be plausible for a 1.1 t spacecraft of that shape, not MESSENGER's data:
- inertia: a 1.85 x 1.27 x 1.42 m (X, Y, Z) box of the launch mass plus two ~20 kg solar panels
  about 2.2 m out along +/-X, rounded, with small products of inertia so the full tensor is
  exercised. Y is the major axis, so the EA spin is about a (passively) stable axis.
- wheels: four on a pyramid about +Y (the EA spin axis), each tilted 54.74 deg from +Y (the angle
  of icd/geometry.py's gyro pyramid) at azimuths 0, 90, 180, 270 deg in the X-Z plane;
  7.5 N m s at 6,000 rpm, 0.075 N m, typical of a Teldix RSI-class wheel; friction 1 mN m
  Coulomb + 2 uN m per rad/s viscous (2.3 mN m drag at top speed).
- thrusters: four 22 N monopropellant thrusters on the -Z deck pushing along +Z (MESSENGER had
  22 N and 4.4 N thrusters and a 660 N main engine; the layout here is not its layout), valves
  opening 15 ms and closing 10 ms after their command.
"""
from __future__ import annotations

import math

from dynamics.params import BodyParams, DynamicsParams, ThrusterParams, WheelParams

MASS_KG = 1107.0
INERTIA_KG_M2 = ((310.0, -6.0, 4.0),
                 (-6.0, 640.0, -9.0),
                 (4.0, -9.0, 600.0))
IMU_POSITION_M = (0.30, -0.20, 0.40)

WHEEL_TILT = math.acos(1.0 / math.sqrt(3.0))          # from +Y
WHEEL_AZIMUTHS_DEG = (0.0, 90.0, 180.0, 270.0)          # in the X-Z plane, from +X towards +Z
WHEEL_MAX_SPEED = 6000.0 * 2.0 * math.pi / 60.0         # rad/s
WHEEL_MAX_MOMENTUM = 7.5                                # N m s


def wheel_axes() -> tuple[tuple[float, float, float], ...]:
    s, c = math.sin(WHEEL_TILT), math.cos(WHEEL_TILT)
    # round() makes cos 90 deg exactly 0, not 6e-17: the step then skips those terms
    return tuple((s * round(math.cos(math.radians(a)), 15), c, s * round(math.sin(math.radians(a)), 15))
                 for a in WHEEL_AZIMUTHS_DEG)


def messenger_wheels() -> tuple[WheelParams, ...]:
    return tuple(WheelParams(axis=g, spin_inertia_kg_m2=WHEEL_MAX_MOMENTUM / WHEEL_MAX_SPEED,
                             max_torque_nm=0.075, max_speed_rad_s=WHEEL_MAX_SPEED,
                             viscous_nm_s=2.0e-6, coulomb_nm=1.0e-3, coulomb_band_rad_s=0.05,
                             tach_pulses_per_rev=2048)
                 for g in wheel_axes())


def messenger_thrusters() -> tuple[ThrusterParams, ...]:
    corners = ((0.6, 0.5), (-0.6, 0.5), (-0.6, -0.5), (0.6, -0.5))   # (x, y) on the -Z deck
    return tuple(ThrusterParams(position_m=(x, y, -0.65), direction=(0.0, 0.0, 1.0), thrust_n=22.0,
                                on_delay_s=0.015, off_delay_s=0.010)
                 for x, y in corners)


def messenger_like(**overrides) -> DynamicsParams:
    """The default spacecraft; keyword arguments replace DynamicsParams fields."""
    fields = dict(body=BodyParams(mass_kg=MASS_KG, inertia_kg_m2=INERTIA_KG_M2, imu_position_m=IMU_POSITION_M),
                  wheels=messenger_wheels(), thrusters=messenger_thrusters())
    fields.update(overrides)
    return DynamicsParams(**fields)
