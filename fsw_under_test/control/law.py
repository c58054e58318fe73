"""The attitude control law, identical in every build: PD on the attitude error with gyroscopic
feed-forward, torques distributed over the four wheels, wheel momentum kept in the null space.

Body torque demand (Wie's quaternion/rate feedback in its small-angle form):
    tau = I (wn^2 phi + 2 zeta wn (w_cmd - w)) + w x (I w + h_wheels)
EA mode: phi = d x s turns the Sun axis d (-Y) onto the measured Sun direction s, w_cmd is the spin
about the Sun axis (a pure rate loop about it: EA holds no spin phase). Inertial hold: phi is the
rotation from the propagated attitude estimate to the held one, w_cmd = 0.
Wheels: motor torques u with body torque -sum(g_i u_i), u = -G+ tau (minimum norm), plus
-k (n.h - h_bias) n along the null vector n (sum n_i g_i = 0: no body torque), clipped to the limit.
"""
from __future__ import annotations

from fsw_under_test.control import params as sc
from fsw_under_test.control.params import ControlParams

Vec = tuple[float, float, float]


def cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def mat_vec(m, v: Vec) -> Vec:
    (a, b, c), (x, y, z) = m, v
    return (a[0] * x + a[1] * y + a[2] * z, b[0] * x + b[1] * y + b[2] * z, c[0] * x + c[1] * y + c[2] * z)


def _pseudo_inverse_rows() -> tuple:
    """G+ (4x3) for G = [g_1 .. g_4] (3x4): G^T (G G^T)^-1, written out once at import."""
    import numpy as np
    g = np.array(sc.WHEEL_AXES).T
    return tuple(tuple(r) for r in np.linalg.pinv(g).tolist())


G_PINV = _pseudo_inverse_rows()


class ControlLaw:
    def __init__(self, p: ControlParams) -> None:
        self.p = p
        self.inertia = sc.INERTIA_KG_M2
        self.j = sc.WHEEL_SPIN_INERTIA

    def wheel_momentum(self, speeds: tuple, rate: Vec) -> tuple[list[float], Vec]:
        """Each wheel's absolute spin momentum and their sum in body axes (speeds are relative)."""
        j, (wx, wy, wz) = self.j, rate
        h = [j * (om + g[0] * wx + g[1] * wy + g[2] * wz) for om, g in zip(speeds, sc.WHEEL_AXES)]
        (g0, g1, g2, g3), (h0, h1, h2, h3) = sc.WHEEL_AXES, h
        return h, (h0 * g0[0] + h1 * g1[0] + h2 * g2[0] + h3 * g3[0], h0 * g0[1] + h1 * g1[1] + h2 * g2[1] + h3 * g3[1],
                   h0 * g0[2] + h1 * g1[2] + h2 * g2[2] + h3 * g3[2])

    def torque_demand(self, phi: Vec, rate: Vec, rate_cmd: Vec, wn: float, h_total: Vec) -> Vec:
        kp, kd = wn * wn, 2.0 * self.p.damping * wn
        accel = (kp * phi[0] + kd * (rate_cmd[0] - rate[0]), kp * phi[1] + kd * (rate_cmd[1] - rate[1]),
                 kp * phi[2] + kd * (rate_cmd[2] - rate[2]))
        iw = mat_vec(self.inertia, rate)
        gx, gy, gz = cross(rate, (iw[0] + h_total[0], iw[1] + h_total[1], iw[2] + h_total[2]))
        ax, ay, az = mat_vec(self.inertia, accel)
        return (ax + gx, ay + gy, az + gz)

    def wheel_torques(self, tau: Vec, h: list[float]) -> tuple[float, ...]:
        null, (tx, ty, tz) = sc.WHEEL_NULL, tau
        excess = null[0] * h[0] + null[1] * h[1] + null[2] * h[2] + null[3] * h[3] - 2.0 * self.j * self.p.null_speed_rad_s
        k, limit = self.p.null_gain_per_s * excess, self.p.max_torque_nm
        return tuple(min(max(-(r[0] * tx + r[1] * ty + r[2] * tz) - k * n, -limit), limit) for r, n in zip(G_PINV, null))

    def ea(self, sun: Vec | None, rate: Vec, speeds: tuple) -> tuple[float, ...]:
        """EA mode: Sun axis on the measured Sun (rate damping only while the Sun is not seen)."""
        d = sc.SUN_AXIS
        phi = cross(d, sun) if sun is not None else (0.0, 0.0, 0.0)
        spin = self.p.ea_spin_rad_s
        rate_cmd = (-d[0] * spin, -d[1] * spin, -d[2] * spin)
        h, total = self.wheel_momentum(speeds, rate)
        return self.wheel_torques(self.torque_demand(phi, rate, rate_cmd, self.p.ea_bandwidth_rad_s, total), h)

    def hold(self, phi: Vec, rate: Vec, speeds: tuple) -> tuple[float, ...]:
        """Inertial hold: phi the body rotation from the estimate to the held attitude."""
        h, total = self.wheel_momentum(speeds, rate)
        return self.wheel_torques(self.torque_demand(phi, rate, (0.0, 0.0, 0.0), self.p.hold_bandwidth_rad_s, total), h)
