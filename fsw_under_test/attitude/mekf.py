"""Multiplicative EKF: attitude q_BI (scalar last, fsw_under_test.attitude.quat) + body-frame gyro bias.

Error state x = [dtheta, db]: q_true = q_est * exp(dtheta) (body frame, icd/geometry.py convention)
and b_true = b_est + db. Gyro model (Farrenkopf): omega_meas = omega + b + eta_v, b_dot = eta_u,
with per-gyro ARW sigma_v (rad/sqrt(s)) and bias random walk sigma_u (rad/s/sqrt(s)); through the
least-squares gyro solution both map to body axes with shape M = (G^T G)^-1. Over an interval dt
the discrete process noise is
    Q11 = (sigma_v^2 dt + sigma_u^2 dt^3 / 3) M,  Q12 = -sigma_u^2 dt^2 / 2 M,  Q22 = sigma_u^2 dt M,
i.e. ARW -> attitude noise, bias RW -> bias noise (and its integral into attitude). Measurement:
z = rotvec(q_est^-1 * q_meas) = dtheta + v, H = [I 0], Joseph-form update. The 6x6 algebra is
numpy; the attitude and 3-vectors are plain floats (a handful of operations per step).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from fsw_under_test.attitude import quat
from fsw_under_test.attitude.increments import Increments

DEG_H = np.pi / 180.0 / 3600.0   # deg/h -> rad/s
EYE6 = np.eye(6)
_PHI = np.eye(6)          # scratch for Phi: each step rewrites its upper rows, the lower stay [0, I]
GAIN_TO_KH = np.vstack([np.eye(3, 6), np.zeros(6)])   # [K, x] (6 x 4) -> K H = [K, 0] (6 x 6)


@lru_cache(maxsize=64)
def _noise_basis(shape_bytes: bytes) -> np.ndarray:
    """(3, 36): the Q11, Q12 and Q22 patterns of a noise shape, so Q is one product per step."""
    m = np.frombuffer(shape_bytes).reshape(3, 3)
    basis = np.zeros((3, 6, 6))
    basis[0, :3, :3] = m
    basis[1, :3, 3:] = basis[1, 3:, :3] = m
    basis[2, 3:, 3:] = m
    return basis.reshape(3, 36)


_last_basis: list = [None, None]      # (shape array, its basis): the per-second shape is one object


def noise_basis(shape: np.ndarray) -> np.ndarray:
    if _last_basis[0] is not shape:
        _last_basis[:] = shape, _noise_basis(np.ascontiguousarray(shape, float).tobytes())
    return _last_basis[1]


@dataclass(frozen=True)
class GyroNoise:
    arw: float          # sigma_v, rad/sqrt(s), per gyro
    brw: float          # sigma_u, rad/s/sqrt(s), per gyro
    factor: float = 1.0  # multiplies Q (Build 4.7's formulation error: 10)

    @classmethod
    def from_flight_units(cls, arw_deg_rt_h: float, brw_deg_h_rt_h: float, factor: float = 1.0) -> "GyroNoise":
        return cls(np.radians(arw_deg_rt_h) / 60.0, brw_deg_h_rt_h * DEG_H / 60.0, factor)

    def discrete(self, dt: float, shape: np.ndarray) -> np.ndarray:
        sv2, su2 = self.arw ** 2, self.brw ** 2
        q = np.dot((sv2 * dt + su2 * dt ** 3 / 3.0, -0.5 * su2 * dt ** 2, su2 * dt), noise_basis(shape)).reshape(6, 6)
        return q if self.factor == 1.0 else self.factor * q


class Innovation(NamedTuple):
    nu: quat.Vec                  # residual rotation vector, body, rad
    chi2: float                   # nu^T S^-1 nu, S = H P H^T + R its covariance
    s_inv_and_y: list             # [S^-1, S^-1 nu] (3 x 4), row-major: P H^T times it is [K, x = K nu]


def inverse3(m: list[float]) -> tuple[tuple[float, ...], ...]:
    """Inverse of a 3x3 matrix (row-major 9 floats) by its adjugate."""
    a, b, c, d, e, f, g, h, i = m
    co = (e * i - f * h, f * g - d * i, d * h - e * g)          # cofactors of the first row
    det = a * co[0] + b * co[1] + c * co[2]
    return ((co[0] / det, (c * h - b * i) / det, (b * f - c * e) / det),
            (co[1] / det, (a * i - c * g) / det, (c * d - a * f) / det),
            (co[2] / det, (b * g - a * h) / det, (a * e - b * d) / det))


def _symmetrised(p: np.ndarray) -> np.ndarray:
    """(p + p^T) / 2 (as 0.5 * (p + p.T), with one temporary fewer)."""
    s = p + p.T
    s *= 0.5
    return s


@dataclass
class Mekf:
    q: quat.Quat         # unit q_BI
    bias: quat.Vec       # rad/s, body axes
    P: np.ndarray        # (6, 6)
    met: float           # epoch of the state
    noise: GyroNoise

    def copy(self) -> "Mekf":
        return Mekf(self.q, self.bias, self.P.copy(), self.met, self.noise)

    def propagate(self, inc: Increments, shape: np.ndarray) -> None:
        """Advance by a run of measured body increments (their sums); shape = body noise shape."""
        dt = inc.t
        if dt <= 0.0:
            return
        phi = inc.rotvec(self.bias)
        dq = quat.from_rotvec(phi)
        self.q = quat.mul(self.q, dq)
        r = quat.matrix(dq)                  # Phi = [[R^T, -dt (I - [phi x] / 2)], [0, I]]
        hx, hy, hz = 0.5 * phi[0], 0.5 * phi[1], 0.5 * phi[2]
        phi_mat = _PHI
        phi_mat.flat[:18] = (r[0], r[3], r[6], -dt, -dt * hz, -dt * -hy,
                             r[1], r[4], r[7], -dt * -hz, -dt, -dt * hx,
                             r[2], r[5], r[8], -dt * hy, -dt * -hx, -dt)
        p = np.dot(np.dot(phi_mat, self.P), phi_mat.T)
        p += self.noise.discrete(dt, shape)
        self.P = _symmetrised(p)
        self.met += dt

    def innovation(self, q_meas: quat.Quat, r: tuple[float, ...]) -> Innovation:
        """Residual of a measurement q_meas with covariance r (row-major 9 floats)."""
        nu = quat.as_rotvec(quat.relative(self.q, q_meas))
        p = self.P.tolist()
        s_inv = inverse3([p[0][0] + r[0], p[0][1] + r[1], p[0][2] + r[2], p[1][0] + r[3], p[1][1] + r[4],
                          p[1][2] + r[5], p[2][0] + r[6], p[2][1] + r[7], p[2][2] + r[8]])
        y = [row[0] * nu[0] + row[1] * nu[1] + row[2] * nu[2] for row in s_inv]
        return Innovation(nu, nu[0] * y[0] + nu[1] * y[1] + nu[2] * y[2],
                          [*s_inv[0], y[0], *s_inv[1], y[1], *s_inv[2], y[2]])

    def update(self, inn: Innovation, r4: np.ndarray) -> None:
        """Apply an innovation; r4: the measurement covariance in the top-left of a 4 x 4 zero
        matrix (so K R K^T is one product of the gain [K, x])."""
        gain = np.dot(self.P[:, :3], np.array(inn.s_inv_and_y).reshape(3, 4))
        x = [row[3] for row in gain.tolist()]
        self.q = quat.mul(self.q, quat.from_rotvec((x[0], x[1], x[2])))
        self.bias = (self.bias[0] + x[3], self.bias[1] + x[4], self.bias[2] + x[5])
        ikh = EYE6 - np.dot(gain, GAIN_TO_KH)                  # I - K H
        p = np.dot(np.dot(ikh, self.P), ikh.T)
        p += np.dot(np.dot(gain, r4), gain.T)
        self.P = _symmetrised(p)
