"""The clock fit's store of bracket constraints: a fixed-capacity ring (bounded memory whatever
the run's length) of IMU time u, the bracket (lo, hi] of the MET offset delta, the pull's MET, and
the weight w (messages a merged row stands for); fsw_under_test.clock_fit fills and reads it."""
from __future__ import annotations

import math

import numpy as np


class ConstraintBuffer:
    """Fixed-capacity ring of bracket constraints: IMU time u and the bracket (lo, hi] of delta."""

    def __init__(self, capacity: int) -> None:
        self.u = np.zeros(capacity)
        self.lo = np.zeros(capacity)
        self.hi = np.zeros(capacity)
        self.met = np.zeros(capacity)
        self.w = np.ones(capacity)           # messages each constraint stands for (thinning)
        self.size = 0
        self._next = 0

    def add(self, u, lo, hi, met, w=1.0) -> None:
        """One constraint, or arrays of them in order (the oldest overwritten when full)."""
        n = np.size(u)
        at = slice(self._next, self._next + n) if self._next + n <= len(self.u) else \
            (self._next + np.arange(n)) % len(self.u)             # a slice unless it wraps
        self.u[at], self.lo[at], self.hi[at], self.met[at], self.w[at] = u, lo, hi, met, w
        self._next = (self._next + n) % len(self.u)
        self.size = min(self.size + n, len(self.u))

    def compact(self, reduce) -> None:
        """Replace the rows (u, lo, hi, met, w), oldest first, by reduce(rows)."""
        order = (self._next + np.arange(self.size)) % len(self.u) if self.size == len(self.u) else np.arange(self.size)
        rows = reduce(*(a[order] for a in (self.u, self.lo, self.hi, self.met, self.w)))
        self.size = self._next = 0
        self.add(*rows)

    def reduce_newest(self, n: int, reduce) -> None:
        """Replace the n rows added last by reduce(rows) (no more rows than n)."""
        if n <= 0:
            return
        cap = len(self.u)
        n = min(n, self.size)
        at = (self._next - n + np.arange(n)) % cap
        rows = reduce(*(a[at] for a in (self.u, self.lo, self.hi, self.met, self.w)))
        full = self.size == cap
        self._next = (self._next - n) % cap
        self.size -= n
        self.add(*rows)
        if full:                      # the freed slots stay inside a full ring: out of every window
            freed = at[len(rows[0]):]
            self.met[freed], self.w[freed], self.size = -math.inf, 0.0, cap

    def recent(self, since_met: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        keep = self.met[:self.size] >= since_met
        n = self.size
        return self.u[:n][keep], self.lo[:n][keep], self.hi[:n][keep], self.w[:n][keep]
