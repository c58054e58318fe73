"""Nominal sensor geometry, shared by the emulators (truth) and the FSW (flight parameters).

Frames: body B is the spacecraft frame (sunshade on -Y). The S-SIRU frame is aligned with B.
Quaternions are scalar last [x, y, z, w], Hamilton product, and represent attitude the way
scipy.spatial.transform.Rotation does: R(q_BI) maps body components to inertial ones
(v_I = R v_B). Kinematics: q(t + dt) = q(t) * exp(omega_B dt). With that, the paper's
q_err = conj(q_ast1) * q_ast2 is the AST2-relative misalignment in body coordinates.
"""
from __future__ import annotations

import numpy as np

GYRO_NAMES = ("A", "B", "C", "D")

# Four HRGs on a symmetric pyramid about body +Y (the spin axis of Earth-acquisition mode):
# each input axis is tilted 54.7356 deg (the "magic" angle, so that any three of them are
# well conditioned) from +Y, at azimuths 45, 135, 225, 315 deg in the X-Z plane.
_TILT = np.arccos(1.0 / np.sqrt(3.0))
_AZIMUTHS = np.radians([45.0, 135.0, 225.0, 315.0])
GYRO_AXES = np.column_stack([
    np.sin(_TILT) * np.cos(_AZIMUTHS),
    np.full(4, np.cos(_TILT)),
    np.sin(_TILT) * np.sin(_AZIMUTHS),
])  # (4, 3): row i is gyro i's input axis in body coordinates
ACCEL_AXES = GYRO_AXES.copy()  # the QA3000s share the gyro pyramid


def gyro_error_axes(axes: np.ndarray = GYRO_AXES) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors u, v normal to each input axis: misalignment du, dv tilts the axis along them."""
    ref = np.array([0.0, 1.0, 0.0])
    u = np.cross(ref, axes)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(axes, u)
    return u, v


# Nominal optical alignments: tracker frame T (boresight +Z_T) in body coordinates.
# AST1 looks along body +Z, AST2 along body +X; both are normal to the Sun line (-Y).
# The digital Sun sensor head (frame S, boresight +Z_S) on the sunshade: +Z_S along body -Y.
# As scipy Rotations (TRACKER_ALIGNMENTS, SUN_SENSOR_ALIGNMENT: built on first use, so that a
# process that needs only the matrices, the FSW, never imports scipy.spatial, ~0.5 s at start):
_TRACKER_EULER = {"ast1": None, "ast2": ("y", 90.0)}
_SUN_EULER = ("x", 90.0)
# ... and their matrices (tracker or head -> body), exactly Rotation.as_matrix() of them
# (tests/test_geometry.py): 2.22e-16 is what cos(90 deg) comes to through the quaternion.
_C90 = 2.220446049250313e-16
TRACKER_ALIGNMENT_MATRICES = {
    "ast1": np.eye(3),
    "ast2": np.array([[_C90, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, _C90]]),
}
SUN_SENSOR_MATRIX = np.array([[1.0, 0.0, 0.0], [0.0, _C90, -1.0], [0.0, 1.0, _C90]])    # R_BS


def _rotation(euler):
    from scipy.spatial.transform import Rotation
    return Rotation.identity() if euler is None else Rotation.from_euler(euler[0], euler[1], degrees=True)


def __getattr__(name: str):
    if name == "TRACKER_ALIGNMENTS":
        value = {tracker: _rotation(euler) for tracker, euler in _TRACKER_EULER.items()}
    elif name == "SUN_SENSOR_ALIGNMENT":
        value = _rotation(_SUN_EULER)        # R_BS
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value
