"""Multiplicative EKF: attitude q_BI (scalar last, fsw_under_test.attitude.quat) + body-frame gyro bias.

Error state x = [dtheta, db]: q_true = q_est * exp(dtheta) (body frame, icd/geometry.py convention)
and b_true = b_est + db. Gyro model (Farrenkopf): omega_meas = omega + b + eta_v, b_dot = eta_u,
with per-gyro ARW sigma_v (rad/sqrt(s)) and bias random walk sigma_u (rad/s/sqrt(s)); through the
least-squares gyro solution both map to body axes with shape M = (G^T G)^-1. Over an interval dt
the discrete process noise is
    Q11 = (sigma_v^2 dt + sigma_u^2 dt^3 / 3) M,  Q12 = -sigma_u^2 dt^2 / 2 M,  Q22 = sigma_u^2 dt M,
i.e. ARW -> attitude noise, bias RW -> bias noise (and its integral into attitude). Measurement:
z = rotvec(q_est^-1 * q_meas) = dtheta + v, H = [I 0], Joseph-form update. Everything is plain
floats: P as its 3 x 3 blocks (mat3), the products written block by block, skipping the zero
blocks of Phi and of I - K H (a numpy call on a 6 x 6 array costs as much as ~50 flops).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from fsw_under_test.attitude import mat3, quat
from fsw_under_test.attitude.increments import Increments
from fsw_under_test.attitude.mat3 import (Mat, add, add_mul_t, add_scaled, mul, mul_add, mul_add_t, scaled, sub,
                                          sub_mul, sym_add_mul_t, sym_mul_t, t_mul)

DEG_H = math.pi / 180.0 / 3600.0   # deg/h -> rad/s


@dataclass(frozen=True)
class GyroNoise:
    arw: float          # sigma_v, rad/sqrt(s), per gyro
    brw: float          # sigma_u, rad/s/sqrt(s), per gyro
    factor: float = 1.0  # multiplies Q (Build 4.7's formulation error: 10)

    @classmethod
    def from_flight_units(cls, arw_deg_rt_h: float, brw_deg_h_rt_h: float, factor: float = 1.0) -> "GyroNoise":
        # Python floats: a numpy scalar would make every product of the filter a numpy operation
        return cls(math.radians(arw_deg_rt_h) / 60.0, float(brw_deg_h_rt_h) * DEG_H / 60.0, float(factor))

    def coefficients(self, dt: float) -> tuple[float, float, float]:
        """Q11, Q12, Q22 over dt per unit noise shape."""
        sv2, su2, f = self.arw ** 2, self.brw ** 2, self.factor
        c = (sv2 * dt + su2 * dt ** 3 / 3.0, -0.5 * su2 * dt ** 2, su2 * dt)
        return c if f == 1.0 else (f * c[0], f * c[1], f * c[2])


class Blocks(NamedTuple):
    """P = [[a, b], [b^T, d]]: attitude, attitude-bias and bias blocks."""
    a: Mat
    b: Mat
    d: Mat

    @classmethod
    def of(cls, p) -> "Blocks":
        p = np.asarray(p, float)
        return cls(*(tuple(p[rows, cols].ravel().tolist()) for rows, cols in
                     ((slice(0, 3), slice(0, 3)), (slice(0, 3), slice(3, 6)), (slice(3, 6), slice(3, 6)))))

    def matrix(self) -> np.ndarray:
        a, b, d = (np.reshape(m, (3, 3)) for m in self)
        return np.block([[a, b], [b.T, d]])

    def diagonal(self) -> tuple[float, ...]:
        a, d = self.a, self.d
        return (a[0], a[4], a[8], d[0], d[4], d[8])


class Innovation(NamedTuple):
    nu: quat.Vec        # residual rotation vector, body, rad
    chi2: float         # nu^T S^-1 nu, S = H P H^T + R its covariance
    s: Mat              # S
    s_inv: Mat
    y: quat.Vec         # S^-1 nu
    r: Mat              # R


class Mekf:
    def __init__(self, q: quat.Quat, bias: quat.Vec, p, met: float, noise: GyroNoise) -> None:
        self.q = q              # unit q_BI
        self.bias = bias        # rad/s, body axes
        self.cov = Blocks.of(p)  # P (6, 6) as blocks
        self.met = met          # epoch of the state
        self.noise = noise

    @property
    def P(self) -> np.ndarray:
        """P as a (read-only) 6 x 6 array; assign a new one to change it."""
        p = self.cov.matrix()
        p.flags.writeable = False
        return p

    @P.setter
    def P(self, p) -> None:
        self.cov = Blocks.of(p)

    def copy(self) -> "Mekf":
        other = Mekf.__new__(Mekf)
        other.__dict__.update(self.__dict__)     # the state is immutable tuples
        return other

    def propagate(self, inc: Increments, shape: Mat) -> None:
        """Advance by a run of measured body increments (their sums); shape = body noise shape."""
        dt = inc.t
        if dt <= 0.0:
            return
        phi = inc.rotvec(self.bias)
        dq = quat.from_rotvec(phi)
        self.q = quat.mul(self.q, dq)
        f = mat3.transposed(quat.matrix(dq))          # Phi = [[F, G], [0, I]], F = R^T,
        hx, hy, hz = 0.5 * phi[0], 0.5 * phi[1], 0.5 * phi[2]      # G = -dt (I - [phi x] / 2)
        g = (-dt, -dt * hz, -dt * -hy, -dt * -hz, -dt, -dt * hx, -dt * hy, -dt * -hx, -dt)
        a, b, d = self.cov
        c11, c12, c22 = self.noise.coefficients(dt)
        m = mul_add(f, b, g, d)                       # Phi P Phi^T + Q, block by block
        n = mul_add_t(f, a, g, b)
        self.cov = Blocks(sym_mul_t(n, f, m, g, scaled(c11, shape)), add_scaled(m, c12, shape),
                          add_scaled(d, c22, shape))
        self.met += dt

    def innovation(self, q_meas: quat.Quat, r: Mat) -> Innovation:
        """Residual of a measurement q_meas with covariance r (row-major 9 floats)."""
        nu = quat.as_rotvec(quat.relative(self.q, q_meas))
        s = add(self.cov.a, r)
        s_inv = mat3.inverse(s)
        y = mat3.apply(s_inv, nu)
        return Innovation(nu, nu[0] * y[0] + nu[1] * y[1] + nu[2] * y[2], s, s_inv, y, r)

    def update(self, inn: Innovation) -> None:
        """Apply an innovation: K = P H^T S^-1 = [k1; k2], Joseph form (I - K H) P (I - K H)^T + K R K^T
        with I - K H = [[e, 0], [-k2, I]], e = I - k1."""
        a, b, d = self.cov
        x1, x2 = mat3.apply(a, inn.y), mat3.apply_t(b, inn.y)          # K nu = P H^T (S^-1 nu)
        self.q = quat.mul(self.q, quat.from_rotvec(x1))
        self.bias = (self.bias[0] + x2[0], self.bias[1] + x2[1], self.bias[2] + x2[2])
        k1, k2 = mul(a, inn.s_inv), t_mul(b, inn.s_inv)
        e = sub(mat3.EYE, k1)
        ea, eb = mul(e, a), mul(e, b)                                   # (I - K H) P = [[ea, eb], [u, v]]
        u, v = sub_mul(mat3.transposed(b), k2, a), sub_mul(d, k2, b)
        k1r, k2r = mul(k1, inn.r), mul(k2, inn.r)
        # [[ea e^T + k1r k1^T, eb + (k1r - ea) k2^T], [., v + (k2r - u) k2^T]]
        self.cov = Blocks(sym_mul_t(ea, e, k1r, k1, mat3.ZERO), add_mul_t(eb, sub(k1r, ea), k2),
                          sym_add_mul_t(v, sub(k2r, u), k2))
