"""One second's IMU samples as intervals of constant body rate, sliced between filter epochs.

Interval k runs from sample k to sample k+1 (the previous second's last sample is carried in, so
no time is lost at second boundaries). Its body increment comes from the gyros valid at both ends.
Slicing [t0, t1] takes each overlapping interval's share in proportion to time (constant rate
inside an interval) and extrapolates at the nearest good rate where no interval covers: before the
first good interval at its rate, after the last at its rate (those two pieces compose last, in
that order). Slices are O(1): prefix sums over the good intervals (attitude.increments).
"""
from __future__ import annotations

from bisect import bisect_left, bisect_right
from dataclasses import dataclass

import numpy as np

from fsw_under_test.attitude.gyro_rates import (ALL_GYROS, KEY_WEIGHTS, GyroCalibration, body_increments, noise_shape,
                                                noise_shape_floats)
from fsw_under_test.attitude.increments import Increments, Prefix
from fsw_under_test.attitude.mat3 import EYE, ZERO, Mat

EMPTY = Increments((0.0, 0.0, 0.0), 0.0)
ROW_ORDER = np.array([8, 4, 2, 1])      # mask keys in np.unique's row order (the order shapes are summed)


@dataclass
class ImuSamples:
    """A batch of IMU samples, one row each."""
    met: np.ndarray          # (n,) sample time tag (MET) as this FSW build assigns it
    gyro_angle: np.ndarray   # (n, 4) unwrapped accumulated angles, rad
    gyro_valid: np.ndarray   # (n, 4) bool
    rejected: np.ndarray     # (n,) bool: the IMU processing's own checks rejected the sample

    @classmethod
    def empty(cls) -> "ImuSamples":
        return cls(np.zeros(0), np.zeros((0, 4)), np.zeros((0, 4), bool), np.zeros(0, bool))

    def __len__(self) -> int:
        return len(self.met)

    def take(self, rows) -> "ImuSamples":
        return ImuSamples(self.met[rows], self.gyro_angle[rows], self.gyro_valid[rows], self.rejected[rows])

    def then(self, other: "ImuSamples") -> "ImuSamples":
        return ImuSamples(np.concatenate((self.met, other.met)), np.concatenate((self.gyro_angle, other.gyro_angle)),
                          np.concatenate((self.gyro_valid, other.gyro_valid)),
                          np.concatenate((self.rejected, other.rejected)))


@dataclass
class Intervals:
    start: np.ndarray        # (n,) MET
    end: np.ndarray          # (n,)
    increment: np.ndarray    # (n, 3) body angle increments, rad (NaN: no rate)
    mask: np.ndarray         # (n, 4) gyros used
    cal: GyroCalibration

    @property
    def good(self) -> np.ndarray:
        return np.isfinite(self.increment[:, 0])

    def rates(self) -> np.ndarray:
        return self.increment / (self.end - self.start)[:, None]


def build_intervals(samples: ImuSamples, cal: GyroCalibration) -> Intervals:
    """Intervals between consecutive samples (time order, zero-length steps dropped)."""
    t, ang, val = samples.met, samples.gyro_angle, samples.gyro_valid
    if np.logical_or.reduce(t[1:] <= t[:-1]):    # out of order or repeated: sort, keep the first of equals
        order = np.argsort(t, kind="stable")
        t, ang, val = t[order], ang[order], val[order]
        keep = np.concatenate([[True], np.diff(t) > 0])
        t, ang, val = t[keep], ang[keep], val[keep]
    both = val[1:] & val[:-1]
    return Intervals(t[:-1], t[1:], body_increments(ang[1:] - ang[:-1], both, cal)
                     if len(t) > 1 else np.zeros((0, 3)), both, cal)


class Timeline:
    """The good intervals of one second, ready to be sliced between filter epochs."""

    def __init__(self, iv: Intervals) -> None:
        good = iv.good
        s, e, inc, mask = (iv.start, iv.end, iv.increment, iv.mask) if good.all() else \
            (iv.start[good], iv.end[good], iv.increment[good], iv.mask[good])
        dt = e - s
        self.cal, self.n = iv.cal, len(s)
        self.start, self.end = s.tolist(), e.tolist()
        self._inc, self._masks = inc.ravel().tolist(), mask    # flat: a slice reads a few rows in Python
        self.prefix = Prefix(inc, dt)
        self.single_shape = self._single_shape(mask)
        if self.n:
            self.first_rate = [v / (self.end[0] - self.start[0]) for v in self._inc[:3]]
            self.last_rate = [v / (self.end[-1] - self.start[-1]) for v in self._inc[-3:]]
            self.last_mask = mask[-1]

    def _single_shape(self, mask: np.ndarray) -> Mat | None:
        """The noise shape when one gyro set serves the whole second, else None."""
        if not self.n:
            return None
        if mask.all():
            return noise_shape_floats(ALL_GYROS, self.cal)
        keys = mask @ KEY_WEIGHTS
        return noise_shape_floats(mask[0], self.cal) if (keys == keys[0]).all() else None

    def slice(self, t0: float, t1: float) -> tuple[Increments, Mat]:
        """(increment sums, noise shape) covering [t0, t1]."""
        if t1 <= t0 or not self.n:
            return EMPTY, EYE
        p = bisect_right(self.end, t0)            # first interval ending after t0
        q = bisect_left(self.start, t1) - 1       # last interval starting before t1
        if p < q and self.start[0] <= t0 and t1 <= self.end[-1]:
            run = self._inside(p, q, t0, t1)
            return run, self.single_shape if self.single_shape is not None else self._shape(t0, t1, run.t)
        run = None
        if p <= q:
            run = self._piece(p, t0, t1)
            if q > p:
                if q > p + 1:
                    run = run.then(self.prefix.range(p + 1, q))
                run = run.then(self._piece(q, t0, t1))
        for lo, hi, rate in ((t0, min(t1, self.start[0]), self.first_rate),
                             (max(t0, self.end[-1]), t1, self.last_rate)):
            if hi > lo:                          # extrapolated before the first / after the last
                d = hi - lo
                piece = Increments((rate[0] * d, rate[1] * d, rate[2] * d), d)
                run = piece if run is None else run.then(piece)
        if run is None:
            return EMPTY, ZERO
        return run, self.single_shape if self.single_shape is not None else self._shape(t0, t1, run.t)

    def _inside(self, p: int, q: int, t0: float, t1: float) -> Increments:
        """The usual slice, p < q, no extrapolation: interval p from t0 on, p+1..q-1 whole, q up to
        t1; the same sums as joining the three runs with Increments.then."""
        s_p, e_p, s_q, e_q = self.start[p], self.end[p], self.start[q], self.end[q]
        ax, ay, az = self._inc[3 * p:3 * p + 3]
        if t0 > s_p:
            f = (e_p - t0) / (e_p - s_p)
            ax, ay, az, tau = ax * f, ay * f, az * f, e_p - t0
        else:
            tau = e_p - s_p
        bx, by, bz = self._inc[3 * q:3 * q + 3]
        if t1 < e_q:
            f = (t1 - s_q) / (e_q - s_q)
            bx, by, bz, sigma = bx * f, by * f, bz * f, t1 - s_q
        else:
            sigma = e_q - s_q
        y = self.prefix.range(p + 1, q)                     # the whole intervals between
        (yx, yy, yz), (cx, cy, cz), (wx, wy, wz), ty = y.s, y.c, y.w, y.t
        # X = (a, tau) then Y: S = a + S_Y, C = C_Y + a x S_Y, W = W_Y + tau S_Y - a T_Y
        sx, sy, sz = ax + yx, ay + yy, az + yz
        cx, cy, cz = cx + (ay * yz - az * yy), cy + (az * yx - ax * yz), cz + (ax * yy - ay * yx)
        wx, wy, wz = wx + tau * yx - ax * ty, wy + tau * yy - ay * ty, wz + tau * yz - az * ty
        t = tau + ty
        # then Z = (b, sigma): S += b, C += S x b, W += T b - S sigma
        return Increments((sx + bx, sy + by, sz + bz), t + sigma,
                          (cx + (sy * bz - sz * by), cy + (sz * bx - sx * bz), cz + (sx * by - sy * bx)),
                          (wx + t * bx - sx * sigma, wy + t * by - sy * sigma, wz + t * bz - sz * sigma))

    def _piece(self, i: int, t0: float, t1: float) -> Increments:
        s, e = self.start[i], self.end[i]
        lo, hi = max(s, t0), min(e, t1)
        x, y, z = self._inc[3 * i:3 * i + 3]
        if lo == s and hi == e:
            return Increments((x, y, z), e - s)
        frac = (hi - lo) / (e - s)
        return Increments((x * frac, y * frac, z * frac), hi - lo)

    def _shape(self, t0: float, t1: float, total: float) -> Mat:
        """Time-weighted mean of the gyro sets' noise shapes over the slice (sets differ)."""
        s, e = np.array(self.start), np.array(self.end)
        lo, hi = np.maximum(s, t0), np.minimum(e, t1)
        dts = np.where(hi > lo, hi - lo, 0.0)
        dts[0] += max(min(t1, s[0]) - t0, 0.0)           # extrapolated before / after
        dts[-1] += max(t1 - max(t0, e[-1]), 0.0)
        shape = np.zeros((3, 3))
        keys = self._masks @ ROW_ORDER
        for key in np.unique(keys):
            rows = keys == key
            shape += dts[rows].sum() * noise_shape(self._masks[np.argmax(rows)], self.cal)
        return tuple((shape / max(total, 1e-12)).ravel().tolist())
