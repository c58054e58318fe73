"""The high-rate calibration telemetry of a recording: every new S-SIRU message with a time tag and
its gyro counters, and every valid star-tracker quaternion, as arrays.

Only what the ground receives is read: the IMU_PULL messages (the S-SIRU message each pull read,
with the pull's MET), the FSW's FSW_SAMPLE answers (the time tag it gave each message) and the
AST1/AST2 messages. A message is new when its rolling counter differs from the previous pull's.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import linprog
from icd.errors import HilError
from icd.messages import GYRO_LSB_RAD, GYRO_VALID_BITS, QUATERNION_LSB, SAMPLE_TAG_VALID, TRACKER_VALID

from harness.recording.reader import RunReader

# the FSW's FSW_SAMPLE tags; the MET of the pull (Build 4.7's tag); or the ground's own: the IMU's
# time-tag counter mapped to MET by a clock fit (imu_tags below), as the paper's ground processing did
TAG_SOURCES = ("fsw", "pull", "imu")
IMU_COUNTS_PER_S = 250_000.0
MIN_WINDOW_S, MAX_WINDOW_S = 600.0, 3600.0   # the clock fit's windows (the wander is quadratic over them)
ALL_GYROS = sum(GYRO_VALID_BITS)


class NoCalibrationData(HilError, ValueError):
    """The recording lacks what a calibration needs (the message names the file and what is missing)."""


@dataclass
class TrackerData:
    tag_met: np.ndarray      # (n,) tracker time tag, s
    q: np.ndarray            # (n, 4) reported q_BI (nominal alignment applied by the tracker), x y z w


@dataclass
class CalibrationData:
    path: Path
    tag_source: str
    imu_tag: np.ndarray      # (k,) sampling instant of each new message, s (MET), as tagged
    imu_pull_seq: np.ndarray  # (k,) the pull that delivered it
    gyro_angle: np.ndarray   # (k, 4) unwrapped counter angle of gyros A-D, rad
    trackers: dict[str, TrackerData] = field(default_factory=dict)
    profile_text: str = ""   # the profile the run was made with (truth, for scoring only)

    @property
    def duration_s(self) -> float:
        return float(self.imu_tag[-1] - self.imu_tag[0])


def read_calibration_data(path: str | Path, tag_source: str = "imu") -> CalibrationData:
    if tag_source not in TAG_SOURCES:
        raise ValueError(f"tag source must be one of {', '.join(TAG_SOURCES)}, not {tag_source!r}")
    path = Path(path)
    reader = RunReader(path)
    pulls, samples, trk = [], [], {"ast1": [], "ast2": []}
    for record in reader.records():
        pulls.append(record.pulls)
        samples.append(record.samples)
        for name, rows in record.trackers.items():
            trk[name].append(rows)
    pulls = np.concatenate(pulls) if pulls else np.zeros(0)
    if len(pulls) < 2:
        raise NoCalibrationData(f"{path}: no IMU_PULL messages recorded")
    imu_tag, seq, angle = _imu(path, pulls, np.concatenate(samples), tag_source)
    trackers = {name: _tracker(np.concatenate(rows)) for name, rows in trk.items() if rows}
    trackers = {name: t for name, t in trackers.items() if len(t.tag_met)}
    if not trackers:
        raise NoCalibrationData(f"{path}: no valid AST1 or AST2 measurement recorded")
    return CalibrationData(path, tag_source, imu_tag, seq, angle, trackers, reader.metadata.get("profile_text", ""))


def _imu(path: Path, pulls: np.ndarray, samples: np.ndarray, tag_source: str):
    imu = pulls["imu"]
    new = np.concatenate([[True], imu["seq"][1:] != imu["seq"][:-1]])
    new &= (imu["status"] & ALL_GYROS) == ALL_GYROS
    if tag_source == "pull":
        tags = pulls["met"].astype(float)
    elif tag_source == "imu":
        tags = np.full(len(pulls), np.nan)
        tags[new] = imu_tags(imu["time_tag"][new], pulls["met"][new])
    else:
        if len(samples) == 0:
            raise NoCalibrationData(f"{path}: no FSW_SAMPLE messages recorded (use the pull tags)")
        tag_of = dict(zip(samples["pull_seq"].tolist(),
                          np.where(samples["flags"] & SAMPLE_TAG_VALID, samples["time_tag"], np.nan).tolist()))
        tags = np.array([tag_of.get(s, np.nan) for s in pulls["pull_seq"].tolist()])
    counts = imu["gyro"][new].astype(np.int64)
    steps = (np.diff(counts, axis=0) + 32768) % 65536 - 32768      # 16-bit counters roll over
    angle = np.vstack([np.zeros((1, 4)), np.cumsum(steps, axis=0)]) * GYRO_LSB_RAD
    # unwrapped over every new message; then only those with a tag (an FSW may leave some
    # untrusted, e.g. ours before its clock fit locks in): a gap must not skip a counter wrap
    tagged = np.isfinite(tags[new])
    t, seq, angle = tags[new][tagged], pulls["pull_seq"][new][tagged], angle[tagged]
    keep = np.concatenate([[True], np.diff(t) > 0])                 # a tag must advance
    return t[keep], seq[keep], angle[keep]


def _tracker(rows: np.ndarray) -> TrackerData:
    good = (rows["status"] & TRACKER_VALID) != 0
    q = rows["q"][good].astype(float) * QUATERNION_LSB
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return TrackerData(rows["tag_met"][good].astype(float), q)


def imu_tags(time_tag: np.ndarray, pull_met: np.ndarray) -> np.ndarray:
    """MET of each new message's sampling from the S-SIRU's 16-bit clock counter: unwrapped, then
    per window the curve MET = a + b clock + c clock^2 lying just under every (clock, pull MET)
    point (a message is always sampled before the pull that reads it; the curve touches the points
    of messages put just before their pull, which recur once per drift period: a window spans three
    of them). The constant left (IMU latency, the smallest put delay) is common to every tag: the
    calibration's tracker offset takes it."""
    steps = (np.diff(time_tag.astype(np.int64)) % 65536).astype(float)
    clock = np.concatenate([[0.0], np.cumsum(steps)]) / IMU_COUNTS_PER_S
    rate = np.polyfit(clock, pull_met, 1)[0]
    period = 0.01 / max(abs(rate - 1.0), 1e-9)                  # 10 ms of drift: the burst spacing
    window = float(np.clip(3.0 * period, MIN_WINDOW_S, MAX_WINDOW_S))
    out = np.empty(len(clock))
    edges = np.linspace(0.0, clock[-1], max(1, int(round(clock[-1] / window))) + 1)
    edges[-1] = np.inf
    for lo, hi in zip(edges[:-1], edges[1:]):
        rows = (clock >= lo) & (clock < hi)
        x = clock[rows] - clock[rows].mean()
        x = x / max(np.abs(x).max(), 1e-9)                        # scaled to [-1, 1] for the solver
        y = pull_met[rows] - pull_met[rows].mean()
        basis = np.column_stack([np.ones(len(x)), x, x * x])
        fit = linprog(-basis.sum(axis=0), A_ub=basis, b_ub=y, bounds=[(None, None)] * 3, method="highs")
        if not fit.success:
            raise NoCalibrationData(f"IMU clock fit failed in [{lo:g}, {hi:g}) s of IMU time: {fit.message}")
        out[rows] = pull_met[rows].mean() + basis @ fit.x
    return out
