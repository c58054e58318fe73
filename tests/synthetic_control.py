"""Synthetic closed-loop records with closed-form truth, in memory (no recorder, no FSW).

Second i (MET START + i) holds 50 TRUTH_CONTROL rows ending at START + i + (k + 1) / 50 and 100
pulls at START + i + (k + 1) / 100; the columns are functions of t = MET - START given by the
test. Pull p = 100 i + k is stale when p is in ControlRun.stale. Every cycle gets its WHEEL_CMD in
its own record, except the global cycle numbers (50 i + k) in `missing` (none) and `late` (in the
next record). FSW_ATTITUDE (bias y = bias_y(t), epoch START + i + 0.5) and FSW_CONTROL come from
callables of the second index.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from harness.recording import SecondRecord
from harness.recording.batch import RecordBatch
from harness.recording.layout import TRUTH_CONTROL
from harness.scenario import SecondTruth
from icd.bulk import to_records
from icd.messages import FswAttitude, FswControl, WheelCommand

START = 20_000
Series = Callable[[np.ndarray], np.ndarray]


def _zeros3(t: np.ndarray) -> np.ndarray:
    return np.zeros((len(t), 3))


@dataclass
class ControlRun:
    seconds: int
    rate_y: Series                                   # deg/s about +Y
    sun_error: Series = lambda t: np.zeros(len(t))   # deg
    momentum: Series = _zeros3                       # N m s
    dv: Series = _zeros3                             # m/s, inertial
    valves: Series = lambda t: np.zeros(len(t), np.uint8)
    stale: set[int] = field(default_factory=set)
    missing: set[int] = field(default_factory=set)
    late: set[int] = field(default_factory=set)
    bias_y: Callable[[float], float] | None = None
    fsw: Callable[[int], FswControl | None] | None = None


def control_truth(r: ControlRun, i: int) -> SecondTruth:
    s = START + i
    rows = np.zeros(50, TRUTH_CONTROL.dtype)
    rows["met"] = s + np.arange(1, 51) / 50
    t = rows["met"] - START
    rows["q"] = [0.0, 0.0, 0.0, 1.0]
    rows["rate"][:, 1] = np.radians(r.rate_y(t))
    rows["sun_error"], rows["wheel_momentum"] = r.sun_error(t), r.momentum(t)
    rows["dv"], rows["valves"] = r.dv(t), r.valves(t)
    pos = 100 * i + np.arange(100)
    stale = np.array([p in r.stale for p in pos])
    index = pos - np.cumsum(stale) - sum(1 for p in r.stale if p < 100 * i)
    one = np.array([s * 100])
    return SecondTruth(
        second=s, pull_seq=pos, pull_met=s + np.arange(1, 101) / 100, pull_index=index, pull_stale=stale,
        pull_skipped=np.zeros(100, np.int64), msg_index=one, msg_time_tag=one % 65536,
        msg_sample_met=np.array([s + 0.4]), msg_put_met=np.array([s + 0.4005]), msg_read_by=one,
        msg_body_angle=np.zeros((1, 3)), msg_imu_clock=np.array([float(s)]), messages_in_second=100, trk_name=[], trk_epoch_met=np.zeros(0),
        trk_tag_met=np.zeros(0), trk_q_true=np.zeros((0, 4)), trk_valid=np.zeros(0, bool),
        att_met=s + 0.1 * np.arange(1, 11), att_q=np.tile([0.0, 0.0, 0.0, 1.0], (10, 1)), att_rate=np.zeros((10, 3)),
        gyro_bias_deg_h=np.zeros(4), control=rows)


def _wheel(cycles: list[int]) -> np.ndarray:
    return to_records(WheelCommand, [WheelCommand(START + c // 50, c % 50, 0, (0.0,) * 4) for c in cycles])


def control_records(r: ControlRun) -> list[SecondRecord]:
    out = []
    for i in range(r.seconds):
        s = START + i
        own = [c for c in range(50 * i, 50 * i + 50) if c not in r.missing and c not in r.late]
        late = [c for c in range(50 * (i - 1), 50 * i) if c in r.late and c not in r.missing] if i else []
        messages = []
        if r.bias_y is not None:
            messages.append(("/fsw/attitude", s + 1.0, FswAttitude(s, 7, 0, 10, 0, s + 0.5, (0, 0, 0, 1 << 30),
                                                                   (0.0, 0.0, 0.0), (0.0, r.bias_y(i + 0.5), 0.0))))
        fsw = r.fsw(i) if r.fsw is not None else None
        if fsw is not None:
            messages.append(("/fsw/control", s + 1.0, fsw))
        out.append(SecondRecord(s, control_truth(r, i), wheel_cmds=_wheel(sorted(own + late)), messages=messages))
    return out


def control_batches(r: ControlRun, size: int = 128) -> list[RecordBatch]:
    recs = control_records(r)
    return [RecordBatch(recs[k:k + size]) for k in range(0, len(recs), size)]


def open_loop(r: SecondRecord) -> SecondRecord:
    """The same frame as an open-loop run records it: no control truth, no commands."""
    kept = [m for m in r.messages if not isinstance(m[2], FswControl)]
    return SecondRecord(r.second, replace(r.truth, control=None), messages=kept)
