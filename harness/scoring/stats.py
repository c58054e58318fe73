"""Streaming statistics for the scorer: each accumulates a run in bounded memory, one major
frame at a time, and gives what the whole-array formula would (to floating-point noise, or to
the documented resolution of a histogram)."""
from __future__ import annotations

import math

import numpy as np
from scipy.special import gammaincinv


def chi2_ppf(q, dof):
    """scipy.stats.chi2.ppf(q, dof) for 0 < q < 1: its own formula (scipy 1.17), bit for bit,
    without importing scipy.stats (~0.5 s at each process start)."""
    return 2.0 * gammaincinv(np.asarray(dof, float) / 2.0, q)


class Moments:
    """Count, sum of squares, largest absolute value, of scalars or of rows (per column)."""

    def __init__(self, width: int = 1) -> None:
        self.n = 0
        self.sum_sq = np.zeros(width)
        self.max_abs = np.full(width, -np.inf)

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, float)
        x = x[:, None] if x.ndim == 1 else x
        if len(x):
            self.n += len(x)
            self.sum_sq += np.sum(x * x, axis=0)
            self.max_abs = np.maximum(self.max_abs, np.max(np.abs(x), axis=0))

    def rms(self) -> np.ndarray | None:
        return np.sqrt(self.sum_sq / self.n) if self.n else None

    def max(self) -> np.ndarray | None:
        return self.max_abs if self.n else None


class LogHistogram:
    """Counts of positive values in logarithmic bins of relative width RESOLUTION, from 1e-15 to
    1e6 (values outside land in the end bins): quantiles to RESOLUTION / 2 relative."""
    RESOLUTION = 1e-3
    LOW, HIGH = 1e-15, 1e6

    def __init__(self) -> None:
        self._scale = 1.0 / math.log1p(self.RESOLUTION)
        self._bins = int(math.ceil(math.log(self.HIGH / self.LOW) * self._scale)) + 1
        self.counts = np.zeros(self._bins, np.int64)
        self.n = 0

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, float)
        if not len(x):
            return
        with np.errstate(divide="ignore", invalid="ignore"):
            idx = np.floor(np.log(np.maximum(x, self.LOW) / self.LOW) * self._scale)
        np.add.at(self.counts, np.clip(np.nan_to_num(idx), 0, self._bins - 1).astype(np.int64), 1)
        self.n += len(x)

    def quantile(self, q: float) -> float | None:
        """The q-quantile (numpy's default, linear between order statistics) at bin resolution."""
        if not self.n:
            return None
        rank = q * (self.n - 1)
        cum = np.cumsum(self.counts)
        lo, hi = (int(np.searchsorted(cum, r, side="right")) for r in (math.floor(rank), math.ceil(rank)))
        a, b = self._centre(lo), self._centre(hi)
        return a + (b - a) * (rank - math.floor(rank))

    def _centre(self, k: int) -> float:
        return self.LOW * math.exp((k + 0.5) / self._scale)

    def count_above(self, x: float) -> int:
        """Values in bins that lie wholly above x (exact except within one bin of x)."""
        k = int(math.floor(math.log(max(x, self.LOW) / self.LOW) * self._scale)) + 1
        return int(self.counts[k:].sum())


class LinearTrend:
    """Least-squares slope of y (k columns) against x, as np.polyfit(x - mean(x), y, 1)[0]."""

    def __init__(self, width: int) -> None:
        self.n, self.x0 = 0, None
        self.sx = self.sxx = 0.0
        self.sy, self.sxy = np.zeros(width), np.zeros(width)

    def add(self, x: np.ndarray, y: np.ndarray) -> None:
        if not len(x):
            return
        if self.x0 is None:
            self.x0 = float(x[0])
        u = np.asarray(x, float) - self.x0           # shifted for conditioning
        y = np.asarray(y, float).reshape(len(u), -1)
        self.n += len(u)
        self.sx += float(u.sum())
        self.sxx += float(u @ u)
        self.sy += y.sum(axis=0)
        self.sxy += u @ y

    def slope(self) -> np.ndarray | None:
        if self.n < 2:
            return None
        den = self.n * self.sxx - self.sx ** 2
        if den <= 1e-12 * max(self.n * self.sxx, 1e-300):
            return None
        return (self.n * self.sxy - self.sx * self.sy) / den


class AutoCovariance:
    """Streaming mean-centred autocovariance sums up to MAX_LAG lags, for Geyer's initial positive
    sequence estimate of the integrated autocorrelation time (harness.scoring.consistency):
    exact when the sequence turns non-positive before MAX_LAG, else truncated there."""
    MAX_LAG = 8192

    def __init__(self) -> None:
        self.n, self.total = 0, 0.0
        self.lag_sums = np.zeros(self.MAX_LAG)        # sum_t x_t x_{t+k}
        self._tail = np.zeros(0)                      # the last MAX_LAG values
        self._head = np.zeros(0)                      # the first MAX_LAG values

    def add(self, x: np.ndarray) -> None:
        new = np.asarray(x, float).reshape(-1)
        if not len(new):
            return
        L = self.MAX_LAG
        padded = np.concatenate([np.zeros(L - len(self._tail)), self._tail, new])
        # S_k += sum_j new_j * x_(n+j-k): a correlation of the padded history with the new values
        self.lag_sums += np.correlate(padded, new, mode="valid")[1:][::-1]
        self._tail = np.concatenate([self._tail, new])[-L:]
        if len(self._head) < L:
            self._head = np.concatenate([self._head, new[:L - len(self._head)]])
        self.n, self.total = self.n + len(new), self.total + float(new.sum())

    def rho(self) -> np.ndarray:
        """rho_k for k < min(n, MAX_LAG)."""
        n, L = self.n, self.MAX_LAG
        m = min(n, L)
        if not m:
            return np.zeros(0)
        k = np.arange(m)
        mean = self.total / n
        first = np.cumsum(np.concatenate([[0.0], self._head[:m]]))[k]                       # sum of the first k
        last = np.cumsum(np.concatenate([[0.0], self._tail[::-1][:m]]))[k]                  # sum of the last k
        acov = self.lag_sums[k] - mean * ((self.total - last) + (self.total - first)) + (n - k) * mean * mean
        return acov / acov[0] if acov[0] > 0 else np.zeros(m)
