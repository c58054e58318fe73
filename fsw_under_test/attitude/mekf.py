"""Multiplicative EKF: attitude q_BI (scipy convention, scalar last) + body-frame gyro bias.

Error state x = [dtheta, db]: q_true = q_est * exp(dtheta) (body frame, icd/geometry.py convention)
and b_true = b_est + db. Gyro model (Farrenkopf): omega_meas = omega + b + eta_v, b_dot = eta_u,
with per-gyro ARW sigma_v (rad/sqrt(s)) and bias random walk sigma_u (rad/s/sqrt(s)); through the
least-squares gyro solution both map to body axes with shape M = (G^T G)^-1. Over an interval dt
the discrete process noise is
    Q11 = (sigma_v^2 dt + sigma_u^2 dt^3 / 3) M,  Q12 = -sigma_u^2 dt^2 / 2 M,  Q22 = sigma_u^2 dt M,
i.e. ARW -> attitude noise, bias RW -> bias noise (and its integral into attitude). Measurement:
z = rotvec(q_est^-1 * q_meas) = dtheta + v, H = [I 0], Joseph-form update.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

DEG_H = np.pi / 180.0 / 3600.0   # deg/h -> rad/s
H = np.hstack([np.eye(3), np.zeros((3, 3))])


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
        q = np.empty((6, 6))
        q[:3, :3] = (sv2 * dt + su2 * dt ** 3 / 3.0) * shape
        q[:3, 3:] = q[3:, :3] = -0.5 * su2 * dt ** 2 * shape
        q[3:, 3:] = su2 * dt * shape
        return self.factor * q


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def compose_increments(inc: np.ndarray) -> np.ndarray:
    """Rotation vector of exp(inc_0) * exp(inc_1) * ... to second order (BCH with the coning term
    1/2 sum_j (sum_{i<j} inc_i) x inc_j); exact for a fixed rate axis."""
    inc = np.atleast_2d(inc)
    before = np.cumsum(inc, axis=0) - inc
    return inc.sum(axis=0) + 0.5 * np.cross(before, inc).sum(axis=0)


@dataclass
class Mekf:
    q: Rotation
    bias: np.ndarray     # (3,) rad/s, body axes
    P: np.ndarray        # (6, 6)
    met: float           # epoch of the state
    noise: GyroNoise

    def propagate(self, increments: np.ndarray, dts: np.ndarray, shape: np.ndarray) -> None:
        """Advance by measured body increments (n, 3) over dts (n,); shape = body noise shape."""
        dt = float(np.sum(dts))
        if dt <= 0.0:
            return
        phi = compose_increments(np.asarray(increments) - np.outer(dts, self.bias))
        self.q = self.q * Rotation.from_rotvec(phi)
        phi_mat = np.eye(6)
        phi_mat[:3, :3] = Rotation.from_rotvec(phi).as_matrix().T
        phi_mat[:3, 3:] = -dt * (np.eye(3) - 0.5 * skew(phi))
        self.P = phi_mat @ self.P @ phi_mat.T + self.noise.discrete(dt, shape)
        self.P = 0.5 * (self.P + self.P.T)
        self.met += dt

    def innovation(self, q_meas: Rotation, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(nu, S): residual rotation vector (body) and its covariance H P H^T + R."""
        nu = (self.q.inv() * q_meas).as_rotvec()
        return nu, self.P[:3, :3] + r

    def update(self, nu: np.ndarray, s: np.ndarray, r: np.ndarray) -> None:
        k = np.linalg.solve(s, self.P[:, :3].T).T            # P H^T S^-1 (S symmetric)
        x = k @ nu
        self.q = self.q * Rotation.from_rotvec(x[:3])
        self.bias = self.bias + x[3:]
        ikh = np.eye(6) - k @ H
        self.P = ikh @ self.P @ ikh.T + k @ r @ k.T
        self.P = 0.5 * (self.P + self.P.T)


def chi_square(nu: np.ndarray, s: np.ndarray) -> float:
    return float(nu @ np.linalg.solve(s, nu))
