"""The test scenario: devices composed on the bus schedule, one MajorFrame per MET second.

Generated in chunks of CHUNK_S seconds, vectorised across the chunk, so memory stays bounded on
multi-hour runs and a second costs a few tens of microseconds; every random stream comes from
SeedSequence(seed).spawn, so the same profile and seed give identical frames (whatever the chunk
size). Stale and skipped pulls follow from the clocks; nothing is scripted.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np
from icd.bulk import crc_fill, empty, encode_records, from_record
from icd.messages import TRACKER_CAN_IDS, ImuPull, Message, message_types_by_id

from harness.dispersions import disperse
from harness.profile import Profile
from harness.scenario_chunk import ChunkGenerator

CHUNK_S = 60


@dataclass
class SecondTruth:
    second: int
    # one row per pull of this second
    pull_seq: np.ndarray
    pull_met: np.ndarray
    pull_index: np.ndarray      # message read
    pull_stale: np.ndarray      # same message as the previous pull
    pull_skipped: np.ndarray    # messages missed before this one
    # one row per message put in this second's windows (index order)
    msg_index: np.ndarray
    msg_time_tag: np.ndarray
    msg_sample_met: np.ndarray
    msg_put_met: np.ndarray
    msg_read_by: np.ndarray     # first pull_seq that read it, -1 = skipped
    msg_body_angle: np.ndarray  # (n, 3) rad, integral of the body rate at the sample instant
    msg_imu_clock: np.ndarray   # tau at sampling (unwrapped IMU seconds)
    messages_in_second: int
    # trackers: one row per tracker message sent this second
    trk_name: list[str]
    trk_epoch_met: np.ndarray
    trk_tag_met: np.ndarray
    trk_q_true: np.ndarray      # (n, 4) true q_BI at the epoch
    trk_valid: np.ndarray
    # attitude truth at 10 Hz (n + 0.1 j, j = 1..10): q_BI, body rate; gyro bias (4,) deg/h
    att_met: np.ndarray
    att_q: np.ndarray
    att_rate: np.ndarray
    gyro_bias_deg_h: np.ndarray
    # body-frame gyro bias (3,) deg/h: least squares of the 4 true biases on the TRUE axes of the
    # gyros still working (dead/stuck excluded; NaN below 3), at the second's last message read
    bias_body_deg_h: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    # AST2-vs-AST1 true misalignment (3,) arcsec in AST2 axes (what Eq 2's q_err measures)
    ast2_rel_misalignment_arcsec: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    # closed loop only: the dynamics at the end of each 50 Hz cycle (harness.recording.layout.TRUTH_CONTROL rows)
    control: np.ndarray | None = None


@dataclass
class MajorFrame:
    """One MET second of downlink, as icd.bulk records in bus order, and its truth.
    Bus order: pull 0, the tracker messages after it (tracker_after == 0), pull 1, ...; SYNC last."""
    second: int
    pulls: np.ndarray           # ImuPull records, the second's 100 pulls, CRCs set
    pull_met: np.ndarray        # (100,) true MET of each pull: when its frame crosses the bus
    trackers: np.ndarray        # TrackerMessage records, CRCs set
    tracker_ids: np.ndarray     # (n,) CAN id of each (icd.messages.TRACKER_CAN_IDS)
    tracker_after: np.ndarray   # (n,) index of the pull each follows on the bus
    truth: SecondTruth
    sun: np.ndarray | None = None    # closed loop: the SUN_SENSOR and WHEEL_TACH records sent, one per cycle
    tach: np.ndarray | None = None

    @property
    def sync_met(self) -> float:
        """SYNC(n) goes out after pull 100, at MET n + 1 (or just after a late last pull)."""
        return max(float(self.second + 1), float(self.pull_met[-1]))

    def bus_order(self) -> tuple[np.ndarray, np.ndarray]:
        """(is_tracker, row) per downlink message in bus order: row indexes pulls or trackers."""
        keys = np.concatenate([2 * np.arange(len(self.pulls)), 2 * self.tracker_after + 1])
        order = np.argsort(keys, kind="stable")
        return order >= len(self.pulls), np.where(order >= len(self.pulls), order - len(self.pulls), order)

    def downlink(self) -> tuple[list[int], list[bytes], list[float]]:
        """(CAN id, encoded message, MET of the pull it goes with) of each message in bus order."""
        is_tracker, rows = self.bus_order()
        encoded = encode_records(self.pulls) + encode_records(self.trackers)
        ids = np.full(len(rows), ImuPull.CAN_ID)
        mets = self.pull_met[np.where(is_tracker, 0, rows)]
        if len(self.trackers):
            trk = rows[is_tracker]
            ids[is_tracker] = self.tracker_ids[trk]
            mets[is_tracker] = self.pull_met[self.tracker_after[trk]]
        index = np.where(is_tracker, len(self.pulls) + rows, rows)
        return ids.tolist(), [encoded[i] for i in index.tolist()], mets.tolist()

    def bus_messages(self) -> list[tuple[float, int, Message]]:
        """(MET, CAN id, message object) in bus order: the slow, readable view for tests and tools."""
        is_tracker, rows = self.bus_order()
        types = message_types_by_id()
        out = []
        for trk, row in zip(is_tracker.tolist(), rows.tolist()):
            if trk:
                can_id = int(self.tracker_ids[row])
                out.append((float(self.pull_met[self.tracker_after[row]]), can_id,
                            from_record(types[can_id], self.trackers[row])))
            else:
                out.append((float(self.pull_met[row]), ImuPull.CAN_ID, from_record(ImuPull, self.pulls[row])))
        return out


class Scenario:
    """With a [dispersions] section, the devices are drawn per seed (harness.dispersions):
    self.profile is then the seed's dispersed profile and self.drawn the offsets drawn."""

    def __init__(self, profile: Profile, seed: int | None = None, chunk_s: int = CHUNK_S) -> None:
        self.seed = profile.run.seed if seed is None else seed
        self.nominal = profile
        self.profile, self.drawn = disperse(profile, self.seed)
        self.chunk_s = chunk_s
        self.start = int(profile.run.start_met)

    def major_frames(self, duration_s: float | None = None) -> Iterator[MajorFrame]:
        """One MajorFrame per MET second from start_met; fresh devices on every call."""
        duration = self.profile.run.duration_s if duration_s is None else duration_s
        seconds = max(0, math.ceil(duration - 1e-9))
        run = ChunkGenerator(self.profile, self.seed)
        for a in range(self.start, self.start + seconds, self.chunk_s):
            yield from _frames(run, a, min(self.chunk_s, self.start + seconds - a))


def _frames(run: ChunkGenerator, first_second: int, seconds: int, read=None, trackers=None) -> Iterator[MajorFrame]:
    c = run.chunk(first_second, seconds, read, trackers)
    pulls = empty(ImuPull, len(c.pull_seq))
    pulls["pull_seq"], pulls["met"], pulls["imu"] = c.pull_seq, c.pull_met_read, c.imu_read
    crc_fill(pulls)
    trackers = c.tracker_records
    names = np.array(list(TRACKER_CAN_IDS))
    for i in range(seconds):
        rows = slice(c.pull_bounds[i], c.pull_bounds[i + 1])
        trk = slice(c.tracker_bounds[i], c.tracker_bounds[i + 1])
        msgs = slice(c.msg_bounds[i], c.msg_bounds[i + 1])
        second = first_second + i
        truth = SecondTruth(
            second=second, pull_seq=c.pull_seq[rows], pull_met=c.pull_met[rows], pull_index=c.pull_index[rows],
            pull_stale=c.pull_stale[rows], pull_skipped=c.pull_skipped[rows],
            msg_index=c.msg_index[msgs], msg_time_tag=c.msg_time_tag[msgs], msg_sample_met=c.msg_sample_met[msgs],
            msg_put_met=c.msg_put_met[msgs], msg_read_by=c.msg_read_by[msgs], msg_body_angle=c.msg_body_angle[msgs],
            msg_imu_clock=c.msg_imu_clock[msgs], messages_in_second=msgs.stop - msgs.start,
            trk_name=names[c.tracker_kind[trk]].tolist(), trk_epoch_met=c.tracker_epoch[trk],
            trk_tag_met=trackers["tag_met"][trk], trk_q_true=c.tracker_q_true[trk], trk_valid=c.tracker_valid[trk],
            att_met=c.att_met[10 * i:10 * i + 10], att_q=c.att_q[10 * i:10 * i + 10],
            att_rate=c.att_rate[10 * i:10 * i + 10], gyro_bias_deg_h=c.gyro_bias_deg_h[i],
            bias_body_deg_h=c.bias_body_deg_h[i], ast2_rel_misalignment_arcsec=run.rel_misalignment.copy())
        yield MajorFrame(second, pulls[rows], c.pull_met[rows], trackers[trk],
                         np.array(list(TRACKER_CAN_IDS.values()))[c.tracker_kind[trk]],
                         c.tracker_after[trk] - rows.start, truth)

