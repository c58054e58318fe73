"""The FSW process runtime: the link protocol around a FlightSoftware (docs/ARCHITECTURE.md).

Hello + Ack(READY), then per major frame: pulls and tracker messages in, Sync(n) out as the
second's FswSamples, FswSecond(n), the build's extra messages (the 1 Hz attitude task's
FswAttitude and FswAttitudeCov) and Ack(n); Stop(n) -> Ack(n), exit 0. The link may deliver
several seconds at once: each is processed, in order, at its Sync, and the uplink of all of them
goes out in one send, in order (the harness attributes uplink to the oldest open second). The runtime
also does the link bookkeeping every build shares (fsw_under_test.link). A link silent for
SILENCE_LIMIT_S ends the process with a non-zero status.
"""
from __future__ import annotations

import gc
import json
import math
import os
import sys
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from fsw_under_test.link import LinkBook
from icd.bulk import crc_fill, decode_records, encode_records
from icd.framing import Received
from icd.messages import (CMD_BIAS_ESTIMATION, READY_SECOND, TRACKER_CAN_IDS, Ack, Cycle, FswAttitude, FswSample,
                          FswSecond, GroundCommand, Hello, ImuPull, Message, Stop, SunSensorMessage, Sync,
                          TrackerMessage, WheelTach)
from icd.transport import Endpoint, open_endpoint_from_env

SILENCE_LIMIT_S = 30.0
POLL_S = 0.5
TRACKER_BY_ID = {can_id: name for name, can_id in TRACKER_CAN_IDS.items()}
TRACKER_IDS = frozenset(TRACKER_BY_ID)

# FswSecond.status bits of the bench's builds (docs/ICD.md describes them for foreign FSWs)
STATUS_IMU_OK = 0x01        # at least one body rate computed this second
STATUS_CLOCK_MODEL = 0x02   # time tags from the drift-period model (Build 4.9), not mid-window
STATUS_ALIGNED = 0x04       # this second counted 99 or 101 messages: clock frames nearly aligned


@dataclass
class SecondReport:
    samples: np.ndarray       # FswSample records (icd.bulk), one per pull; the runtime sets the CRCs
    messages: int
    status: int
    stale: int
    skipped: int
    rejected: int
    drift_ppm: float = math.nan
    drift_period: float = math.nan
    extra: list[Message] = field(default_factory=list)   # sent after FswSecond, before Ack


class FlightSoftware(ABC):
    name: str = "fsw"
    control = None          # the 50 Hz control task (fsw_under_test.control.ControlTask) in closed-loop runs
    attitude = None         # the 1 Hz attitude task (fsw_under_test.attitude_task.AttitudeTask), if any

    def on_command(self, command: GroundCommand) -> None:
        """A ground command: to the control task, and bias estimation on/off to the attitude filter."""
        if self.control is not None:
            self.control.command(command)
        if command.opcode == CMD_BIAS_ESTIMATION and self.attitude is not None:
            self.attitude.set_bias_estimation(bool(command.arg[0]))

    @abstractmethod
    def on_second(self, second: int, pulls: np.ndarray, trackers: np.ndarray,
                  tracker_names: Sequence[str]) -> SecondReport:
        """One major frame: its ImuPull records (bus order, duplicates dropped, embedded S-SIRU
        messages checked) and its TrackerMessage records with the name ("ast1"/"ast2") of each."""


def fsw_params(env=os.environ) -> dict:
    """Flight parameters from HIL_FSW_PARAMS (a JSON object), {} when unset."""
    text = env.get("HIL_FSW_PARAMS") or "{}"
    params = json.loads(text)
    if not isinstance(params, dict):
        raise ValueError("HIL_FSW_PARAMS must be a JSON object")
    return params


class Runtime:
    """Collects each major frame's messages, hands them to the FSW at Sync and publishes its report.
    The uplink of every second one delivery completes goes out in one send, in order."""

    def __init__(self, fsw: FlightSoftware, endpoint: Endpoint):
        self.fsw, self.endpoint = fsw, endpoint
        self.book = LinkBook()
        self._pulls: list[bytes] = []
        self._trackers: list[bytes] = []
        self._tracker_ids: list[int] = []
        self._up_ids: list[int] = []             # uplink queued until the delivery is handled
        self._up: list[bytes] = []
        self._cycle_from = 0                     # first pull of the control cycle in progress
        self._sun: SunSensorMessage | None = None
        self._tach: WheelTach | None = None

    def start(self) -> None:
        self.endpoint.send_many([Hello.CAN_ID, Ack.CAN_ID],
                                [Hello(self.fsw.name.encode("ascii")[:24]).encode(), Ack(READY_SECOND).encode()])

    def handle_many(self, received: Sequence[tuple[int, bytes]]) -> bool:
        """Process checked messages (CAN id, bytes) in order; True when the run is over (Stop)."""
        ids = np.fromiter((can_id for can_id, _ in received), np.intp, len(received))
        return self.handle_batch(Received(np.zeros(len(ids), np.intp), ids, [data for _, data in received]))

    def handle_batch(self, batch: Received) -> bool:
        """handle_many on a decoder's Received; what it completes is sent once, at the end."""
        try:
            return self._handle(batch.can_id, batch.messages)
        finally:
            if self._up:
                self.endpoint.send_many(self._up_ids, self._up)
                self._up_ids, self._up = [], []

    def _handle(self, ids: np.ndarray, messages: list[bytes]) -> bool:
        """In order: pulls and tracker messages kept, each Sync closes a second, Stop ends the run
        (a plain loop: ~30 ns a message, cheaper than numpy's calls at a second's ~110)."""
        pulls, trackers, tracker_ids = self._pulls, self._trackers, self._tracker_ids
        for can_id, data in zip(ids.tolist(), messages):
            if can_id == ImuPull.CAN_ID:
                pulls.append(data)
            elif can_id in TRACKER_IDS:
                trackers.append(data)
                tracker_ids.append(can_id)
            elif can_id == Cycle.CAN_ID:
                self._cycle(Cycle.decode(data))
            elif can_id == Sync.CAN_ID:
                self._second(Sync.decode(data).second)
                pulls, trackers, tracker_ids = self._pulls, self._trackers, self._tracker_ids
            elif can_id == SunSensorMessage.CAN_ID:
                self._sun = SunSensorMessage.decode(data)
            elif can_id == WheelTach.CAN_ID:
                self._tach = WheelTach.decode(data)
            elif can_id == GroundCommand.CAN_ID:
                self.fsw.on_command(GroundCommand.decode(data))
            elif can_id == Stop.CAN_ID:
                self._queue([Ack.CAN_ID], [Ack(Stop.decode(data).second).encode()])
                return True
        return False

    def _cycle(self, cycle: Cycle) -> None:
        """The control task on the cycle's pulls, Sun sensor and tachometers (an FSW without one answers nothing)."""
        control, pulls = self.fsw.control, self._pulls[self._cycle_from:]
        self._cycle_from = len(self._pulls)
        if control is not None:
            out = control.cycle(cycle.second, cycle.cycle, pulls, self._sun, self._tach)
            self._queue([m.CAN_ID for m in out], [m.encode() for m in out])
        self._sun = self._tach = None

    def _second(self, second: int) -> None:
        report = self.fsw.on_second(second, *self._inputs())
        self._cycle_from = 0
        control = self.fsw.control
        if control is not None and control.active:      # closed loop: a CYCLE has been answered
            for m in report.extra:
                if isinstance(m, FswAttitude):
                    control.attitude(m)
            report.extra.append(control.second(second))
        self._publish(second, report)

    def _inputs(self) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """The collected frame's pulls, tracker messages and tracker names, bookkept."""
        pulls = self.book.pulls(self._pulls)
        ids = self._tracker_ids
        trackers = decode_records(TrackerMessage, self._trackers)
        keep = self.book.trackers(ids, trackers["seq"].tolist())
        self._pulls, self._trackers, self._tracker_ids = [], [], []
        return pulls, trackers[np.array(keep, bool)], [TRACKER_BY_ID[i] for i, k in zip(ids, keep) if k]

    def _publish(self, second: int, report: SecondReport) -> None:
        """Queue the second's whole uplink: samples, FswSecond, extras, Ack."""
        status = FswSecond(second=second, messages=min(max(report.messages, 0), 255), status=report.status,
                           stale=report.stale, skipped=report.skipped, rejected=report.rejected,
                           frames_corrupted=self.endpoint.corrupted + self.book.embedded_corrupt,
                           frames_lost=self.book.lost, drift_ppm=report.drift_ppm, drift_period=report.drift_period)
        tail = [status, *report.extra, Ack(second)]
        self._queue([FswSample.CAN_ID] * len(report.samples) + [m.CAN_ID for m in tail],
                    encode_records(crc_fill(report.samples)) + [m.encode() for m in tail])

    def _queue(self, ids: list[int], messages: list[bytes]) -> None:
        self._up_ids += ids
        self._up += messages


def serve(fsw: FlightSoftware, endpoint: Endpoint | None = None) -> int:
    """Run the FSW protocol until Stop (returns 0) or a silent link (returns 2). The silence limit
    is SILENCE_LIMIT_S unless HIL_FSW_PARAMS sets "link_silence_s"."""
    silence_limit = float(fsw_params().get("link_silence_s", SILENCE_LIMIT_S))
    endpoint = open_endpoint_from_env() if endpoint is None else endpoint
    runtime = Runtime(fsw, endpoint)
    runtime.start()
    gc.collect()
    gc.freeze()     # the imports and setup live to the end: full collections need not re-scan them
    last_heard = time.monotonic()
    try:
        while True:
            received = endpoint.recv_batch(min(POLL_S, silence_limit))
            now = time.monotonic()
            if len(received):
                last_heard = now
            elif now - last_heard > silence_limit:
                print(f"{fsw.name}: link silent for {silence_limit:g} s, giving up", file=sys.stderr)
                return 2
            if runtime.handle_batch(received):
                return 0
    finally:
        endpoint.close()


def main(fsw: FlightSoftware) -> None:
    """Module entry point: serve, and turn link configuration errors into a one-line message."""
    try:
        code = serve(fsw)
    except (ValueError, OSError) as exc:
        print(f"{fsw.name}: {exc}", file=sys.stderr)
        code = 2
    sys.exit(code)
