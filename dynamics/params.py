"""Parameter records of the truth models (docs/DYNAMICS.md); the numbers live in dynamics.messenger.

Frames: body B, origin at the centre of mass (positions below are relative to it), axes as in
icd/geometry.py (sunshade on -Y). Units SI; angles in radians unless a name says otherwise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


def _unit(v: Vec3, what: str) -> Vec3:
    n = math.sqrt(sum(c * c for c in v))
    if not math.isclose(n, 1.0, rel_tol=1e-9):
        raise ValueError(f"{what} must be a unit vector, has norm {n}")
    return v


@dataclass(frozen=True)
class BodyParams:
    mass_kg: float
    inertia_kg_m2: Mat3                    # about the CoM, body axes, wheels included as rigid parts
    imu_position_m: Vec3 = (0.0, 0.0, 0.0)  # accelerometers' reference point
    disturbance_torque_nm: Vec3 = (0.0, 0.0, 0.0)   # constant external torque, body axes (e.g. solar)

    def __post_init__(self) -> None:
        i = self.inertia_kg_m2
        if any(abs(i[r][c] - i[c][r]) > 1e-12 * abs(i[0][0]) for r in range(3) for c in range(3)):
            raise ValueError("inertia tensor must be symmetric")
        if self.mass_kg <= 0:
            raise ValueError("mass must be positive")


@dataclass(frozen=True)
class WheelParams:
    """One reaction wheel. Friction: -(coulomb sign(W) + viscous W) outside +/-coulomb_band, linear
    inside it (Basilisk's omegaLimitCycle); W is the speed relative to the body."""
    axis: Vec3                       # unit spin axis, body
    spin_inertia_kg_m2: float
    max_torque_nm: float             # motor command clipped to +/- this
    max_speed_rad_s: float           # no motor torque that would spin it faster (momentum limit)
    viscous_nm_s: float = 0.0        # N m per rad/s
    coulomb_nm: float = 0.0
    coulomb_band_rad_s: float = 0.01
    tach_pulses_per_rev: int = 2048

    def __post_init__(self) -> None:
        _unit(self.axis, "wheel axis")
        if self.coulomb_band_rad_s <= 0 or self.spin_inertia_kg_m2 <= 0:
            raise ValueError("wheel spin inertia and Coulomb band must be positive")

    @property
    def max_momentum_nms(self) -> float:
        return self.spin_inertia_kg_m2 * self.max_speed_rad_s


@dataclass(frozen=True)
class ThrusterParams:
    """A valve-driven thruster: force thrust_n * thrust_scale along the misaligned direction, from
    on_delay_s after its command opens to off_delay_s after its command closes."""
    position_m: Vec3                 # relative to the CoM
    direction: Vec3                  # unit, nominal direction of the force ON the spacecraft
    thrust_n: float
    on_delay_s: float = 0.0
    off_delay_s: float = 0.0
    thrust_scale: float = 1.0        # actual / nominal thrust
    misalignment_rad: Vec3 = (0.0, 0.0, 0.0)   # rotation vector applied to the direction

    def __post_init__(self) -> None:
        _unit(self.direction, "thruster direction")
        if self.on_delay_s < 0 or self.off_delay_s < 0:
            raise ValueError("valve delays must be >= 0")


@dataclass(frozen=True)
class DynamicsParams:
    body: BodyParams
    wheels: tuple[WheelParams, ...] = ()
    thrusters: tuple[ThrusterParams, ...] = ()
    cycle_s: float = 0.02            # the 50 Hz control cycle: commands are held over one
    substeps: int = 1                # RK4 steps per cycle (each also split at valve events)
    history_s: float = 2.0           # how far back sample() can look

    def __post_init__(self) -> None:
        h = self.cycle_s / self.substeps
        for w in self.wheels:
            # inside the Coulomb band friction is a stiff linear drag: keep its time constant
            # J * band / coulomb >= 2 steps so RK4 follows it without overshoot
            if w.coulomb_nm > 0 and w.spin_inertia_kg_m2 * w.coulomb_band_rad_s / w.coulomb_nm < 2 * h:
                raise ValueError("wheel Coulomb band too narrow for the integration step")
