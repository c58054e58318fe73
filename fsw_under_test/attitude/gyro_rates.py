"""Body angle increments from the four skewed gyros: calibrated axes, least squares over the valid ones.

Gyro i senses (1 + sf_i) s_i + asf_i |s_i| + bias_i dt + noise, with s_i = a_i . (integral of the
body rate) over the interval and a_i its calibrated input axis. Inverting the scale factors per gyro
and solving a_i . phi = s_i by least squares over the gyros valid at both ends gives the body-frame
increment phi; fewer than 3 valid gyros give no increment (NaN row).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from icd.geometry import GYRO_AXES, gyro_error_axes

ARCSEC = np.pi / 648_000.0
MIN_GYROS = 3


@dataclass(frozen=True)
class GyroCalibration:
    """Flight parameters from the ground calibration (AAS 06-086, "Gyro Alignments")."""
    axes: np.ndarray = field(default_factory=lambda: GYRO_AXES.copy())   # (4, 3) input axes, body
    scale_factor: np.ndarray = field(default_factory=lambda: np.zeros(4))
    asym_scale_factor: np.ndarray = field(default_factory=lambda: np.zeros(4))
    solvers: dict = field(default_factory=dict, init=False, compare=False, repr=False)   # per gyro set

    @classmethod
    def from_flight_params(cls, misalignment_arcsec=None, scale_factor_ppm=None,
                           asym_scale_factor_ppm=None) -> "GyroCalibration":
        """Misalignment du, dv (arcsec, (4, 2) or flat 8) tilts each nominal axis along the
        icd.geometry.gyro_error_axes u, v; scale factors in ppm."""
        axes = GYRO_AXES.copy()
        if misalignment_arcsec is not None:
            u, v = gyro_error_axes(GYRO_AXES)
            duv = np.asarray(misalignment_arcsec, float).reshape(4, 2) * ARCSEC
            axes = axes + duv[:, :1] * u + duv[:, 1:] * v
            axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        sf = np.zeros(4) if scale_factor_ppm is None else np.asarray(scale_factor_ppm, float) * 1e-6
        asf = np.zeros(4) if asym_scale_factor_ppm is None else np.asarray(asym_scale_factor_ppm, float) * 1e-6
        return cls(axes, sf, asf)

    def axis_angles(self, d_angle: np.ndarray) -> np.ndarray:
        """Sensed increments (n, 4) -> true angles about the input axes (bias still in)."""
        d_angle = np.asarray(d_angle, float)
        if self.unscaled:
            return d_angle                       # what the division by 1 would give
        return d_angle / (1.0 + self.scale_factor + self.asym_scale_factor * np.sign(d_angle))

    @property
    def unscaled(self) -> bool:
        if "unscaled" not in self.solvers:
            self.solvers["unscaled"] = not (self.scale_factor.any() or self.asym_scale_factor.any())
        return self.solvers["unscaled"]


KEY_WEIGHTS = np.array([1, 2, 4, 8])


def _mask_key(mask: np.ndarray) -> int:
    return int(np.dot(mask.astype(int), KEY_WEIGHTS))


ALL_GYROS = 15


def solver(cal: GyroCalibration, mask: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
    """(pinv (3, k), noise shape (G^T G)^-1 (3, 3)) for the gyros in mask (>= 3), or its key."""
    key = mask if isinstance(mask, int) else _mask_key(mask)
    if key not in cal.solvers:
        g = cal.axes[[bool(key & b) for b in (1, 2, 4, 8)]]
        cal.solvers[key] = np.linalg.pinv(g), np.linalg.inv(g.T @ g)
    return cal.solvers[key]


def body_increments(d_angle: np.ndarray, valid: np.ndarray, cal: GyroCalibration) -> np.ndarray:
    """(n, 3) body-frame angle increments from gyro increments (n, 4) using the gyros valid (n, 4);
    NaN rows where fewer than 3 are valid."""
    d_angle, valid = np.atleast_2d(d_angle), np.atleast_2d(np.asarray(valid, bool))
    angles = cal.axis_angles(d_angle)
    if valid.all():                                       # the usual case: every gyro, all second
        return angles @ solver(cal, ALL_GYROS)[0].T
    keys = valid @ KEY_WEIGHTS                            # one integer per validity mask
    if len(keys) and np.all(keys == keys[0]):            # the usual case: one gyro set all second
        mask = valid[0]
        if mask.sum() < MIN_GYROS:
            return np.full((len(angles), 3), np.nan)
        return (angles if mask.all() else angles[:, mask]) @ solver(cal, mask)[0].T
    out = np.full((len(angles), 3), np.nan)
    for key in np.unique(keys):
        rows = keys == key
        mask = valid[np.argmax(rows)]
        if mask.sum() >= MIN_GYROS:
            out[rows] = angles[rows][:, mask] @ solver(cal, mask)[0].T
    return out


def noise_shape(mask: np.ndarray, cal: GyroCalibration) -> np.ndarray:
    """(G^T G)^-1: how equal, independent per-gyro noise maps into body axes for this gyro set
    (3/4 I for the full symmetric pyramid)."""
    return solver(cal, np.asarray(mask, bool))[1]


def noise_shape_floats(mask: np.ndarray | int, cal: GyroCalibration) -> tuple[float, ...]:
    """noise_shape of a gyro set (or its key) as the filter takes it: row-major 9 floats, cached."""
    key = ("shape", mask if isinstance(mask, int) else _mask_key(np.asarray(mask, bool)))
    if key not in cal.solvers:
        cal.solvers[key] = tuple(solver(cal, key[1])[1].ravel().tolist())
    return cal.solvers[key]
