"""One run's conversation with the FSW over the link: handshake, major frames, stop.

Virtual clock: lockstep. A major frame's events go out back to back, then SYNC(n), then the
harness reads the uplink until ACK(n), so no frame is lost however fast both sides run.
Realtime clock: every event leaves at its MET on the wall clock (time.perf_counter); the uplink
is read while waiting, and ACK(n) is never waited for before the next frame (the FSW cannot slow
the bus). Every frame is recorded as it crosses, with MET, IMU clock seconds and wall time.
"""
from __future__ import annotations

import math
import time

import numpy as np

from harness.fsw_process import FswProcess
from harness.links import DownlinkFaults, HarnessLink
from harness.recorder import RunRecorder
from icd.framing import Frame
from icd.messages import (READY_SECOND, Ack, FswAttitude, FswAttitudeCov, FswSample, FswSecond, Hello,
                          ImuPull, Message, Stop, Sync,
                          TrackerMessage, TRACKER_CAN_IDS)

POLL_S = 0.05            # longest single wait, so a dead FSW is noticed quickly
UPLINK_TOPICS = {Hello: "/fsw/hello", FswSample: "/fsw/sample", FswSecond: "/fsw/second", Ack: "/fsw/ack",
                 FswAttitude: "/fsw/attitude", FswAttitudeCov: "/fsw/attitude_cov"}


class Broken(Exception):
    """The run cannot go on: kind is "fsw_crash", "link_dead" or "interrupted" (recorded as an event)."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


def downlink_topic(message: Message, tracker: str | None) -> str:
    if isinstance(message, ImuPull):
        return "/bus/imu_pull"
    if isinstance(message, TrackerMessage):
        return f"/bus/{tracker or 'ast1'}"
    return "/harness/" + type(message).NAME.lower()


class ImuTime:
    """IMU clock seconds at a MET: the scenario's clock if it exposes one, else the truth's
    (sample MET, IMU clock) pairs of the current second, extended linearly (the clock is smooth)."""

    def __init__(self, scenario) -> None:
        clock = getattr(scenario, "clock", None) or getattr(scenario, "imu_clock", None)
        self._tau = clock.tau if clock is not None and hasattr(clock, "tau") else None
        self._met = np.array([0.0, 1.0])
        self._imu = np.array([math.nan, math.nan])

    def update(self, truth) -> None:
        if self._tau is None and len(truth.msg_sample_met) >= 2:
            self._met = np.asarray(truth.msg_sample_met, float)
            self._imu = np.asarray(truth.msg_imu_clock, float)

    def at(self, met: np.ndarray | float) -> np.ndarray:
        met = np.asarray(met, float)
        if self._tau is not None:
            return np.asarray(self._tau(met), float)
        slope = (self._imu[-1] - self._imu[0]) / (self._met[-1] - self._met[0])
        return self._imu[0] + (met - self._met[0]) * slope if np.isfinite(slope) else met * math.nan


class LinkSession:
    """The harness end of the FSW protocol for one run; records everything it sends and hears."""

    def __init__(self, link: HarnessLink, recorder: RunRecorder, faults: DownlinkFaults,
                 fsw: FswProcess | None, scenario, clock: str, ack_timeout_s: float,
                 ready_timeout_s: float) -> None:
        if clock not in ("virtual", "realtime"):
            raise ValueError(f"unknown clock {clock!r}: expected virtual or realtime")
        self.link, self.recorder, self.faults, self.fsw = link, recorder, faults, fsw
        self.realtime = clock == "realtime"
        self.ack_timeout_s, self.ready_timeout_s = ack_timeout_s, ready_timeout_s
        self.imu_time = ImuTime(scenario)
        self.met = float(scenario.profile.run.start_met) if hasattr(scenario, "profile") else 0.0
        self.acked: set[int] = set()
        self.hello: Hello | None = None
        self.sync_wall: dict[int, float] = {}    # realtime: second -> wall time SYNC(n) went out
        self._wall0 = self._met0 = None
        self.interrupted = ""                    # set by a signal handler: stop at the next safe point

    # --- phases -----------------------------------------------------------------------
    def handshake(self) -> None:
        """Hello then ACK(READY) from the FSW (an external FSW may be slow to appear)."""
        self._wait_for(lambda: self.hello is not None and READY_SECOND in self.acked,
                       self.ready_timeout_s, "Hello and ACK(READY)")
        self.recorder.event("fsw_ready", self.met, name=self.hello.name.rstrip(b"\0").decode("ascii", "replace"))

    def second(self, frame) -> None:
        self.imu_time.update(frame.truth)
        self.recorder.truth(frame.truth)
        events = sorted(frame.events, key=lambda e: e.met)
        if self.realtime:
            self._paced_events(events)
        else:                             # lockstep: the whole second in one write
            self._send_batch([(e.message, e.tracker, e.met) for e in events])
        sync_met = max(float(frame.second + 1), self.met)
        self._send(Sync(frame.second), None, sync_met)
        if self.realtime:
            self.sync_wall[frame.second] = time.perf_counter()
            self._check_overdue_acks()
        else:
            self._wait_for(lambda: frame.second in self.acked, self.ack_timeout_s, f"ACK({frame.second})")
        self.recorder.flush()

    def stop(self, last_second: int) -> None:
        self._send(Stop(last_second), None, self.met)
        if self.realtime:
            self.sync_wall.setdefault(last_second, time.perf_counter())
        self._wait_for(lambda: last_second in self.acked, self.ack_timeout_s, f"ACK({last_second}) to STOP")
        self.recorder.event("stopped", self.met, second=last_second)

    # --- downlink -----------------------------------------------------------------------
    def _send(self, message: Message, tracker: str | None, met: float) -> None:
        self._send_batch([(message, tracker, met)])

    def _send_batch(self, items: list[tuple[Message, str | None, float]]) -> None:
        """Encode, inject faults, send in one go, then record each frame as it crossed."""
        self._check_interrupted()
        encode, apply = self.link.endpoint.framing.encode, self.faults.apply
        outs = [apply(m, encode(m, TRACKER_CAN_IDS[t] if t else None)) for m, t, _ in items]
        sent = [o.frame for out in outs for o in out if o.sent]
        if sent:
            self.link.send(sent)
        wall = time.time()
        mets = np.array([met for _, _, met in items])
        for (message, tracker, met), tau, out in zip(items, self.imu_time.at(mets).tolist(), outs):
            for o in out:
                self.recorder.frame("down", self.link.kind, o.frame, met, tau, wall, fault=o.fault)
            self.recorder.message(downlink_topic(message, tracker), message, met)
        if items:
            self.met = items[-1][2]

    def _paced_events(self, events) -> None:
        if self._wall0 is None:
            self._wall0, self._met0 = time.perf_counter(), events[0].met if events else self.met
        for event in events:
            target = self._wall0 + (event.met - self._met0)
            self._pump_until(target)
            lag = time.perf_counter() - target
            self._send(event.message, event.tracker, event.met)
            if isinstance(event.message, ImuPull):
                self.recorder.pacing(event.met, lag, math.nan)

    # --- uplink -------------------------------------------------------------------------
    def _uplink_met(self) -> float:
        if self.realtime and self._wall0 is not None:
            return self._met0 + (time.perf_counter() - self._wall0)
        return self.met

    def _pump(self, timeout: float) -> None:
        """Read and record whatever the FSW sent within timeout; a dead FSW breaks the run."""
        self._check_interrupted()
        received = self.link.endpoint.recv_with_frames(timeout)
        if received:
            met, wall = self._uplink_met(), time.time()
            tau = float(self.imu_time.at(met))
            for frame, messages in received:
                self._record_up(frame, messages, met, tau, wall)
        elif self.fsw is not None and self.fsw.poll() is not None:
            self._pump_tail()
            raise self._crash()

    def _record_up(self, frame: Frame, messages: list[Message], met: float, tau: float, wall: float) -> None:
        self.recorder.frame("up", self.link.kind, frame, met, tau, wall)
        for message in messages:
            self.recorder.message(UPLINK_TOPICS.get(type(message), "/fsw/other"), message, met)
            if isinstance(message, Ack):
                self._on_ack(message.second)
            elif isinstance(message, Hello):
                self.hello = message

    def _on_ack(self, second: int) -> None:
        self.acked.add(second)
        sent = self.sync_wall.pop(second, None)
        if sent is not None:
            self.recorder.pacing(self._uplink_met(), math.nan, time.perf_counter() - sent)

    def _pump_tail(self) -> None:
        """After the FSW exited: record what it still had in flight."""
        for _ in range(3):
            received = self.link.endpoint.recv_with_frames(0.02)
            met, wall = self._uplink_met(), time.time()
            for frame, messages in received:
                self._record_up(frame, messages, met, float(self.imu_time.at(met)), wall)

    def _pump_until(self, target_wall: float) -> None:
        while (left := target_wall - time.perf_counter()) > 0:
            self._pump(min(left, POLL_S))

    def _wait_for(self, done, timeout_s: float, what: str) -> None:
        deadline = time.perf_counter() + timeout_s
        while not done():
            left = deadline - time.perf_counter()
            if left <= 0:
                raise self._dead(what, timeout_s)
            self._pump(min(left, POLL_S))

    def _check_overdue_acks(self) -> None:
        now = time.perf_counter()
        for second, sent in self.sync_wall.items():
            if now - sent > self.ack_timeout_s:
                raise self._dead(f"ACK({second})", self.ack_timeout_s)

    # --- breakage -------------------------------------------------------------------------
    def _crash(self) -> Broken:
        code = self.fsw.poll()
        self.recorder.event("fsw_crash", self._uplink_met(), exit_code=code, stderr=self.fsw.stderr_tail())
        return Broken("fsw_crash", f"FSW exited with code {code} at MET {self._uplink_met():.3f}")

    def _check_interrupted(self) -> None:
        if self.interrupted:
            self.recorder.event("interrupted", self._uplink_met(), signal=self.interrupted)
            raise Broken("interrupted", f"interrupted by {self.interrupted} at MET {self._uplink_met():.3f}")

    def _dead(self, what: str, timeout_s: float) -> Broken:
        self.recorder.event("link_dead", self._uplink_met(), waiting_for=what, timeout_s=timeout_s)
        return Broken("link_dead", f"no {what} from the FSW within {timeout_s:g} s")
