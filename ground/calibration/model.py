"""The calibration's parameters and the gyro measurement model they enter.

Gyro i reads, over an interval in which its input axis a_i sees the body rotation phi,
    m_i = (1 + sf_i) a_i.phi + asf_i |a_i.phi| + b_i dt      (devices/gyro_model.py's model)
with a_i the nominal axis tilted by du_i along u_i and dv_i along v_i (icd.geometry). Inverting
it per gyro, c_i = (m_i - b_i dt) / (1 + sf_i + asf_i sign m_i) = a_i.phi, and in least squares
over the four gyros phi = A^+ c; the fourth gyro's redundancy is the parity n.c (n.A = 0), which
is zero whatever the motion when the parameters are right.

Over a block of samples the model needs only per-gyro sums of the increments and of the time
steps, split by the increment's sign (S+, S-, T+, T-): c is linear in them. Parameter vector, in
the filter's units (rad, 1, rad/s, s):
    du A-D, dv A-D, sf A-D, asf A-D, bias A-D, AST2 misalignment x y z (AST2 axes), tracker offset.
AST1 is the fiducial frame (as in the paper's calibration filter): its alignment is not estimated,
so the common rotation of all sensors, which no maneuver can observe, is fixed by definition.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from icd.geometry import GYRO_AXES, GYRO_NAMES, gyro_error_axes

ARCSEC = np.pi / (180.0 * 3600.0)
DEG_H = np.pi / 180.0 / 3600.0
DU, DV, SF, ASF, BIAS = (slice(4 * k, 4 * k + 4) for k in range(5))
AST2 = slice(20, 23)
OFFSET = 23
N_PARAMS = 24


@dataclass(frozen=True)
class ParamInfo:
    name: str
    unit: str
    scale: float        # filter unit per display unit


def param_info() -> list[ParamInfo]:
    out = [ParamInfo(f"{kind}_{g}", unit, scale) for kind, unit, scale in
           (("du", "arcsec", ARCSEC), ("dv", "arcsec", ARCSEC), ("sf", "ppm", 1e-6), ("asf", "ppm", 1e-6),
            ("bias", "deg/h", DEG_H)) for g in GYRO_NAMES]
    out += [ParamInfo(f"ast2_{a}", "arcsec", ARCSEC) for a in "xyz"]
    return out + [ParamInfo("tracker_offset", "s", 1.0)]


# Prior 1-sigma, display units: wide against the paper's magnitudes (Tables 6-9: hundreds of arcsec,
# hundreds of ppm, 0.5 deg/h, ~1,500 arcsec, 0.1 s), so that the data decide.
PRIOR_SIGMA = np.array([2000.0] * 8 + [2000.0] * 4 + [200.0] * 4 + [2.0] * 4 + [5000.0] * 3 + [0.3])
U_AXES, V_AXES = gyro_error_axes(GYRO_AXES)


def gyro_axes(p: np.ndarray) -> np.ndarray:
    """(4, 3) input axes tilted by du, dv (as devices.gyro_model.misaligned_axes)."""
    tilted = GYRO_AXES + p[DU, None] * U_AXES + p[DV, None] * V_AXES
    return tilted / np.linalg.norm(tilted, axis=1, keepdims=True)


@dataclass
class Geometry:
    """A^+ and the parity vector at one set of axes, with their derivatives in du, dv."""
    axes: np.ndarray          # (4, 3)
    pinv: np.ndarray          # (3, 4)
    parity: np.ndarray        # (4,) unit, parity . axes = 0
    d_axes: np.ndarray        # (8, 3): d a_i / d du_i (rows 0-3), d a_i / d dv_i (rows 4-7)


def geometry(p: np.ndarray) -> Geometry:
    axes = gyro_axes(p)
    pinv = np.linalg.pinv(axes)
    parity = np.linalg.svd(axes.T)[2][-1]
    norm = np.linalg.norm(GYRO_AXES + p[DU, None] * U_AXES + p[DV, None] * V_AXES, axis=1, keepdims=True)
    d_axes = np.vstack([(e - axes * np.sum(axes * e, axis=1, keepdims=True)) / norm for e in (U_AXES, V_AXES)])
    return Geometry(axes, pinv, parity, d_axes)


def increment_many(p: np.ndarray, geo: Geometry, sums: np.ndarray):
    """Many blocks at once, sums (E, 4, 4) = S+, S-, T+, T- per gyro: the body rotation phi (E, 3)
    and d phi / d p (E, 3, N_PARAMS), the parity n.c (E,) and its derivative (E, N_PARAMS)."""
    s_pos, s_neg, t_pos, t_neg = (sums[:, k] for k in range(4))          # (E, 4) each
    up, down = 1.0 + p[SF] + p[ASF], 1.0 + p[SF] - p[ASF]
    x_pos, x_neg = (s_pos - p[BIAS] * t_pos) / up, (s_neg - p[BIAS] * t_neg) / down
    c = x_pos + x_neg
    dc = ((SF, -x_pos / up - x_neg / down), (ASF, -x_pos / up + x_neg / down), (BIAS, -t_pos / up - t_neg / down))
    phi = c @ geo.pinv.T
    d_phi, d_par = np.zeros((len(c), 3, N_PARAMS)), np.zeros((len(c), N_PARAMS))
    for block, d in dc:
        d_phi[:, :, block] = geo.pinv[None] * d[:, None, :]
        d_par[:, block] = geo.parity * d
    # d(A^+) = -A^+ dA A^+ for the 4x3 A of full column rank, plus a term along the parity that
    # A^+ c removes (c lies in A's range up to noise); the parity's own change: d n.c = -n dA phi
    for k, block in enumerate((DU, DV)):
        proj = phi @ geo.d_axes[4 * k:4 * k + 4].T                      # (E, 4): da_i . phi
        d_phi[:, :, block] = -geo.pinv[None] * proj[:, None, :]
        d_par[:, block] = -geo.parity * proj
    return phi, d_phi, c @ geo.parity, d_par
