"""Log-likelihood of bracket constraints A - L - d < t(tau) <= B - L - d with an exponential put
delay d of rate lam = 1 / mu (the derivation is in fsw_under_test.clock_fit's docstring): per
constraint its value and first two derivatives in delta, and the delay rate's score."""
from __future__ import annotations

import numpy as np


def _pushed(delta: np.ndarray, lo: np.ndarray) -> np.ndarray:
    return np.flatnonzero(delta < lo)                      # (few) puts delayed past the lower edge


def _pushed_values(delta, lo, hi, lam: float, pushed: np.ndarray) -> np.ndarray:
    return lam * (delta[pushed] - lo[pushed]) + np.log(-np.expm1(-lam * (hi[pushed] - lo[pushed])))


def _log1mexp(z: np.ndarray) -> np.ndarray:
    """log(-expm1(z)) in place (z < 0)."""
    np.expm1(z, out=z)
    np.negative(z, out=z)
    return np.log(z, out=z)


def bracket_values(delta: np.ndarray, lo: np.ndarray, hi: np.ndarray, lam: float) -> np.ndarray:
    """Log-likelihood of each bracket (bracket_terms' first part)."""
    z = hi - delta
    z *= -lam                                              # -lam (hi - delta)
    value = _log1mexp(z)
    pushed = _pushed(delta, lo)
    value[pushed] = _pushed_values(delta, lo, hi, lam, pushed)
    return value


def bracket_terms(delta: np.ndarray, lo: np.ndarray, hi: np.ndarray, lam: float):
    """Log-likelihood of each bracket and its first and second derivatives in delta."""
    nz = hi - delta
    nz *= -lam                                             # -z_hi, z_hi = lam (hi - delta)
    m1 = np.expm1(nz)
    np.negative(m1, out=m1)
    q = np.exp(nz, out=nz)
    q /= m1                                                # 1 / expm1(z_hi), overflow-free
    d2 = q * (-lam * lam)
    d2 *= q + 1.0                                          # -lam^2 q (1 + q)
    value, d1 = np.log(m1, out=m1), -lam * q
    pushed = _pushed(delta, lo)
    value[pushed] = _pushed_values(delta, lo, hi, lam, pushed)
    d1[pushed], d2[pushed] = lam, 0.0
    return value, d1, d2


class DelayTerms:
    """The delay mean's score: d/dlam and d2/dlam2 of the log-likelihood (with a Gamma prior
    k log lam - s lam); the parts that do not depend on lam computed once per re-estimate."""

    def __init__(self, delta: np.ndarray, lo: np.ndarray, hi: np.ndarray, w: np.ndarray | float = 1.0) -> None:
        pushed = delta < lo
        self.x = np.where(pushed, hi - lo, hi - delta)
        self.wx = self.x * w
        self.wxx = self.wx * self.x
        self.pushed_sum = np.sum(np.where(pushed, (lo - delta) * w, 0.0))

    def score(self, lam: float, k: float, s: float) -> tuple[float, float]:
        x = self.x
        q = np.exp(-lam * x) / -np.expm1(-lam * x)
        g = float(np.sum(self.wx * q) - self.pushed_sum) + k / lam - s
        h = -float(np.sum(self.wxx * q * (1.0 + q))) - k / lam ** 2
        return g, h
