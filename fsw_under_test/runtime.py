"""The FSW process runtime: the link protocol around a FlightSoftware (docs/ARCHITECTURE.md).

Hello + Ack(READY), then per major frame: pulls and tracker messages in, Sync(n) out as the
second's FswSamples, FswSecond(n), the build's extra messages (the 1 Hz attitude task's
FswAttitude and FswAttitudeCov) and Ack(n); Stop(n) -> Ack(n), exit 0. The runtime also does
the link bookkeeping every build shares: duplicates dropped, sequence gaps and failed checks
counted. A link silent for SILENCE_LIMIT_S ends the process with a non-zero status.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from icd.messages import (READY_SECOND, TRACKER_CAN_IDS, Ack, CorruptMessage, FswSample, FswSecond,
                          Hello, ImuMessage, ImuPull, Message, Stop, Sync, TrackerMessage)
from icd.transport import Endpoint, open_endpoint_from_env

SILENCE_LIMIT_S = 30.0
POLL_S = 0.5
TRACKER_BY_ID = {can_id: name for name, can_id in TRACKER_CAN_IDS.items()}

# FswSecond.status bits of the bench's builds (docs/ICD.md describes them for foreign FSWs)
STATUS_IMU_OK = 0x01        # at least one body rate computed this second
STATUS_CLOCK_MODEL = 0x02   # time tags from the drift-period model (Build 4.9), not mid-window
STATUS_ALIGNED = 0x04       # this second counted 99 or 101 messages: clock frames nearly aligned


@dataclass
class SecondReport:
    samples: list[FswSample]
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

    @abstractmethod
    def on_pull(self, pull: ImuPull, imu: ImuMessage) -> None: ...

    def on_tracker(self, tracker: str, msg: TrackerMessage) -> None:
        """'ast1' / 'ast2'; builds without an attitude filter ignore trackers."""

    @abstractmethod
    def end_of_second(self, second: int) -> SecondReport: ...


def fsw_params(env=os.environ) -> dict:
    """Flight parameters from HIL_FSW_PARAMS (a JSON object), {} when unset."""
    text = env.get("HIL_FSW_PARAMS") or "{}"
    params = json.loads(text)
    if not isinstance(params, dict):
        raise ValueError("HIL_FSW_PARAMS must be a JSON object")
    return params


@dataclass
class LinkBook:
    """Sequence bookkeeping: duplicates dropped, gaps counted as lost frames."""
    last_pull_seq: int | None = None
    last_tracker_seq: dict[str, int] = field(default_factory=dict)
    lost: int = 0
    embedded_corrupt: int = 0

    def accept_pull(self, pull_seq: int) -> bool:
        last = self.last_pull_seq
        if last is not None and pull_seq <= last:
            return False                      # a duplicate (or a late copy): already processed
        if last is not None:
            self.lost += pull_seq - last - 1
        self.last_pull_seq = pull_seq
        return True

    def accept_tracker(self, tracker: str, seq: int) -> bool:
        last = self.last_tracker_seq.get(tracker)
        if last is not None and seq == last:
            return False
        if last is not None:
            self.lost += (seq - last - 1) % 256
        self.last_tracker_seq[tracker] = seq
        return True


class Runtime:
    """Dispatches received messages to the FSW and publishes its reports."""

    def __init__(self, fsw: FlightSoftware, endpoint: Endpoint):
        self.fsw, self.endpoint = fsw, endpoint
        self.book = LinkBook()

    def start(self) -> None:
        self.endpoint.send(Hello(self.fsw.name.encode("ascii")[:24]))
        self.endpoint.send(Ack(READY_SECOND))

    def handle(self, can_id: int, msg: Message) -> bool:
        """Process one message; True when the run is over (Stop)."""
        if isinstance(msg, ImuPull):
            self._pull(msg)
        elif isinstance(msg, TrackerMessage):
            self._tracker(can_id, msg)
        elif isinstance(msg, Sync):
            self._publish(msg.second)
        elif isinstance(msg, Stop):
            self.endpoint.send(Ack(msg.second))
            return True
        return False

    def _pull(self, pull: ImuPull) -> None:
        if not self.book.accept_pull(pull.pull_seq):
            return
        try:
            imu = pull.imu_message
        except CorruptMessage:
            self.book.embedded_corrupt += 1
            return
        self.fsw.on_pull(pull, imu)

    def _tracker(self, can_id: int, msg: TrackerMessage) -> None:
        tracker = TRACKER_BY_ID.get(can_id)
        if tracker is not None and self.book.accept_tracker(tracker, msg.seq):
            self.fsw.on_tracker(tracker, msg)

    def _publish(self, second: int) -> None:
        report = self.fsw.end_of_second(second)
        for sample in report.samples:
            self.endpoint.send(sample)
        self.endpoint.send(FswSecond(
            second=second, messages=min(max(report.messages, 0), 255), status=report.status,
            stale=report.stale, skipped=report.skipped, rejected=report.rejected,
            frames_corrupted=self.endpoint.corrupted + self.book.embedded_corrupt,
            frames_lost=self.book.lost, drift_ppm=report.drift_ppm, drift_period=report.drift_period))
        for msg in report.extra:
            self.endpoint.send(msg)
        self.endpoint.send(Ack(second))


def serve(fsw: FlightSoftware, endpoint: Endpoint | None = None) -> int:
    """Run the FSW protocol until Stop (returns 0) or a silent link (returns 2). The silence limit
    is SILENCE_LIMIT_S unless HIL_FSW_PARAMS sets "link_silence_s"."""
    silence_limit = float(fsw_params().get("link_silence_s", SILENCE_LIMIT_S))
    endpoint = open_endpoint_from_env() if endpoint is None else endpoint
    runtime = Runtime(fsw, endpoint)
    runtime.start()
    last_heard = time.monotonic()
    try:
        while True:
            received = endpoint.recv_tagged(min(POLL_S, silence_limit))
            now = time.monotonic()
            if received:
                last_heard = now
            elif now - last_heard > silence_limit:
                print(f"{fsw.name}: link silent for {silence_limit:g} s, giving up", file=sys.stderr)
                return 2
            for can_id, msg in received:
                if runtime.handle(can_id, msg):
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
