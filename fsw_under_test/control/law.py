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
    return tuple(r[0] * v[0] + r[1] * v[1] + r[2] * v[2] for r in m)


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
        h = [self.j * (om + g[0] * rate[0] + g[1] * rate[1] + g[2] * rate[2]) for om, g in zip(speeds, sc.WHEEL_AXES)]
        total = tuple(sum(hi * g[k] for hi, g in zip(h, sc.WHEEL_AXES)) for k in range(3))
        return h, total

    def torque_demand(self, phi: Vec, rate: Vec, rate_cmd: Vec, wn: float, h_total: Vec) -> Vec:
        kp, kd = wn * wn, 2.0 * self.p.damping * wn
        accel = tuple(kp * a + kd * (c - w) for a, c, w in zip(phi, rate_cmd, rate))
        iw = mat_vec(self.inertia, rate)
        gyro = cross(rate, tuple(a + b for a, b in zip(iw, h_total)))
        return tuple(a + b for a, b in zip(mat_vec(self.inertia, accel), gyro))

    def wheel_torques(self, tau: Vec, h: list[float]) -> tuple[float, ...]:
        null = sc.WHEEL_NULL
        excess = sum(n * hi for n, hi in zip(null, h)) - 2.0 * self.j * self.p.null_speed_rad_s
        u = [-(r[0] * tau[0] + r[1] * tau[1] + r[2] * tau[2]) - self.p.null_gain_per_s * excess * n
             for r, n in zip(G_PINV, null)]
        limit = self.p.max_torque_nm
        return tuple(min(max(x, -limit), limit) for x in u)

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
