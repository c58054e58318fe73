"""Equations of motion of the spacecraft with reaction wheels, and the RK4 step that integrates them.

State y (a flat tuple of floats, n wheels), offsets below:
  q (4)   q_BI scalar last, v_I = R(q) v_B; q' = q (x) (w, 0) / 2     (icd/geometry.py convention)
  w (3)   body rate, rad/s
  th (3)  integral of w in body axes (what a strapdown gyro integrates)
  v (3)   inertial velocity change of the CoM from thrust, m/s
  h (n)   wheel spin momentum, absolute: J (W + g.w), W the wheel's speed relative to the body
  phi (n) wheel angle relative to the body (the tachometer's truth), phi' = W
Dynamics (Markley & Crassidis 2014, sec. 3.3.5.3; Basilisk reactionWheelStateEffector, balanced
wheels), with I' = I - sum J g g^T and f the bearing friction (dynamics.params.WheelParams):
  h_i' = u_i + f_i(W_i)
  I' w' = -w x (I' w + sum g_i h_i) - sum g_i h_i' + T_ext          v' = R(q) a_B (thrust)
The rotational energy w.I'w/2 + sum h^2/2J changes only by sum (u_i + f_i) W_i, the inertial
momentum R(q)(I'w + sum g h) only by T_ext.

Speed: a numpy call costs more than these ~150 flops, and a Python function call per stage or a
tuple per stage costs as much as the arithmetic. So the step is generated (as dataclasses
generates __init__) for the wheel count, every stage inline, the parameters as exact float
literals: one call per step, about a third of the cost of a plain loop over the wheels.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dynamics.params import DynamicsParams

Q, W, TH, V, H = 0, 4, 7, 10, 13       # offsets; phi at H + n
Stepper = Callable[[tuple, float, tuple, tuple], tuple]   # (y, dt, u, ext) -> y after dt
STAGES = (("1", None, None), ("2", "1", "half"), ("3", "2", "half"), ("4", "3", "dt"))


def body_inertia_without_spin(p: DynamicsParams) -> np.ndarray:
    """I' = I - sum J g g^T: the body with each wheel's spin inertia taken out."""
    inertia = np.array(p.body.inertia_kg_m2, float)
    for wh in p.wheels:
        g = np.array(wh.axis, float)
        inertia -= wh.spin_inertia_kg_m2 * np.outer(g, g)
    return inertia


def _dot(coeffs, names) -> str:
    """'c0 * n0 + c1 * n1 ...' without the terms whose coefficient is exactly zero."""
    terms = [f"{float(c)!r} * {n}" for c, n in zip(coeffs, names) if float(c) != 0.0]
    return " + ".join(terms) or "0.0"


def _stage(p: DynamicsParams, j: str, thrust: bool) -> list[str]:
    """Source lines of y' at stage j (inputs x_j .. w*_j, h*_j; outputs d*_j)."""
    i = body_inertia_without_spin(p)
    a = np.linalg.inv(i)
    g = np.array([wh.axis for wh in p.wheels], float).reshape(-1, 3)
    w, hs, dhs = [f"wx_{j}", f"wy_{j}", f"wz_{j}"], [f"h{k}_{j}" for k in range(len(g))], [f"dh{k}_{j}" for k in range(len(g))]
    src = []
    for k, wh in enumerate(p.wheels):
        slope = wh.coulomb_nm / wh.coulomb_band_rad_s + wh.viscous_nm_s
        om, un = f"om{k}_{j}", f"dh{k}_{j}"
        src += [f"{om} = h{k}_{j} * {1.0 / wh.spin_inertia_kg_m2!r} - ({_dot(g[k], w)})",
                f"if {om} > {wh.coulomb_band_rad_s!r}: {un} = u{k} - {wh.coulomb_nm!r} - {wh.viscous_nm_s!r} * {om}",
                f"elif {om} < -{wh.coulomb_band_rad_s!r}: {un} = u{k} + {wh.coulomb_nm!r} - {wh.viscous_nm_s!r} * {om}",
                f"else: {un} = u{k} - {slope!r} * {om}"]
    hx, hy, hz = (f"{_dot(i[r], w)} + {_dot(g[:, r], hs)}" for r in range(3))      # I'w + sum g h
    tx, ty, tz = (_dot(g[:, r], dhs) for r in range(3))                           # sum g h'
    m = ("mx", "my", "mz")
    src += [f"Hx, Hy, Hz = {hx}, {hy}, {hz}",
            f"mx = tx0 - ({tx}) - (wy_{j} * Hz - wz_{j} * Hy)",
            f"my = ty0 - ({ty}) - (wz_{j} * Hx - wx_{j} * Hz)",
            f"mz = tz0 - ({tz}) - (wx_{j} * Hy - wy_{j} * Hx)",
            f"dwx_{j}, dwy_{j}, dwz_{j} = {_dot(a[0], m)}, {_dot(a[1], m)}, {_dot(a[2], m)}",
            f"qx, qy, qz, qs = x_{j}, y_{j}, z_{j}, s_{j}",
            f"dx_{j}, dy_{j}, dz_{j}, ds_{j} = 0.5 * (qs * wx_{j} + qy * wz_{j} - qz * wy_{j}), "
            f"0.5 * (qs * wy_{j} + qz * wx_{j} - qx * wz_{j}), 0.5 * (qs * wz_{j} + qx * wy_{j} - qy * wx_{j}), "
            f"-0.5 * (qx * wx_{j} + qy * wy_{j} + qz * wz_{j})"]
    if thrust:                                    # R(q) a = a + 2 s (qv x a) + 2 qv x (qv x a)
        src += ["cx, cy, cz = qy * az - qz * ay, qz * ax - qx * az, qx * ay - qy * ax",
                f"dvx_{j}, dvy_{j}, dvz_{j} = ax + 2.0 * (qs * cx + qy * cz - qz * cy), "
                f"ay + 2.0 * (qs * cy + qz * cx - qx * cz), az + 2.0 * (qs * cz + qx * cy - qy * cx)"]
    return src


def _source(p: DynamicsParams, thrust: bool) -> str:
    n = len(p.wheels)
    hs, phis = [f"h{k}" for k in range(n)], [f"p{k}" for k in range(n)]
    base = ["x", "y", "z", "s", "wx", "wy", "wz"] + hs
    lines = ["def step(Y, dt, U, EXT):",
             f"    x_1, y_1, z_1, s_1, wx_1, wy_1, wz_1, t0, t1, t2, v0, v1, v2, "
             f"{''.join(h + '_1, ' for h in hs)}{''.join(q + ', ' for q in phis)}= Y",
             f"    {''.join(f'u{k}, ' for k in range(n))}= U" if n else "    pass",
             "    tx0, ty0, tz0, ax, ay, az = EXT",
             "    half = 0.5 * dt"]
    for j, prev, h in STAGES:
        if prev:
            lines += [f"    {b}_{j} = {b}_1 + {h} * d{b}_{prev}" for b in base]
        lines += ["    " + s for s in _stage(p, j, thrust)]
    acc = lambda b: f"{b}_1 + sixth * (d{b}_1 + 2.0 * (d{b}_2 + d{b}_3) + d{b}_4)"   # noqa: E731
    quad = lambda y0, b: f"{y0} + sixth * ({b}_1 + 2.0 * ({b}_2 + {b}_3) + {b}_4)"   # noqa: E731
    lines += ["    sixth = dt / 6.0",
              f"    x, y, z, s = {acc('x')}, {acc('y')}, {acc('z')}, {acc('s')}",
              "    norm = (x * x + y * y + z * z + s * s) ** -0.5",
              "    return (x * norm, y * norm, z * norm, s * norm, " + ", ".join(acc(b) for b in ("wx", "wy", "wz")) + ", "
              + ", ".join(quad(t, b) for t, b in (("t0", "wx"), ("t1", "wy"), ("t2", "wz"))) + ", "
              + (", ".join(quad(v, d) for v, d in (("v0", "dvx"), ("v1", "dvy"), ("v2", "dvz"))) if thrust
                 else "v0, v1, v2") + ", "
              + "".join(acc(h) + ", " for h in hs) + "".join(quad(f"p{k}", f"om{k}") + ", " for k in range(n)) + ")"]
    return "\n".join(lines)


def make_stepper(p: DynamicsParams, thrust: bool) -> Stepper:
    """RK4 step of the state over dt with motor torques U (n) and EXT = (torque_B 3, accel_B 3)
    held; the quaternion is renormalised after it. thrust=False ignores the acceleration."""
    namespace: dict = {}
    exec(compile(_source(p, thrust), f"<dynamics rk4, {len(p.wheels)} wheels>", "exec"), namespace)   # noqa: S102
    return namespace["step"]
