"""Turns one SecondTruth into the per-row truth tables the recorder writes.

Two joins are done here so that Foxglove can plot them without scripts: each pull row carries
the sampling MET and time tag of the message it read, and each IMU message row carries the
true mean body rate since the previous message. Both may reach back one second (a stale first
pull reads the previous second's last message), so the previous second's messages are kept.
"""
from __future__ import annotations

import numpy as np

from harness import recorder_topics as rt

Table = tuple[str, tuple, np.ndarray, dict]


def _messages(t) -> dict[str, np.ndarray]:
    return {"index": np.asarray(t.msg_index, np.int64), "sample_met": np.asarray(t.msg_sample_met, float),
            "time_tag": np.asarray(t.msg_time_tag, np.int64),
            "body_angle": np.asarray(t.msg_body_angle, float).reshape(-1, 3)}


def _joined(prev: dict | None, cur: dict) -> dict[str, np.ndarray]:
    if prev is None:
        return cur
    keep = prev["index"] < (cur["index"][0] if len(cur["index"]) else np.iinfo(np.int64).max)
    return {k: np.concatenate([prev[k][keep], cur[k]]) for k in cur}


def _lookup(known: dict, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sampling MET and time tag of the messages with these indices (NaN / -1 if unknown)."""
    pos = np.clip(np.searchsorted(known["index"], index), 0, max(len(known["index"]) - 1, 0))
    if len(known["index"]) == 0:
        return np.full(len(index), np.nan), np.full(len(index), -1)
    found = known["index"][pos] == index
    return (np.where(found, known["sample_met"][pos], np.nan),
            np.where(found, known["time_tag"][pos], -1))


def _mean_rates(known: dict, n_current: int) -> np.ndarray:
    """(angle_k - angle_{k-1}) / (t_k - t_{k-1}) for the current second's messages (rad/s)."""
    angle, t, idx = known["body_angle"], known["sample_met"], known["index"]
    rates = np.full((len(t), 3), np.nan)
    consecutive = np.diff(idx) == 1
    rates[1:][consecutive] = (np.diff(angle, axis=0) / np.diff(t)[:, None])[consecutive]
    return rates[len(t) - n_current:]


def _vector(t, name: str) -> np.ndarray:
    """A (3,) truth as one row; NaN when the SecondTruth predates the field."""
    return np.asarray(getattr(t, name, np.full(3, np.nan)), float).reshape(1, 3)


def truth_tables(t, prev: dict | None) -> tuple[list[Table], dict]:
    cur = _messages(t)
    known = _joined(prev, cur)
    pull_index = np.asarray(t.pull_index, np.int64)
    sample_met, time_tag = _lookup(known, pull_index)
    n_pulls = len(pull_index)
    pulls = {"second": np.full(n_pulls, t.second), "pull_seq": t.pull_seq, "met": t.pull_met,
             "index": pull_index, "stale": t.pull_stale, "skipped": t.pull_skipped,
             "sample_met": sample_met, "time_tag": time_tag}
    msgs = {**cur, "put_met": t.msg_put_met, "read_by": t.msg_read_by, "imu_clock": t.msg_imu_clock,
            "rate": _mean_rates(known, len(cur["index"]))}
    att = {"met": t.att_met, "q": t.att_q, "rate": t.att_rate}
    trk = {"name": list(t.trk_name), "epoch_met": t.trk_epoch_met, "tag_met": t.trk_tag_met,
           "q_true": np.asarray(t.trk_q_true, float).reshape(-1, 4), "valid": t.trk_valid}
    second = {"second": [t.second], "messages": [t.messages_in_second],
              "stale": [int(np.sum(t.pull_stale))], "skipped": [int(np.sum(t.pull_skipped))],
              "gyro_bias_deg_h": np.asarray(t.gyro_bias_deg_h, float).reshape(1, 4),
              "bias_body_deg_h": _vector(t, "bias_body_deg_h"),
              "ast2_rel_misalignment_arcsec": _vector(t, "ast2_rel_misalignment_arcsec")}
    tables = [("/truth/second", rt.SECOND_COLS, np.array([float(t.second)]), second),
              ("/truth/pull", rt.PULL_COLS, np.asarray(t.pull_met, float), pulls),
              ("/truth/imu_message", rt.IMU_MESSAGE_COLS, cur["sample_met"], msgs),
              ("/truth/tracker", rt.TRACKER_COLS, np.asarray(t.trk_epoch_met, float), trk),
              ("/truth/attitude", rt.ATTITUDE_COLS, np.asarray(t.att_met, float), att)]
    return tables, (cur if len(cur["index"]) else (prev or cur))
