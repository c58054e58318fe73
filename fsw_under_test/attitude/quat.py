"""Quaternion kernel of the attitude filter: q = (x, y, z, w), scalar last, Hamilton, q_BI
(icd/geometry.py), with scipy Rotation's own formulas (small-angle series, normalised products).

Scalar functions take and return tuples of floats: the filter composes a few rotations per tracker
measurement, where a Rotation object costs microseconds to build. The `*_rows` functions do the
same on (n, 4) / (n, 3) arrays for a second's batch (tracker decoding, tracker rates).
"""
from __future__ import annotations

import math

import numpy as np

Quat = tuple[float, float, float, float]
Vec = tuple[float, float, float]
IDENTITY: Quat = (0.0, 0.0, 0.0, 1.0)
SMALL_ANGLE = 1e-3          # below it the sin/angle ratios use their series (as scipy)


def mul(p: Quat, q: Quat) -> Quat:
    """p * q (q applied first), normalised."""
    px, py, pz, pw = p
    qx, qy, qz, qw = q
    x = pw * qx + qw * px + (py * qz - pz * qy)
    y = pw * qy + qw * py + (pz * qx - px * qz)
    z = pw * qz + qw * pz + (px * qy - py * qx)
    w = pw * qw - px * qx - py * qy - pz * qz
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return (x / n, y / n, z / n, w / n)


def relative(p: Quat, q: Quat) -> Quat:
    """conj(p) * q, normalised: q seen from p (mul(conj(p), q) in one step)."""
    px, py, pz, pw = -p[0], -p[1], -p[2], p[3]
    qx, qy, qz, qw = q
    x = pw * qx + qw * px + (py * qz - pz * qy)
    y = pw * qy + qw * py + (pz * qx - px * qz)
    z = pw * qz + qw * pz + (px * qy - py * qx)
    w = pw * qw - px * qx - py * qy - pz * qz
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return (x / n, y / n, z / n, w / n)


def from_rotvec(v: Vec) -> Quat:
    x, y, z = v
    angle = math.sqrt(x * x + y * y + z * z)
    if angle <= SMALL_ANGLE:
        a2 = angle * angle
        s = 0.5 - a2 / 48 + a2 * a2 / 3840
    else:
        s = math.sin(angle / 2) / angle
    return (x * s, y * s, z * s, math.cos(angle / 2))


def as_rotvec(q: Quat) -> Vec:
    x, y, z, w = q if q[3] >= 0 else (-q[0], -q[1], -q[2], -q[3])
    angle = 2 * math.atan2(math.sqrt(x * x + y * y + z * z), w)
    if angle <= SMALL_ANGLE:
        a2 = angle * angle
        s = 2 + a2 / 12 + 7 * a2 * a2 / 2880
    else:
        s = angle / math.sin(angle / 2.0)
    return (s * x, s * y, s * z)


def matrix(q: Quat) -> tuple[float, ...]:
    """Rotation matrix, row-major 9-tuple (R maps body to inertial for q_BI)."""
    x, y, z, w = q
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return (x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw),
            2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw),
            2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2)


# --- batches: (n, 4) quaternions, (n, 3) rotation vectors ------------------------------------

def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt((v * v).sum(axis=1))     # a short row sums left to right, as the scalar functions


def normalise_rows(q: np.ndarray) -> np.ndarray:
    return q / _norm(q)[:, None]


def mul_rows(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Row-wise p * q, normalised; either side may be a single (4,) quaternion."""
    p, q = np.broadcast_arrays(np.atleast_2d(p), np.atleast_2d(q))
    px, py, pz, pw = p.T
    qx, qy, qz, qw = q.T
    out = np.stack([pw * qx + qw * px + (py * qz - pz * qy), pw * qy + qw * py + (pz * qx - px * qz),
                    pw * qz + qw * pz + (px * qy - py * qx), pw * qw - px * qx - py * qy - pz * qz], axis=1)
    return normalise_rows(out)


def conj_rows(q: np.ndarray) -> np.ndarray:
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def as_rotvec_rows(q: np.ndarray) -> np.ndarray:
    q = np.where(q[:, 3:] < 0, -q, q)
    angle = 2 * np.arctan2(_norm(q[:, :3]), q[:, 3])
    a2 = angle * angle
    small = angle <= SMALL_ANGLE
    s = np.where(small, 2 + a2 / 12 + 7 * a2 * a2 / 2880, angle / (np.sin(angle / 2.0) + small))
    return s[:, None] * q[:, :3]
