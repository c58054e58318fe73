"""Star-tracker-only mode (Build 4.9): attitude from the latest valid tracker measurement, body
rate from the sequence of its quaternions (least-squares slope of the rotation vectors relative
to the latest one, over the last second), used only to carry the attitude to the output epoch."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsw_under_test.attitude import quat
from fsw_under_test.attitude.tracker_meas import Measurements

RATE_WINDOW_S = 1.0
WINDOW_TOLERANCE_S = 1e-6


@dataclass(frozen=True)
class Coast:
    q: quat.Quat
    rate: np.ndarray        # rad/s, body
    met: float
    att_var: np.ndarray     # (3,) rad^2


def rate_window(m: Measurements, last: int) -> np.ndarray:
    """Rows of m from tracker m.name[last] within the rate window before it (bool (n,))."""
    return (m.name == m.name[last]) & (m.epoch > m.epoch[last] - RATE_WINDOW_S - WINDOW_TOLERANCE_S)


def tracker_rate(m: Measurements) -> np.ndarray | None:
    """Body rate from >= 2 measurements of one tracker (time order), None if fewer."""
    return rate_slope(m.epoch, m.q) if len(m) >= 2 else None


def rate_slope(epoch: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Least-squares slope of the rotation vectors of q (n >= 2, time order) relative to the last."""
    t = epoch - epoch[-1]
    rv = quat.as_rotvec_rows(quat.mul_rows(quat.conj_rows(q[-1]), q))
    tc = t - t.mean()
    return (tc @ (rv - rv.mean(axis=0))) / (tc @ tc)


def tracker_only(valid: Measurements, history: Measurements, previous: Coast | None, end: float) -> Coast | None:
    """The tracker-only estimate at `end`; coasting on `previous` when no measurement is valid."""
    if not len(valid):
        if previous is None:
            return None
        dt = end - previous.met
        return Coast(quat.mul(previous.q, quat.from_rotvec(tuple((previous.rate * dt).tolist()))),
                     previous.rate, end, previous.att_var)
    both = history.then(valid)
    rate = tracker_rate(both.take(rate_window(both, len(both) - 1)))
    if rate is None:
        rate = previous.rate if previous is not None else np.zeros(3)
    q = quat.mul(tuple(valid.q[-1].tolist()), quat.from_rotvec(tuple((rate * (end - valid.epoch[-1])).tolist())))
    return Coast(q, rate, end, np.diag(valid.r[-1]).copy())
