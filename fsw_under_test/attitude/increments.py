"""Sums that compose a run of gyro body increments for any gyro bias, in O(1) per filter step.

The filter propagates over the increments a_j = inc_j - dt_j b (measured increment less the bias b
over its dt) composed to second order: the rotation vector of exp(a_0) * exp(a_1) * ... is
    phi = sum_j a_j + 1/2 sum_j A_j x a_j,   A_j = sum_{i<j} a_i   (BCH with the coning term),
exact for a fixed rate axis. It is bilinear in b, so with B_j, T_j the sums of inc_i, dt_i before j
    phi(b) = S - T b + (C + W x b) / 2,   S = sum inc_j, T = sum dt_j,
    C = sum_j B_j x inc_j,   W = sum_j (T_j inc_j - dt_j B_j),
and (S, T, C, W) of a concatenation follow from the parts' (`then`). A second's intervals get
prefix sums once; any slice between two filter epochs is then a few of these, whatever the bias.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

Vec = tuple[float, float, float]
ZERO: Vec = (0.0, 0.0, 0.0)


def cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


class Increments(NamedTuple):                    # a tuple: built a dozen times a second
    s: Vec          # sum of the increments, rad
    t: float        # sum of their durations, s
    c: Vec = ZERO   # coning sum
    w: Vec = ZERO   # bias-coupling sum

    def then(self, o: "Increments") -> "Increments":
        """This run followed by o."""
        (sx, sy, sz), (ox, oy, oz), t = self.s, o.s, self.t
        k = cross(self.s, o.s)
        return Increments((sx + ox, sy + oy, sz + oz), t + o.t,
                          (self.c[0] + o.c[0] + k[0], self.c[1] + o.c[1] + k[1], self.c[2] + o.c[2] + k[2]),
                          (self.w[0] + o.w[0] + t * ox - sx * o.t, self.w[1] + o.w[1] + t * oy - sy * o.t,
                           self.w[2] + o.w[2] + t * oz - sz * o.t))

    def rotvec(self, b: Vec) -> Vec:
        """phi(b): the composed rotation vector with the bias b removed."""
        (sx, sy, sz), (cx, cy, cz), (kx, ky, kz), t = self.s, self.c, cross(self.w, b), self.t
        return (sx - t * b[0] + 0.5 * (cx + kx), sy - t * b[1] + 0.5 * (cy + ky), sz - t * b[2] + 0.5 * (cz + kz))

    @classmethod
    def of(cls, inc: np.ndarray, dt: np.ndarray) -> "Increments":
        """The sums of a run of increments (n, 3) over durations (n,)."""
        return Prefix(np.asarray(inc, float), np.asarray(dt, float)).range(0, len(dt))


class Prefix:
    """Prefix sums of (S, T, C, W) over a sequence: any contiguous range in O(1)."""

    def __init__(self, inc: np.ndarray, dt: np.ndarray) -> None:
        n = len(dt)
        sums = np.zeros((n + 1, 10))             # row k: S, T, C, W of elements 0..k-1
        np.add.accumulate(inc, axis=0, out=sums[1:, 0:3])    # cumsum without its Python wrapper
        np.add.accumulate(dt, out=sums[1:, 3])
        b, tb = sums[:-1, 0:3], sums[:-1, 3:4]   # B_j, T_j: the sums before element j
        terms = np.empty((n, 6))
        np.subtract(b[:, 1] * inc[:, 2], b[:, 2] * inc[:, 1], out=terms[:, 0])
        np.subtract(b[:, 2] * inc[:, 0], b[:, 0] * inc[:, 2], out=terms[:, 1])
        np.subtract(b[:, 0] * inc[:, 1], b[:, 1] * inc[:, 0], out=terms[:, 2])
        np.subtract(tb * inc, dt[:, None] * b, out=terms[:, 3:])
        np.add.accumulate(terms, axis=0, out=sums[1:, 4:])
        self.sums = sums

    def range(self, p: int, q: int) -> Increments:
        """Elements p..q-1: their own sums, relative to what came before p."""
        ax, ay, az, tp, cx, cy, cz, ux, uy, uz = self.sums[p].tolist()   # two rows: cheaper than
        bx, by, bz, tq, dx, dy, dz, vx, vy, vz = self.sums[q].tolist()   # all of them as lists
        s = (bx - ax, by - ay, bz - az)
        t = tq - tp
        k = cross((ax, ay, az), s)
        return Increments(s, t, (dx - cx - k[0], dy - cy - k[1], dz - cz - k[2]),
                          (vx - ux - tp * s[0] + t * ax, vy - uy - tp * s[1] + t * ay, vz - uz - tp * s[2] + t * az))
