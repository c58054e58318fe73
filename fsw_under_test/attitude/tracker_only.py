"""Star-tracker-only mode (Build 4.9): attitude from the latest valid tracker measurement, body
rate from the sequence of its quaternions (least-squares slope of the rotation vectors relative
to the latest one, over the last second), used only to carry the attitude to the output epoch."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from fsw_under_test.attitude.tracker_meas import TrackerMeasurement

RATE_WINDOW_S = 1.0


@dataclass(frozen=True)
class Coast:
    q: Rotation
    rate: np.ndarray        # rad/s, body
    met: float
    att_var: np.ndarray     # (3,) rad^2


def tracker_rate(measurements: list[TrackerMeasurement]) -> np.ndarray | None:
    """Body rate from >= 2 measurements of one tracker (time order), None if fewer."""
    if len(measurements) < 2:
        return None
    last = measurements[-1]
    t = np.array([m.epoch - last.epoch for m in measurements])
    rv = np.array([(last.q.inv() * m.q).as_rotvec() for m in measurements])
    tc = t - t.mean()
    return (tc @ (rv - rv.mean(axis=0))) / (tc @ tc)


def tracker_only(valid: list[TrackerMeasurement], history: list[TrackerMeasurement],
                 previous: Coast | None, end: float) -> Coast | None:
    """The tracker-only estimate at `end`; coasting on `previous` when no measurement is valid."""
    if not valid:
        if previous is None:
            return None
        dt = end - previous.met
        return Coast(previous.q * Rotation.from_rotvec(previous.rate * dt), previous.rate, end, previous.att_var)
    latest = valid[-1]
    same = [m for m in history + valid if m.name == latest.name and m.epoch > latest.epoch - RATE_WINDOW_S - 1e-6]
    rate = tracker_rate(same)
    if rate is None:
        rate = previous.rate if previous is not None else np.zeros(3)
    q = latest.q * Rotation.from_rotvec(rate * (end - latest.epoch))
    return Coast(q, rate, end, np.diag(latest.r).copy())
