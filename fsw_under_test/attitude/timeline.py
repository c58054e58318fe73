"""One second's IMU samples as intervals of constant body rate, sliced between filter epochs.

Interval k runs from sample k to sample k+1 (the previous second's last sample is carried in, so
no time is lost at second boundaries). Its body increment comes from the gyros valid at both ends.
Slicing [t0, t1] takes each overlapping interval's share in proportion to time (constant rate
inside an interval) and extrapolates at the nearest good rate where no interval covers.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsw_under_test.attitude.gyro_rates import GyroCalibration, body_increments, noise_shape


@dataclass(frozen=True)
class ImuSample:
    met: float               # sample time tag (MET) as this FSW build assigns it
    gyro_angle: np.ndarray   # (4,) unwrapped accumulated angles, rad
    gyro_valid: np.ndarray   # (4,) bool
    rejected: bool = False   # the IMU processing's own checks rejected this sample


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

    def slice(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(increments (k, 3), dts (k,), noise shape (3, 3)) covering [t0, t1]."""
        good = self.good
        if t1 <= t0 or not good.any():
            return np.zeros((0, 3)), np.zeros(0), np.eye(3)
        s, e, inc, mask = self.start[good], self.end[good], self.increment[good], self.mask[good]
        lo, hi = np.maximum(s, t0), np.minimum(e, t1)
        use = hi > lo
        frac = (hi - lo)[use] / (e - s)[use]
        incs, dts = [inc[use] * frac[:, None]], [(hi - lo)[use]]
        masks = [mask[use]]
        rate = inc / (e - s)[:, None]
        for gap_lo, gap_hi, row in ((t0, min(t1, s[0]), 0), (max(t0, e[-1]), t1, -1)):
            if gap_hi > gap_lo:                  # before the first / after the last interval
                incs.append(rate[[row]] * (gap_hi - gap_lo))
                dts.append(np.array([gap_hi - gap_lo]))
                masks.append(mask[[row]])
        dts_all = np.concatenate(dts)
        return np.vstack(incs), dts_all, self._shape(np.vstack(masks), dts_all)

    def _shape(self, masks: np.ndarray, dts: np.ndarray) -> np.ndarray:
        total = np.zeros((3, 3))
        for m in np.unique(masks, axis=0):
            total += dts[np.all(masks == m, axis=1)].sum() * noise_shape(m, self.cal)
        return total / max(dts.sum(), 1e-12)


def samples_to_arrays(samples: list[ImuSample]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not samples:
        return np.zeros(0), np.zeros((0, 4)), np.zeros((0, 4), bool)
    return (np.array([s.met for s in samples], float), np.array([s.gyro_angle for s in samples], float),
            np.array([s.gyro_valid for s in samples], bool))


def build_intervals(samples: list[ImuSample], cal: GyroCalibration) -> Intervals:
    """Intervals between consecutive samples (time order, zero-length steps dropped)."""
    t, ang, val = samples_to_arrays(samples)
    order = np.argsort(t, kind="stable")
    t, ang, val = t[order], ang[order], val[order]
    keep = np.concatenate([[True], np.diff(t) > 0]) if len(t) else np.zeros(0, bool)
    t, ang, val = t[keep], ang[keep], val[keep]
    both = val[1:] & val[:-1]
    return Intervals(t[:-1], t[1:], body_increments(np.diff(ang, axis=0), both, cal)
                     if len(t) > 1 else np.zeros((0, 3)), both, cal)
