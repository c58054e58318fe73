"""Per-bin envelopes of long series, so that an 80-hour run plots in bounded memory and a single
spike stays visible: the span is cut into at most MAX_BINS bins, each keeping the min, max and
mean of what fell into it (and its count). Short runs keep every per-second value (1 s bins)."""
from __future__ import annotations

import numpy as np

MAX_BINS = 10_000


class Envelope:
    """Columns of y binned on x over [x0, x0 + span]; x outside lands in the end bins."""

    def __init__(self, x0: float, span: float, columns: int = 1, min_width: float = 0.0) -> None:
        self.x0 = float(x0)
        self.width = max(float(span) / MAX_BINS, min_width, 1e-9)
        self.bins = max(1, int(np.ceil(span / self.width)) + 1)
        shape = (self.bins, columns)
        self.lo, self.hi = np.full(shape, np.inf), np.full(shape, -np.inf)
        self.total, self.count = np.zeros(shape), np.zeros(shape, np.int64)

    def add(self, x, y) -> None:
        """x (n,), y (n, columns) or (n,); non-finite y values are left out."""
        x = np.asarray(x, float).reshape(-1)
        if not len(x):
            return
        y = np.asarray(y, float).reshape(len(x), -1)
        idx = np.clip(((x - self.x0) / self.width).astype(np.int64), 0, self.bins - 1)
        ok = np.isfinite(y)
        if idx[0] == idx[-1] and np.all(idx == idx[0]):          # the usual case: one bin
            i = idx[0]
            self.lo[i] = np.fmin(self.lo[i], np.min(np.where(ok, y, np.inf), axis=0))
            self.hi[i] = np.fmax(self.hi[i], np.max(np.where(ok, y, -np.inf), axis=0))
            self.total[i] += np.sum(np.where(ok, y, 0.0), axis=0)
            self.count[i] += ok.sum(axis=0)
            return
        for c in range(y.shape[1]):
            use = ok[:, c]
            np.minimum.at(self.lo[:, c], idx[use], y[use, c])
            np.maximum.at(self.hi[:, c], idx[use], y[use, c])
            np.add.at(self.total[:, c], idx[use], y[use, c])
            np.add.at(self.count[:, c], idx[use], 1)

    def series(self, column: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(bin centre x, min, max, mean) of the bins that hold values."""
        have = self.count[:, column] > 0
        x = self.x0 + (np.flatnonzero(have) + 0.5) * self.width
        with np.errstate(invalid="ignore"):
            mean = self.total[have, column] / self.count[have, column]
        return x, self.lo[have, column], self.hi[have, column], mean

    @property
    def exact(self) -> bool:
        """Each bin holds at most one value: the series is the data itself."""
        return bool(self.count.max(initial=0) <= 1)
