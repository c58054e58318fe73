"""The scenario's engine: device state across chunks, and one chunk of seconds as flat arrays.

A chunk holds every pull, IMU message, tracker message and 10 Hz attitude point of CHUNK_S
seconds, with per-second bounds; harness.scenario slices it into MajorFrames. Messages in second
n are those put in its windows, (pull (n-1, 100), pull (n, 100)]: read by its pulls or skipped.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from devices.bus import PULLS_PER_FRAME, BusController
from devices.motion import Motion
from devices.ssiru import ImuBatch, Ssiru
from devices.star_tracker import StarTracker, TrackerBatch
from icd.bulk import message_dtype
from icd.messages import IMU_COUNTS_PER_S, TIME_TAG_MODULUS, ImuMessage, TrackerMessage

from harness.dispersions import LoadedGyroCalibration, relative_misalignment_arcsec
from harness.profile import Profile

SLOT_TOLERANCE_S = 1e-6   # a tracker tag equal to a scheduled pull (to rounding) goes with that pull
TRACKER_NAMES = ("ast1", "ast2")
ATTITUDE_HZ = 10
RAD_S_TO_DEG_H = 180.0 / np.pi * 3600.0


@dataclass
class Chunk:
    pull_seq: np.ndarray
    pull_met: np.ndarray          # true MET
    pull_met_read: np.ndarray     # as the flight computer reads it
    pull_index: np.ndarray
    pull_stale: np.ndarray
    pull_skipped: np.ndarray
    imu_read: np.ndarray          # ImuMessage record read by each pull
    pull_bounds: np.ndarray       # (seconds + 1,) row offsets per second
    msg_index: np.ndarray
    msg_time_tag: np.ndarray
    msg_sample_met: np.ndarray
    msg_put_met: np.ndarray
    msg_read_by: np.ndarray
    msg_body_angle: np.ndarray
    msg_imu_clock: np.ndarray
    msg_bounds: np.ndarray
    tracker_records: np.ndarray   # bus order
    tracker_kind: np.ndarray      # 0 AST1, 1 AST2
    tracker_after: np.ndarray     # pull row (in the chunk) each follows
    tracker_epoch: np.ndarray
    tracker_q_true: np.ndarray
    tracker_valid: np.ndarray
    tracker_bounds: np.ndarray
    att_met: np.ndarray           # 10 per second
    att_q: np.ndarray
    att_rate: np.ndarray
    gyro_bias_deg_h: np.ndarray   # (seconds, 4) at each second's last message read
    bias_body_deg_h: np.ndarray   # (seconds, 3)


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
        self.records = np.concatenate([x.records for x in b]) if b else np.zeros(0, message_dtype(ImuMessage))

    def extend(self, batch: ImuBatch) -> None:
        self.batches.append(batch)
        self._join()

    def keep_from(self, index: int) -> None:
        self.batches = [x for x in self.batches if x.index[-1] >= index]
        self._join()


def no_trackers() -> dict[str, np.ndarray]:
    return {"tracker_records": np.zeros(0, message_dtype(TrackerMessage)), "tracker_kind": np.zeros(0, np.int64),
            "tracker_after": np.zeros(0, np.int64), "tracker_epoch": np.zeros(0), "tracker_q_true": np.zeros((0, 4)),
            "tracker_valid": np.zeros(0, bool)}


@lru_cache(maxsize=64)
def _body_solver(axes_bytes: bytes, mask_key: int) -> np.ndarray | None:
    """Least-squares map (3, 4) from gyro biases to the body bias for one set of working gyros."""
    axes = np.frombuffer(axes_bytes).reshape(4, 3)
    use = np.array([bool(mask_key >> i & 1) for i in range(4)])
    if use.sum() < 3:
        return None
    solver = np.zeros((3, 4))
    solver[:, use] = np.linalg.pinv(axes[use])
    return solver


class ChunkGenerator:
    """Device state of one pass through the scenario."""

    def __init__(self, profile: Profile, seed: int, motion=None) -> None:
        """motion: the truth the devices read (default the profile's scripted Motion). With another
        one (the closed loop's dynamics) the S-SIRU's values are left for fill_values() to set,
        once the truth they sample has been integrated."""
        imu_ss, bus_ss, *trk_ss = np.random.SeedSequence(seed).spawn(2 + len(TRACKER_NAMES))
        self.start = int(profile.run.start_met)
        self.lazy = motion is not None
        self.motion = Motion.from_profile(profile.motion, self.start) if motion is None else motion
        self.imu = Ssiru(profile, self.motion, imu_ss)
        self.bus = BusController(profile.bus, np.random.default_rng(bus_ss))
        sections = {"ast1": profile.trackers.ast1, "ast2": profile.trackers.ast2}
        self.trackers = [(k, StarTracker(name, sections[name], self.motion, self.start, np.random.default_rng(ss)))
                         for k, (name, ss) in enumerate(zip(TRACKER_NAMES, trk_ss)) if sections[name].enabled]
        self.buffer = _Buffer()
        self.calibration = LoadedGyroCalibration.from_fsw_params(profile.fsw_params)
        self.rel_misalignment = relative_misalignment_arcsec(profile.trackers.ast1.misalignment_arcsec,
                                                             profile.trackers.ast2.misalignment_arcsec)
        pre = self.bus.pulls(self.start - 1, 1)      # the frame before start_met: its last read
        self._cover(pre.met[-1])
        self.prev_index = int(self.bus.read(pre.met[-1:], self.buffer.put, self.buffer.first)[0])
        self.valued = self.buffer.first - 1          # the last message whose values are set
        if self.lazy:
            self.fill_values(self.prev_index)

    def _cover(self, until_met: float) -> None:
        """Generate messages until one is put after until_met."""
        while not len(self.buffer.put) or self.buffer.put[-1] <= until_met:
            last = self.buffer.put[-1] if len(self.buffer.put) else float(self.imu.sample_met(self.imu.next_index))
            n = max(PULLS_PER_FRAME, int((until_met - last) * 101) + 10)
            make = self.imu.timing if self.lazy else self.imu.messages
            self.buffer.extend(make(self.imu.next_index, n))

    def fill_values(self, last_index: int) -> None:
        """Closed loop: the S-SIRU values of every message up to last_index, in order."""
        if last_index <= self.valued:
            return
        buf = self.buffer
        for batch in buf.batches:
            a, b = max(self.valued + 1, int(batch.index[0])), min(last_index, int(batch.index[-1]))
            if a <= b:
                rows = slice(a - int(batch.index[0]), b - int(batch.index[0]) + 1)
                self.imu.fill(batch, rows)
                buf.records[a - buf.first:b - buf.first + 1] = batch.records[rows]
                buf.bias[a - buf.first:b - buf.first + 1] = batch.bias_deg_h[rows]
        self.valued = last_index

    def read(self, first_second: int, seconds: int):
        """The chunk's pulls and the message each reads (timing only: no truth needed)."""
        pulls = self.bus.pulls(first_second, seconds)
        self._cover(pulls.met[-1])
        index = self.bus.read(pulls.met, self.buffer.put, self.buffer.first)
        if index[0] < self.buffer.first:
            raise RuntimeError("a pull found the IMU buffer empty")
        return pulls, index

    def chunk(self, first_second: int, seconds: int, read=None, trackers: dict | None = None) -> Chunk:
        """The chunk's arrays; `read` the result of read() and `trackers` those of cycle_trackers()
        when the closed loop generated them cycle by cycle."""
        pulls, index = self.read(first_second, seconds) if read is None else read
        buf = self.buffer
        if self.lazy:
            self.fill_values(int(index[-1]))
        prev = np.concatenate([[self.prev_index], index[:-1]])
        seq = (pulls.second - self.start) * PULLS_PER_FRAME + pulls.k - 1
        ends = index[PULLS_PER_FRAME - 1::PULLS_PER_FRAME]              # last message read per second
        msgs = np.arange(self.prev_index + 1, index[-1] + 1)
        m_rows = msgs - buf.first
        pos = np.minimum(np.searchsorted(index, msgs, side="left"), len(index) - 1)
        att_met = (np.repeat(np.arange(first_second, first_second + seconds), ATTITUDE_HZ)
                   + np.tile(np.arange(1, ATTITUDE_HZ + 1), seconds) / ATTITUDE_HZ)
        att_q = self.motion.attitude(att_met).as_quat()
        att_rate = self.motion.body_rate(att_met)      # right after: the closed loop's truth has them cached
        last = ends - buf.first
        bias = buf.bias[last]
        trk = self._trackers(pulls.nominal) if trackers is None else trackers
        out = Chunk(
            pull_seq=seq, pull_met=pulls.met, pull_met_read=pulls.met_read, pull_index=index,
            pull_stale=index == prev, pull_skipped=np.maximum(index - prev - 1, 0),
            imu_read=buf.records[index - buf.first], pull_bounds=PULLS_PER_FRAME * np.arange(seconds + 1),
            msg_index=msgs, msg_time_tag=np.mod(buf.count[m_rows], TIME_TAG_MODULUS),
            msg_sample_met=buf.sample[m_rows], msg_put_met=buf.put[m_rows],
            msg_read_by=np.where(index[pos] == msgs, seq[pos], -1),
            msg_body_angle=self.motion.body_angle(buf.sample[m_rows]).reshape(-1, 3),
            msg_imu_clock=buf.count[m_rows] / IMU_COUNTS_PER_S,
            msg_bounds=np.concatenate([[0], ends - self.prev_index]),
            **trk, tracker_bounds=np.searchsorted(trk["tracker_after"], PULLS_PER_FRAME * np.arange(seconds + 1)),
            att_met=att_met, att_q=np.where(att_q[:, 3:] < 0, -att_q, att_q), att_rate=att_rate,
            gyro_bias_deg_h=bias, bias_body_deg_h=self._body_bias(bias, buf.sample[last]))
        self.prev_index = int(index[-1])
        buf.keep_from(self.prev_index)
        return out

    def cycle_trackers(self, nominal: np.ndarray, first_row: int) -> dict[str, np.ndarray]:
        """The tracker messages going with the pulls scheduled at `nominal` (rows first_row...)."""
        last = float(nominal[-1]) + SLOT_TOLERANCE_S
        due = [(k, t) for k, t in self.trackers if t.next_tag_met() <= last]
        if not due:
            return no_trackers()
        # only the trackers due: the others' until() would give empty batches (and draw nothing)
        out = self._trackers(nominal, due)
        out["tracker_after"] = out["tracker_after"] + first_row
        return out

    def _trackers(self, nominal: np.ndarray, trackers: list | None = None) -> dict[str, np.ndarray]:
        """Tracker messages of the chunk in bus order. The trackers are synchronised with the bus
        schedule: a message goes with the first scheduled pull at/after its tag (jitter aside)."""
        batches: list[tuple[int, TrackerBatch]] = [(k, t.until(nominal[-1] + SLOT_TOLERANCE_S))
                                                   for k, t in (self.trackers if trackers is None else trackers)]
        if len(batches) == 1:         # one tracker (a closed-loop cycle): its tags increase, so in bus order already
            (k, b), = batches
            return {"tracker_records": b.records(), "tracker_kind": np.full(len(b.seq), k),
                    "tracker_after": np.searchsorted(nominal, b.tag_met - SLOT_TOLERANCE_S, side="left"),
                    "tracker_epoch": b.epoch_met, "tracker_q_true": b.q_true.reshape(-1, 4), "tracker_valid": b.valid}
        after = np.concatenate([np.searchsorted(nominal, b.tag_met - SLOT_TOLERANCE_S, side="left")
                                for _, b in batches] or [np.zeros(0, np.int64)])
        kind = np.concatenate([np.full(len(b.seq), k) for k, b in batches] or [np.zeros(0, np.int64)])
        order = np.lexsort((kind, after))                     # by pull row, then tracker (stable within)
        cat = lambda name: np.concatenate([getattr(b, name) for _, b in batches]) if batches else None  # noqa: E731
        if not batches:
            return no_trackers()
        return {"tracker_records": np.concatenate([b.records() for _, b in batches])[order],
                "tracker_kind": kind[order], "tracker_after": after[order], "tracker_epoch": cat("epoch_met")[order],
                "tracker_q_true": cat("q_true")[order].reshape(-1, 4), "tracker_valid": cat("valid")[order]}

    def _body_bias(self, gyro_bias_deg_h: np.ndarray, met: np.ndarray) -> np.ndarray:
        """(seconds, 3): the bias the FSW's body rate shows at each second's body rate, given the
        calibration it was loaded with: the true gyro outputs (true axes and scales, biases added)
        divided by ITS scales and solved on ITS axes for the gyros working then, minus the true rate.
        Calibrated, that is the true biases over the gyro scales on the true axes
        (harness.dispersions.body_bias_deg_h); uncalibrated, the calibration error times the rate
        adds to it, which is what its filter converges to."""
        g, cal = self.imu.gyros, self.calibration
        rate = self.motion.body_rate(met) * RAD_S_TO_DEG_H
        along = rate @ g.axes.T
        sensed = (1.0 + g.sf + g.asf * np.sign(along)) * along + gyro_bias_deg_h
        unscaled = sensed / (1.0 + cal.sf + cal.asf * np.sign(sensed))
        keys = self._working(met) @ (1 << np.arange(4))
        out = np.full((len(met), 3), np.nan)
        axes = np.ascontiguousarray(cal.axes, float).tobytes()
        for key in np.unique(keys):
            solver = _body_solver(axes, int(key))
            if solver is not None:
                rows = keys == key
                out[rows] = unscaled[rows] @ solver.T - rate[rows]
        return out

    def _working(self, met: np.ndarray) -> np.ndarray:
        """(n, 4): gyros whose output follows the rate (dead or stuck ones do not until their failure ends)."""
        use = np.ones((len(met), 4), bool)
        for f in self.imu.gyros.failures:
            if f.mode in ("dead", "stuck"):
                use[(f.met <= met) & (met < f.end_met), f.gyro] = False
        return use
