"""3 x 3 matrices as row-major 9-tuples of floats: the MEKF's covariance blocks.

A numpy call on a 3 x 3 or 6 x 6 array costs about a microsecond, the 45 flops of a 3 x 3
product about half of that in plain Python; the filter does a few dozen such products a step.
Symmetric results are computed on their upper triangle and mirrored (exactly symmetric).
"""
from __future__ import annotations

Mat = tuple[float, float, float, float, float, float, float, float, float]
Vec = tuple[float, float, float]
EYE: Mat = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
ZERO: Mat = (0.0,) * 9


def mul(a: Mat, b: Mat) -> Mat:
    """a b"""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8)


def t_mul(a: Mat, b: Mat) -> Mat:
    """a^T b"""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 * b0 + a3 * b3 + a6 * b6, a0 * b1 + a3 * b4 + a6 * b7, a0 * b2 + a3 * b5 + a6 * b8,
            a1 * b0 + a4 * b3 + a7 * b6, a1 * b1 + a4 * b4 + a7 * b7, a1 * b2 + a4 * b5 + a7 * b8,
            a2 * b0 + a5 * b3 + a8 * b6, a2 * b1 + a5 * b4 + a8 * b7, a2 * b2 + a5 * b5 + a8 * b8)


def mul_add(a: Mat, b: Mat, c: Mat, d: Mat) -> Mat:
    """a b + c d"""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    c0, c1, c2, c3, c4, c5, c6, c7, c8 = c
    d0, d1, d2, d3, d4, d5, d6, d7, d8 = d
    return (a0 * b0 + a1 * b3 + a2 * b6 + (c0 * d0 + c1 * d3 + c2 * d6),
            a0 * b1 + a1 * b4 + a2 * b7 + (c0 * d1 + c1 * d4 + c2 * d7),
            a0 * b2 + a1 * b5 + a2 * b8 + (c0 * d2 + c1 * d5 + c2 * d8),
            a3 * b0 + a4 * b3 + a5 * b6 + (c3 * d0 + c4 * d3 + c5 * d6),
            a3 * b1 + a4 * b4 + a5 * b7 + (c3 * d1 + c4 * d4 + c5 * d7),
            a3 * b2 + a4 * b5 + a5 * b8 + (c3 * d2 + c4 * d5 + c5 * d8),
            a6 * b0 + a7 * b3 + a8 * b6 + (c6 * d0 + c7 * d3 + c8 * d6),
            a6 * b1 + a7 * b4 + a8 * b7 + (c6 * d1 + c7 * d4 + c8 * d7),
            a6 * b2 + a7 * b5 + a8 * b8 + (c6 * d2 + c7 * d5 + c8 * d8))


def mul_add_t(a: Mat, b: Mat, c: Mat, d: Mat) -> Mat:
    """a b + c d^T"""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    c0, c1, c2, c3, c4, c5, c6, c7, c8 = c
    d0, d1, d2, d3, d4, d5, d6, d7, d8 = d
    return (a0 * b0 + a1 * b3 + a2 * b6 + (c0 * d0 + c1 * d1 + c2 * d2),
            a0 * b1 + a1 * b4 + a2 * b7 + (c0 * d3 + c1 * d4 + c2 * d5),
            a0 * b2 + a1 * b5 + a2 * b8 + (c0 * d6 + c1 * d7 + c2 * d8),
            a3 * b0 + a4 * b3 + a5 * b6 + (c3 * d0 + c4 * d1 + c5 * d2),
            a3 * b1 + a4 * b4 + a5 * b7 + (c3 * d3 + c4 * d4 + c5 * d5),
            a3 * b2 + a4 * b5 + a5 * b8 + (c3 * d6 + c4 * d7 + c5 * d8),
            a6 * b0 + a7 * b3 + a8 * b6 + (c6 * d0 + c7 * d1 + c8 * d2),
            a6 * b1 + a7 * b4 + a8 * b7 + (c6 * d3 + c7 * d4 + c8 * d5),
            a6 * b2 + a7 * b5 + a8 * b8 + (c6 * d6 + c7 * d7 + c8 * d8))


def sym_mul_t(a: Mat, b: Mat, c: Mat, d: Mat, e: Mat) -> Mat:
    """a b^T + c d^T + e, known to be symmetric: the upper triangle, mirrored."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    c0, c1, c2, c3, c4, c5, c6, c7, c8 = c
    d0, d1, d2, d3, d4, d5, d6, d7, d8 = d
    x01 = a0 * b3 + a1 * b4 + a2 * b5 + (c0 * d3 + c1 * d4 + c2 * d5) + e[1]
    x02 = a0 * b6 + a1 * b7 + a2 * b8 + (c0 * d6 + c1 * d7 + c2 * d8) + e[2]
    x12 = a3 * b6 + a4 * b7 + a5 * b8 + (c3 * d6 + c4 * d7 + c5 * d8) + e[5]
    return (a0 * b0 + a1 * b1 + a2 * b2 + (c0 * d0 + c1 * d1 + c2 * d2) + e[0], x01, x02,
            x01, a3 * b3 + a4 * b4 + a5 * b5 + (c3 * d3 + c4 * d4 + c5 * d5) + e[4], x12,
            x02, x12, a6 * b6 + a7 * b7 + a8 * b8 + (c6 * d6 + c7 * d7 + c8 * d8) + e[8])


def sub_mul(e: Mat, a: Mat, b: Mat) -> Mat:
    """e - a b"""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (e[0] - (a0 * b0 + a1 * b3 + a2 * b6), e[1] - (a0 * b1 + a1 * b4 + a2 * b7),
            e[2] - (a0 * b2 + a1 * b5 + a2 * b8), e[3] - (a3 * b0 + a4 * b3 + a5 * b6),
            e[4] - (a3 * b1 + a4 * b4 + a5 * b7), e[5] - (a3 * b2 + a4 * b5 + a5 * b8),
            e[6] - (a6 * b0 + a7 * b3 + a8 * b6), e[7] - (a6 * b1 + a7 * b4 + a8 * b7),
            e[8] - (a6 * b2 + a7 * b5 + a8 * b8))


def add_mul_t(e: Mat, a: Mat, b: Mat) -> Mat:
    """e + a b^T"""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (e[0] + (a0 * b0 + a1 * b1 + a2 * b2), e[1] + (a0 * b3 + a1 * b4 + a2 * b5),
            e[2] + (a0 * b6 + a1 * b7 + a2 * b8), e[3] + (a3 * b0 + a4 * b1 + a5 * b2),
            e[4] + (a3 * b3 + a4 * b4 + a5 * b5), e[5] + (a3 * b6 + a4 * b7 + a5 * b8),
            e[6] + (a6 * b0 + a7 * b1 + a8 * b2), e[7] + (a6 * b3 + a7 * b4 + a8 * b5),
            e[8] + (a6 * b6 + a7 * b7 + a8 * b8))


def sym_add_mul_t(e: Mat, a: Mat, b: Mat) -> Mat:
    """e + a b^T, known to be symmetric: the upper triangle, mirrored."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    x01 = a0 * b3 + a1 * b4 + a2 * b5 + e[1]
    x02 = a0 * b6 + a1 * b7 + a2 * b8 + e[2]
    x12 = a3 * b6 + a4 * b7 + a5 * b8 + e[5]
    return (a0 * b0 + a1 * b1 + a2 * b2 + e[0], x01, x02,
            x01, a3 * b3 + a4 * b4 + a5 * b5 + e[4], x12,
            x02, x12, a6 * b6 + a7 * b7 + a8 * b8 + e[8])


def add(a: Mat, b: Mat) -> Mat:
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 + b0, a1 + b1, a2 + b2, a3 + b3, a4 + b4, a5 + b5, a6 + b6, a7 + b7, a8 + b8)


def sub(a: Mat, b: Mat) -> Mat:
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 - b0, a1 - b1, a2 - b2, a3 - b3, a4 - b4, a5 - b5, a6 - b6, a7 - b7, a8 - b8)


def scaled(s: float, a: Mat) -> Mat:
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    return (s * a0, s * a1, s * a2, s * a3, s * a4, s * a5, s * a6, s * a7, s * a8)


def add_scaled(a: Mat, s: float, b: Mat) -> Mat:
    """a + s b"""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 + s * b0, a1 + s * b1, a2 + s * b2, a3 + s * b3, a4 + s * b4, a5 + s * b5, a6 + s * b6,
            a7 + s * b7, a8 + s * b8)


def transposed(a: Mat) -> Mat:
    return (a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8])


def apply(a: Mat, v: Vec) -> Vec:
    """a v"""
    x, y, z = v
    return (a[0] * x + a[1] * y + a[2] * z, a[3] * x + a[4] * y + a[5] * z, a[6] * x + a[7] * y + a[8] * z)


def apply_t(a: Mat, v: Vec) -> Vec:
    """a^T v"""
    x, y, z = v
    return (a[0] * x + a[3] * y + a[6] * z, a[1] * x + a[4] * y + a[7] * z, a[2] * x + a[5] * y + a[8] * z)


def inverse(m: Mat) -> Mat:
    """By the adjugate."""
    a, b, c, d, e, f, g, h, i = m
    c0, c1, c2 = e * i - f * h, f * g - d * i, d * h - e * g          # cofactors of the first row
    det = a * c0 + b * c1 + c * c2
    return (c0 / det, (c * h - b * i) / det, (b * f - c * e) / det,
            c1 / det, (a * i - c * g) / det, (c * d - a * f) / det,
            c2 / det, (b * g - a * h) / det, (a * e - b * d) / det)
