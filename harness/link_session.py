"""One run's conversation with the FSW over the link: handshake, major frames, stop.

Virtual clock: a pipelined lockstep. A major frame's downlink goes out in one batch, SYNC(n) last;
up to `window` frames may be in flight before the harness waits for the oldest ACK, so
the harness prepares and sends the next seconds while the FSW works on earlier ones. The FSW
sees the same bytes in the same order whatever the window (its answers cannot change the
downlink of an open-loop run), so runs stay deterministic; window = 1 is plain lockstep, the
unit a closed loop will shrink to one control cycle.
Realtime clock: every message leaves at its MET on the wall clock (time.perf_counter); the uplink
is read while waiting, and ACKs are never waited for (the FSW cannot slow the bus).
Uplink frames belong to the oldest frame not yet acknowledged; ACK(n) closes frame n, which is
then written (harness.recording) and handed to `on_record` (the live scorer).
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from harness.fsw_process import FswProcess
from harness.links import FAULT_CODES, DownlinkFaults, HarnessLink
from harness.recording import Frames, RunRecorder, SecondRecord
from harness.recording.layout import MESSAGE_TOPICS, PACING
from harness.scenario import MajorFrame
from icd.bulk import decode_records
from icd.framing import SERIAL_DELIMITER
from icd.messages import (CONTROL_HZ, READY_SECOND, TRACKER_CAN_IDS, Ack, FswSample, Hello, ImuPull, Stop, Sync,
                          ThrusterCommand, WheelCommand, message_types_by_id)

POLL_S = 0.05            # longest single wait, so a dead FSW is noticed quickly
UPLINK_LIMIT_BYTES = 1 << 18   # per major frame: ~60x a normal second's uplink; more is a babbling FSW
SERIAL_PARTIAL_LIMIT = 1 << 12  # serial bytes without a delimiter kept as one chunk before cutting
TRACKER_BY_ID = {can_id: name for name, can_id in TRACKER_CAN_IDS.items()}
TYPES = message_types_by_id()
BULK_UP = frozenset((FswSample.CAN_ID, WheelCommand.CAN_ID, ThrusterCommand.CAN_ID))   # collected as records, not one by one
COMMAND_MARGIN_S = 0.002       # realtime: a command must arrive this long before the next cycle's first pull


class Broken(Exception):
    """The run cannot go on: kind is "fsw_crash", "fsw_babbling", "link_dead" or "interrupted" (recorded
    as an event)."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


class _FrameLog:
    """Frames of one direction as they cross, with the MET and wall time of each, until the major
    frame closes."""

    def __init__(self) -> None:
        self.ids: list[int] = []
        self.data: list[bytes] = []
        self.met: list[float] = []
        self.wall: list[float] = []
        self.fault: list[int] | None = None          # None: no fault injected in this log

    def add(self, ids: list[int], data: list[bytes], met: float | list[float], wall: float,
            fault: list[int] | None = None) -> None:
        if fault is not None or self.fault is not None:
            self.fault = (self.fault if self.fault is not None else [0] * len(self.data)) + (fault or [0] * len(data))
        self.ids += ids
        self.data += data
        self.met += met if isinstance(met, list) else [met] * len(data)
        self.wall += [wall] * len(data)

    def extend(self, other: "_FrameLog") -> None:
        """Put other's frames first (uplink that arrived while nothing was open)."""
        if other.fault is not None or self.fault is not None:
            self.fault = (other.fault or [0] * len(other.data)) + (self.fault or [0] * len(self.data))
        self.ids, self.data = other.ids + self.ids, other.data + self.data
        self.met, self.wall = other.met + self.met, other.wall + self.wall

    def frames(self, tau) -> Frames:
        met = np.array(self.met, float)
        fault = np.zeros(len(self.data), np.uint8) if self.fault is None else np.array(self.fault, np.uint8)
        return Frames(np.array(self.ids, np.int16), self.data, met, tau(met), np.array(self.wall, float), fault)


@dataclass
class _Open:
    """A frame sent and not yet closed: its record and the links' frames collected so far."""
    record: SecondRecord
    sync_met: float
    sync_wall: float = math.nan
    down: _FrameLog = field(default_factory=_FrameLog)
    up: _FrameLog = field(default_factory=_FrameLog)
    samples: list[bytes] = field(default_factory=list)
    wheel_cmds: list[bytes] = field(default_factory=list)
    thruster_cmds: list[bytes] = field(default_factory=list)
    pacing: list[tuple[float, float, float]] = field(default_factory=list)
    up_bytes: int = 0


class LinkSession:
    """The harness end of the FSW protocol for one run; records everything it sends and hears."""

    def __init__(self, link: HarnessLink, recorder: RunRecorder, faults: DownlinkFaults, fsw: FswProcess | None,
                 imu_clock, start_met: float, clock: str, ack_timeout_s: float, ready_timeout_s: float,
                 window: int = 1, on_record: Callable[[SecondRecord], None] = lambda r: None) -> None:
        if clock not in ("virtual", "realtime"):
            raise ValueError(f"unknown clock {clock!r}: expected virtual or realtime")
        self.link, self.recorder, self.faults, self.fsw = link, recorder, faults, fsw
        self.tau, self.on_record = imu_clock.tau, on_record
        self.realtime, self.window = clock == "realtime", max(1, window) if clock == "virtual" else 1 << 30
        self.ack_timeout_s, self.ready_timeout_s = ack_timeout_s, ready_timeout_s
        self.met = float(start_met)
        loss = faults.faults.link_loss_at_s
        self._link_lost_met = math.inf if loss is None else start_met + loss   # from the first batch sent then
        self.open: deque[_Open] = deque()
        self.hello: Hello | None = None
        self.ready = False
        self.interrupted = ""                    # set by a signal handler: stop at the next safe point
        self._orphans = _Open(SecondRecord(int(start_met) - 1), float(start_met))   # uplink with nothing open
        self._partial = b""                      # serial: bytes of an uplink frame not yet complete
        self._wall0 = self._met0 = None
        self._memory_sampled = 0.0
        self._framing = link.endpoint.framing
        self._decoder = link.endpoint.decoder
        self.wheel_cmd: WheelCommand | None = None         # closed loop: the latest commands heard
        self.thruster_cmd: ThrusterCommand | None = None
        self.late_commands = 0                             # realtime: cycles flown on a held command

    # --- phases -----------------------------------------------------------------------
    def handshake(self) -> None:
        """Hello then ACK(READY) from the FSW (an external FSW may be slow to appear)."""
        self.open.append(self._orphans)
        self._orphans = _Open(SecondRecord(self._orphans.record.second), self.met)
        self._wait_for(lambda: self.ready and self.hello is not None, self.ready_timeout_s, "Hello and ACK(READY)")
        self._close_oldest()          # the preamble record: Hello and ACK(READY)
        name = self.hello.name.rstrip(b"\0").decode("ascii", "replace")
        if self.fsw is not None:
            self.fsw.sample_resources()
        self.recorder.event("fsw_ready", self.met, self._orphans.record.second, name=name,
                            harness_cpu_s=time.process_time(), fsw_cpu_s=None if self.fsw is None else self.fsw.cpu_s)

    def second(self, frame: MajorFrame) -> None:
        """Send one major frame (waiting first while `window` frames are in flight)."""
        if len(self.open) >= self.window:
            self._wait_for(lambda: len(self.open) < self.window, self.ack_timeout_s, f"ACK({frame.second - self.window})")
        record = SecondRecord(frame.second, frame.truth, pulls=frame.pulls,
                              trackers=_trackers_by_name(frame))
        self.open.append(_Open(record, frame.sync_met))
        self._take_orphans()
        if self.realtime:
            self._paced(frame)
            self._send_control(Sync(frame.second), frame.sync_met)
        else:
            self._send_frame(frame)
        self.open[-1].sync_wall = now = time.perf_counter()
        if self.realtime:
            self._check_overdue()
        if self.fsw is not None and now - self._memory_sampled >= 1.0:
            self.fsw.sample_resources()
            self._memory_sampled = now

    def closed_second(self, loop, second: int) -> None:
        """One major frame of a closed-loop run (harness.closed_loop): per control cycle its downlink,
        CYCLE last, then the FSW's WHEEL_CMD for it before the dynamics go on (lockstep; in
        realtime the command must come before the next cycle's first pull, else the last is held)."""
        if self.open:
            self._wait_for(lambda: not self.open, self.ack_timeout_s, f"ACK({second - 1})")
        loop.begin(second)
        self.open.append(_Open(SecondRecord(second), float(second + 1)))
        self._take_orphans()
        for j in range(CONTROL_HZ):
            cycle = loop.cycle(j)
            for met, cmd in cycle.commands:
                self.open[-1].record.messages.append((MESSAGE_TOPICS[type(cmd)], met, cmd))
            if self.realtime:
                self._paced_messages(cycle.ids, cycle.messages, cycle.mets, cycle.data_messages)
            else:
                self._send(cycle.ids, cycle.messages, cycle.mets, faulty=cycle.data_messages)
            loop.after_send()                          # while the FSW works on the cycle
            self._await_command(second, j, cycle.mets[-1])
            wheel, thrust = self.wheel_cmd, self.thruster_cmd
            fresh = lambda m: m is not None and (m.second, m.cycle) == (second, j)   # noqa: E731
            if wheel is not None:
                loop.apply(wheel.torque, thrust.on_time if fresh(thrust) else ())
        frame = loop.end()
        r = self.open[-1].record
        r.truth, r.pulls, r.trackers, r.sun, r.tach = (frame.truth, frame.pulls, _trackers_by_name(frame),
                                                       frame.sun, frame.tach)
        self._send_control(Sync(second), frame.sync_met)
        self.open[-1].sync_wall = time.perf_counter()

    def _await_command(self, second: int, cycle: int, met: float) -> None:
        got = lambda: self.wheel_cmd is not None and (self.wheel_cmd.second, self.wheel_cmd.cycle) >= (second, cycle)  # noqa: E731
        if not self.realtime:
            self._wait_for(got, self.ack_timeout_s, f"WHEEL_CMD({second}, cycle {cycle})")
            return
        deadline = self._wall0 + (met + 0.5 / CONTROL_HZ - COMMAND_MARGIN_S - self._met0)
        while not got() and (left := deadline - time.perf_counter()) > 0:
            self._pump(min(left, POLL_S))
        self.late_commands += not got()

    def _paced_messages(self, ids, messages, mets, faulty: int) -> None:
        if self._wall0 is None:
            self._wall0, self._met0 = time.perf_counter(), float(mets[0])
        for k, (can_id, message, met) in enumerate(zip(ids, messages, mets)):
            target = self._wall0 + (met - self._met0)
            self._pump_until(target)
            lag = time.perf_counter() - target
            self._send([can_id], [message], [met], faulty=int(k < faulty))
            if can_id == ImuPull.CAN_ID:
                self.open[-1].pacing.append((met, lag, math.nan))

    def stop(self, last_second: int) -> None:
        """STOP(last) once every frame is acknowledged; its ACK closes the run's last record."""
        self._wait_for(lambda: not self.open, self.ack_timeout_s, "the last ACKs")
        if self.fsw is not None:
            self.fsw.sample_resources()
        self.open.append(_Open(SecondRecord(last_second + 1), self.met))
        self._take_orphans()
        self._send_control(Stop(last_second), self.met)
        self._wait_for(lambda: not self.open, self.ack_timeout_s, f"ACK({last_second}) to STOP")
        self.recorder.event("stopped", self.met, last_second + 1, second=last_second, harness_cpu_s=time.process_time(),
                            fsw_cpu_s=None if self.fsw is None else self.fsw.cpu_s, late_commands=self.late_commands)

    def finish(self) -> None:
        """Write every frame still open, as far as it got (a crash, a dead link, an interrupt)."""
        if not self.open and (self._orphans.up.data or self._orphans.record.messages):
            self.open.append(_Open(SecondRecord(self._orphans.record.second + 1), self.met))
        if self.open:
            self._take_orphans()
        while self.open:
            self._close_oldest()

    # --- downlink -----------------------------------------------------------------------
    def _send_frame(self, frame: MajorFrame) -> None:
        """The frame's pulls and tracker messages in bus order, then SYNC, in one batch."""
        ids, messages, mets = frame.downlink()
        sync = Sync(frame.second)
        self._send(ids + [Sync.CAN_ID], messages + [sync.encode()], mets + [frame.sync_met], faulty=len(ids))
        self.open[-1].record.messages.append((MESSAGE_TOPICS[Sync], frame.sync_met, sync))

    def _paced(self, frame: MajorFrame) -> None:
        """Realtime: each message at its MET on the wall clock; the lag of each pull is recorded."""
        ids, messages, mets = frame.downlink()
        self._paced_messages(ids, messages, mets, len(ids))

    def _send_control(self, message, met: float) -> None:
        self._send([message.CAN_ID], [message.encode()], [met], faulty=0)
        self.open[-1].record.messages.append((MESSAGE_TOPICS[type(message)], met, message))

    def _send(self, ids: list[int], messages: list[bytes], mets: list[float], faulty: int) -> None:
        """Frame, inject faults (into the first `faulty` messages: data, never control), send in one
        batch, record each frame."""
        self._check_interrupted()
        frame_ids, frames, counts = self._framing.encode_many(ids, messages)
        frame_met = mets if len(counts) == len(frames) else [m for m, n in zip(mets, counts) for _ in range(n)]
        faults = None
        if mets[0] >= self._link_lost_met:       # the profile's link loss: recorded as dropped, not sent
            faults = [FAULT_CODES["drop"]] * len(frames)
        elif faulty and self.faults.active:
            frame_ids, frames, faults, frame_met = self._inject(messages, frame_ids, frames, counts, mets, faulty)
            kept = [k for k, code in enumerate(faults) if code != FAULT_CODES["drop"]]
            self.link.send_many([frame_ids[k] for k in kept], [frames[k] for k in kept])
        else:
            self.link.send_many(frame_ids, frames)
        self.open[-1].down.add(frame_ids, frames, list(frame_met), time.time(), faults)
        self.met = max(self.met, mets[-1])

    def _inject(self, messages, frame_ids, frames, counts, mets, faulty: int):
        """Each of the first `faulty` messages takes its decision (the same on every link); only the
        few faulted ones are realised, the rest pass frame for frame."""
        codes, details = self.faults.decide(faulty)
        out_ids, out_frames, out_codes, out_met, at = [], [], [], [], 0
        for k, (message, n, met) in enumerate(zip(messages, counts, mets)):
            f_ids, f_data = frame_ids[at:at + n], frames[at:at + n]
            if k < faulty and codes[k]:
                f_ids, f_data, f_codes = self.faults.realise(int(codes[k]), int(details[k]), message, f_ids, f_data)
            else:
                f_codes = [0] * n
            out_ids += f_ids
            out_frames += f_data
            out_codes += f_codes
            out_met += [met] * len(f_data)
            at += n
        return out_ids, out_frames, out_codes, out_met

    # --- uplink -------------------------------------------------------------------------
    def _uplink_met(self) -> float:
        if self.realtime and self._wall0 is not None:
            return self._met0 + (time.perf_counter() - self._wall0)
        return self.open[0].sync_met if self.open else self.met

    def _pump(self, timeout: float) -> None:
        """Read and attribute whatever the FSW sent within timeout; a dead FSW breaks the run."""
        self._check_interrupted()
        ids, datas = self.link.endpoint.transport.recv_many(timeout)
        if datas:
            self._receive(ids, datas)
        else:
            self.recorder.tick()
        if not datas and self.fsw is not None and self.fsw.poll() is not None:
            self._pump_tail()
            raise self._crash()

    def _receive(self, ids: list[int], datas: list[bytes]) -> None:
        """Attribute the frames, up to each ACK, to the oldest open frame (ACK(n) closes frame n).
        FSW_SAMPLEs (all but a few messages a second) are only collected, in bulk."""
        wall = time.time()
        if ids and ids[0] < 0:                       # serial: split the byte stream into its frames
            *frames, self._partial = (self._partial + b"".join(datas)).split(SERIAL_DELIMITER)
            datas = [f + SERIAL_DELIMITER for f in frames]
            if len(self._partial) > SERIAL_PARTIAL_LIMIT:          # no delimiter for that long: garbage
                datas.append(self._partial)
                self._partial = b""
            ids = [-1] * len(datas)
        got = self._decoder.feed_batch(ids, datas)
        kinds = got.can_id.tolist()          # a closed-loop cycle brings one or two: lists beat numpy here
        frame_at = message_at = 0
        self._note_commands(kinds, got.messages)
        for i, kind in enumerate(kinds):
            if kind in BULK_UP:
                continue
            k = int(got.frame[i])
            target = self._take(ids, datas, got.messages, kinds, frame_at, k + 1, message_at, i, wall)
            frame_at, message_at = k + 1, i + 1
            self._on_message(target, kind, got.messages[i])
        self._take(ids, datas, got.messages, kinds, frame_at, len(datas), message_at, len(kinds), wall)

    def _note_commands(self, kinds: list[int], messages: list[bytes]) -> None:
        """The latest WHEEL_CMD and THRUSTER_CMD heard (each may come in a read of its own, on CAN):
        what the closed loop waits for."""
        for cls in (ThrusterCommand, WheelCommand):
            if cls.CAN_ID in kinds:
                command = cls.decode(messages[len(kinds) - 1 - kinds[::-1].index(cls.CAN_ID)])
                if cls is WheelCommand:
                    self.wheel_cmd = command
                else:
                    self.thruster_cmd = command

    def _take(self, ids, datas, messages, kinds, f0: int, f1: int, m0: int, m1: int, wall: float) -> _Open:
        """Frames f0:f1 and messages m0:m1 (bulk ones only: FSW_SAMPLE, WHEEL_CMD, THRUSTER_CMD) go to
        the receiving frame (returned)."""
        target = self.open[0] if self.open else self._orphans
        if f1 > f0:
            target.up_bytes += sum(map(len, datas[f0:f1]))
            if target.up_bytes > UPLINK_LIMIT_BYTES:
                raise self._babbling(target)
            target.up.add(ids[f0:f1], datas[f0:f1], self._uplink_met(), wall)
        if m1 > m0:
            if kinds[m0:m1].count(FswSample.CAN_ID) == m1 - m0:
                target.samples += messages[m0:m1]        # the usual block: a second's FSW_SAMPLEs
            else:
                for kind, data in zip(kinds[m0:m1], messages[m0:m1]):
                    (target.samples if kind == FswSample.CAN_ID else
                     target.wheel_cmds if kind == WheelCommand.CAN_ID else target.thruster_cmds).append(data)
        return target

    def _on_message(self, target: _Open, can_id: int, data: bytes) -> None:
        cls = TYPES[can_id]
        message = cls.decode(data)
        target.record.messages.append((MESSAGE_TOPICS.get(cls, "/fsw/other"), self._uplink_met(), message))
        if isinstance(message, Hello):
            self.hello = message
        elif isinstance(message, Ack):
            self._on_ack(target, message.second)

    def _on_ack(self, target: _Open, second: int) -> None:
        """READY ends the handshake (which closes the preamble itself); ACK(n) closes frame n; the
        ACK(last) that answers STOP closes the postamble."""
        if second == READY_SECOND:
            self.ready = True
            return
        if target is self._orphans or not self.open:
            return
        oldest = self.open[0].record
        if second == oldest.second or (oldest.truth is None and second == oldest.second - 1):
            self.open[0].pacing.append((self._uplink_met(), math.nan, time.perf_counter() - self.open[0].sync_wall))
            self._close_oldest()

    def _close_oldest(self) -> None:
        done = self.open.popleft()
        r = done.record
        r.down, r.up = done.down.frames(self.tau), done.up.frames(self.tau)
        r.samples = decode_records(FswSample, done.samples)
        if done.wheel_cmds or done.thruster_cmds:
            r.wheel_cmds = decode_records(WheelCommand, done.wheel_cmds)
            r.thruster_cmds = decode_records(ThrusterCommand, done.thruster_cmds)
        if done.pacing:
            r.pacing = np.array(done.pacing, PACING.dtype)
        self.recorder.write(r)
        self.on_record(r)

    def _take_orphans(self) -> None:
        """Uplink that arrived while no frame was open belongs to the next one."""
        if self._orphans.up.data or self._orphans.record.messages:
            self.open[-1].up.extend(self._orphans.up)
            self.open[-1].samples[:0] = self._orphans.samples
            self.open[-1].wheel_cmds[:0] = self._orphans.wheel_cmds
            self.open[-1].thruster_cmds[:0] = self._orphans.thruster_cmds
            self.open[-1].record.messages[:0] = self._orphans.record.messages
            self._orphans = _Open(SecondRecord(self._orphans.record.second), self.met)

    def _pump_tail(self) -> None:
        """After the FSW exited: record what it still had in flight."""
        for _ in range(3):
            ids, datas = self.link.endpoint.transport.recv_many(0.02)
            if datas:
                self._receive(ids, datas)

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

    def _check_overdue(self) -> None:
        now = time.perf_counter()
        if self.open and now - self.open[0].sync_wall > self.ack_timeout_s:
            raise self._dead(f"ACK({self.open[0].record.second})", self.ack_timeout_s)

    # --- breakage -------------------------------------------------------------------------
    def _event_second(self) -> int:
        return self.open[0].record.second if self.open else self._orphans.record.second

    def _crash(self) -> Broken:
        code = self.fsw.poll()
        self.recorder.event("fsw_crash", self._uplink_met(), self._event_second(), exit_code=code,
                            stderr=self.fsw.stderr_tail())
        return Broken("fsw_crash", f"FSW exited with code {code} at MET {self._uplink_met():.3f}")

    def _babbling(self, target: _Open) -> Broken:
        """Recording stops at the limit (memory and disk stay bounded); the run breaks."""
        second = target.record.second
        self.recorder.event("fsw_babbling", self._uplink_met(), second, limit_bytes=UPLINK_LIMIT_BYTES)
        return Broken("fsw_babbling", f"the FSW sent over {UPLINK_LIMIT_BYTES} bytes in major frame {second}; "
                                      "its uplink is recorded up to that point")

    def _check_interrupted(self) -> None:
        if self.interrupted:
            self.recorder.event("interrupted", self._uplink_met(), self._event_second(), signal=self.interrupted)
            raise Broken("interrupted", f"interrupted by {self.interrupted} at MET {self._uplink_met():.3f}")

    def _dead(self, what: str, timeout_s: float) -> Broken:
        self.recorder.event("link_dead", self._uplink_met(), self._event_second(), waiting_for=what,
                            timeout_s=timeout_s)
        return Broken("link_dead", f"no {what} from the FSW within {timeout_s:g} s")


def _trackers_by_name(frame: MajorFrame) -> dict[str, np.ndarray]:
    return {TRACKER_BY_ID[can_id]: frame.trackers[frame.tracker_ids == can_id]
            for can_id in sorted(set(frame.tracker_ids.tolist()))}
