"""Per-bin envelopes of long series, so that an 80-hour run plots in bounded memory and a single
spike stays visible: the span is cut into at most MAX_BINS bins, each keeping the min, max and
mean of what fell into it (and its count). Short runs keep every per-second value (1 s bins)."""
from __future__ import annotations

import numpy as np

# Five bins per pixel of the widest figure (10 in at 80 dpi): more show nothing more, and their
# rendering made a long run's report peak ~25 MB above an hour's (4,000 -> 10,000 bins).
MAX_BINS = 4_000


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
        if np.any(idx[1:] < idx[:-1]):                 # bins in order (time series almost always are)
            order = np.argsort(idx, kind="stable")
            idx, y = idx[order], y[order]
        ok = np.isfinite(y)
        starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
        bins = idx[starts]
        self.lo[bins] = np.fmin(self.lo[bins], np.minimum.reduceat(np.where(ok, y, np.inf), starts, axis=0))
        self.hi[bins] = np.fmax(self.hi[bins], np.maximum.reduceat(np.where(ok, y, -np.inf), starts, axis=0))
        self.total[bins] += np.add.reduceat(np.where(ok, y, 0.0), starts, axis=0)
        self.count[bins] += np.add.reduceat(ok, starts, axis=0, dtype=np.int64)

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
