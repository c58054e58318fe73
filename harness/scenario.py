"""The test scenario: devices composed on the bus schedule, one MajorFrame per MET second.

Generated in chunks of CHUNK_S seconds so memory stays bounded on multi-hour runs; every random
stream comes from SeedSequence(seed).spawn, so the same profile and seed give identical frames
(whatever the chunk size). Stale and skipped pulls follow from the clocks; nothing is scripted.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np
from devices.bus import PULLS_PER_FRAME, BusController, Pulls
from devices.motion import Motion
from devices.ssiru import ImuBatch, Ssiru
from devices.star_tracker import StarTracker, TrackerBatch
from icd.messages import IMU_COUNTS_PER_S, TIME_TAG_MODULUS, ImuPull, Message

from harness.dispersions import body_bias_deg_h, disperse, relative_misalignment_arcsec
from harness.profile import Profile

CHUNK_S = 20
SLOT_TOLERANCE_S = 1e-6   # a tracker tag equal to a scheduled pull (to rounding) goes with that pull
TRACKER_NAMES = ("ast1", "ast2")


@dataclass
class BusEvent:
    met: float                 # true MET of the minor-frame pull that carries the message
    message: Message
    tracker: str | None = None  # "ast1"/"ast2" for tracker messages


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


@dataclass
class MajorFrame:
    second: int
    events: list[BusEvent]
    truth: SecondTruth


class _Buffer:
    """The S-SIRU messages still needed (from the last one read on), as joined arrays."""

    def __init__(self) -> None:
        self.batches: list[ImuBatch] = []
        self._join()

    def _join(self) -> None:
        b = self.batches
        self.first = int(b[0].index[0]) if b else 0
        self.put = np.concatenate([x.put_met for x in b]) if b else np.zeros(0)
        self.sample = np.concatenate([x.sample_met for x in b]) if b else np.zeros(0)
        self.count = np.concatenate([x.count for x in b]) if b else np.zeros(0, np.int64)
        self.bias = np.concatenate([x.bias_deg_h for x in b]) if b else np.zeros((0, 4))
        self.data = [d for x in b for d in x.data]

    def extend(self, batch: ImuBatch) -> None:
        self.batches.append(batch)
        self._join()

    def keep_from(self, index: int) -> None:
        self.batches = [x for x in self.batches if x.index[-1] >= index]
        self._join()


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
        run = _Run(self.profile, self.seed)
        for a in range(self.start, self.start + seconds, self.chunk_s):
            yield from run.chunk(a, min(self.chunk_s, self.start + seconds - a))


class _Run:
    """Device state of one pass through the scenario."""

    def __init__(self, profile: Profile, seed: int) -> None:
        imu_ss, bus_ss, *trk_ss = np.random.SeedSequence(seed).spawn(2 + len(TRACKER_NAMES))
        self.start = int(profile.run.start_met)
        self.motion = Motion.from_profile(profile.motion, self.start)
        self.imu = Ssiru(profile, self.motion, imu_ss)
        self.bus = BusController(profile.bus, np.random.default_rng(bus_ss))
        sections = {"ast1": profile.trackers.ast1, "ast2": profile.trackers.ast2}
        self.trackers = [StarTracker(name, sections[name], self.motion, self.start, np.random.default_rng(ss))
                         for name, ss in zip(TRACKER_NAMES, trk_ss) if sections[name].enabled]
        self.buffer = _Buffer()
        self.rel_misalignment = relative_misalignment_arcsec(profile.trackers.ast1.misalignment_arcsec,
                                                             profile.trackers.ast2.misalignment_arcsec)
        pre = self.bus.pulls(self.start - 1, 1)      # the frame before start_met: its last read
        self._cover(pre.met[-1])
        self.prev_index = int(self.bus.read(pre.met[-1:], self.buffer.put, self.buffer.first)[0])

    def _cover(self, until_met: float) -> None:
        """Generate messages until one is put after until_met."""
        while not len(self.buffer.put) or self.buffer.put[-1] <= until_met:
            last = self.buffer.put[-1] if len(self.buffer.put) else float(self.imu.sample_met(self.imu.next_index))
            n = max(PULLS_PER_FRAME, int((until_met - last) * 101) + 10)
            self.buffer.extend(self.imu.messages(self.imu.next_index, n))

    def chunk(self, first_second: int, seconds: int) -> Iterator[MajorFrame]:
        pulls = self.bus.pulls(first_second, seconds)
        self._cover(pulls.met[-1])
        buf = self.buffer
        index = self.bus.read(pulls.met, buf.put, buf.first)
        if index[0] < buf.first:
            raise RuntimeError("a pull found the IMU buffer empty")
        prev = np.concatenate([[self.prev_index], index[:-1]])
        seq = (pulls.second - self.start) * PULLS_PER_FRAME + pulls.k - 1
        trk = _tracker_deliveries([t.until(pulls.nominal[-1] + SLOT_TOLERANCE_S) for t in self.trackers],
                                  pulls.nominal)
        for i in range(seconds):
            rows = slice(i * PULLS_PER_FRAME, (i + 1) * PULLS_PER_FRAME)
            here = [x for x in trk if rows.start <= x[0] < rows.stop]
            yield MajorFrame(int(pulls.second[rows.start]), self._events(pulls, rows, index, seq, here),
                             self._truth(pulls, rows, index, prev, seq, here))
        self.prev_index = int(index[-1])
        buf.keep_from(self.prev_index)

    def _events(self, pulls: Pulls, rows: slice, index, seq, trk) -> list[BusEvent]:
        buf, events, t = self.buffer, [], 0
        for r in range(rows.start, rows.stop):
            met = float(pulls.met[r])
            events.append(BusEvent(met, ImuPull(int(seq[r]), float(pulls.met_read[r]),
                                                buf.data[index[r] - buf.first])))
            while t < len(trk) and trk[t][0] == r:      # tracker messages follow their pull
                _, b, j = trk[t]
                events.append(BusEvent(met, b.message(j), b.name))
                t += 1
        return events

    def _truth(self, pulls: Pulls, rows: slice, index, prev, seq, trk) -> SecondTruth:
        buf, second = self.buffer, int(pulls.second[rows.start])
        msgs = np.arange(prev[rows.start] + 1, index[rows.stop - 1] + 1)
        m_rows = msgs - buf.first
        pull_idx = index[rows]
        pos = np.minimum(np.searchsorted(pull_idx, msgs, side="left"), len(pull_idx) - 1)
        read_by = np.where(pull_idx[pos] == msgs, seq[rows][pos], -1)
        sample = buf.sample[m_rows]
        att_met = second + np.arange(1, 11) / 10.0
        att_q = self.motion.attitude(att_met).as_quat()
        last = index[rows.stop - 1] - buf.first
        return SecondTruth(
            second=second, pull_seq=seq[rows], pull_met=pulls.met[rows], pull_index=pull_idx,
            pull_stale=pull_idx == prev[rows], pull_skipped=np.maximum(pull_idx - prev[rows] - 1, 0),
            msg_index=msgs, msg_time_tag=np.mod(buf.count[m_rows], TIME_TAG_MODULUS),
            msg_sample_met=sample, msg_put_met=buf.put[m_rows], msg_read_by=read_by,
            msg_body_angle=self.motion.body_angle(sample).reshape(-1, 3),
            msg_imu_clock=buf.count[m_rows] / IMU_COUNTS_PER_S, messages_in_second=len(msgs),
            trk_name=[b.name for _, b, _ in trk],
            trk_epoch_met=np.array([b.epoch_met[j] for _, b, j in trk], float),
            trk_tag_met=np.array([b.tag_met[j] for _, b, j in trk], float),
            trk_q_true=np.array([b.q_true[j] for _, b, j in trk], float).reshape(-1, 4),
            trk_valid=np.array([b.valid[j] for _, b, j in trk], bool),
            att_met=att_met, att_q=np.where(att_q[:, 3:] < 0, -att_q, att_q),
            att_rate=self.motion.body_rate(att_met),
            gyro_bias_deg_h=buf.bias[last],
            bias_body_deg_h=self._body_bias(buf.bias[last], buf.sample[last]),
            ast2_rel_misalignment_arcsec=self.rel_misalignment.copy())

    def _body_bias(self, gyro_bias_deg_h: np.ndarray, met: float) -> np.ndarray:
        g = self.imu.gyros
        return body_bias_deg_h(gyro_bias_deg_h, g.axes, self._working(met), g.output_scale(self.motion.body_rate(met)[0]))

    def _working(self, met: float) -> np.ndarray:
        """Gyros whose output follows the rate at met (dead or stuck ones do not until their failure ends)."""
        use = np.ones(4, bool)
        for f in self.imu.gyros.failures:
            if f.mode in ("dead", "stuck") and f.met <= met < f.end_met:
                use[f.gyro] = False
        return use


def _tracker_deliveries(batches: list[TrackerBatch], nominal: np.ndarray) -> list[tuple[int, TrackerBatch, int]]:
    """(pull row, batch, row in batch), in bus order. The trackers are synchronised with the bus
    schedule: a message goes with the first scheduled pull at/after its tag (jitter aside)."""
    out = [(int(r), n, b, j) for n, b in enumerate(batches)
           for j, r in enumerate(np.searchsorted(nominal, b.tag_met - SLOT_TOLERANCE_S, side="left"))]
    return [(r, b, j) for r, _, b, j in sorted(out, key=lambda x: (x[0], x[1], x[3]))]
