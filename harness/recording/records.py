"""What one major frame of a run leaves behind: the unit the recorder writes, the reader yields,
and the streaming scorer consumes (the same objects in a live run and in `hil report`)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harness.scenario import SecondTruth
from harness.recording.layout import PACING
from icd.bulk import empty
from icd.messages import FswSample, ImuPull, Message, SunSensorMessage, ThrusterCommand, WheelCommand, WheelTach

FAULTS = ("", "corrupt", "drop", "duplicate", "garbage")   # Frames.fault codes: index in this tuple


@dataclass
class Frames:
    """Link frames of one direction, as they crossed the bus: raw bytes, id (-1 on serial), the
    MET and IMU clock at the crossing, wall time (s since the epoch) and the fault injected."""
    can_id: np.ndarray
    data: list[bytes]
    met: np.ndarray
    imu_clock: np.ndarray
    wall: np.ndarray
    fault: np.ndarray

    @classmethod
    def empty(cls) -> "Frames":
        return cls(np.zeros(0, np.int16), [], np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, np.uint8))

    @classmethod
    def concat(cls, parts: list["Frames"]) -> "Frames":
        parts = [p for p in parts if len(p.data)]
        if not parts:
            return cls.empty()
        return cls(np.concatenate([p.can_id for p in parts]), [d for p in parts for d in p.data],
                   *(np.concatenate([getattr(p, k) for p in parts]) for k in ("met", "imu_clock", "wall", "fault")))

    def __len__(self) -> int:
        return len(self.data)

    def fault_counts(self) -> dict[str, int]:
        counts = np.bincount(self.fault, minlength=len(FAULTS))
        return {name: int(n) for name, n in zip(FAULTS[1:], counts[1:])}


@dataclass
class SecondRecord:
    """One major frame: its truth, the downlink as sent (frames and the messages they carry) and
    the FSW's answer (frames and decoded messages). truth is None for the run's preamble (the
    FSW's Hello and ACK(READY)) and postamble (STOP and its ACK)."""
    second: int
    truth: SecondTruth | None = None
    down: Frames = field(default_factory=Frames.empty)
    up: Frames = field(default_factory=Frames.empty)
    pulls: np.ndarray = field(default_factory=lambda: empty(ImuPull, 0))       # IMU_PULL records sent
    trackers: dict[str, np.ndarray] = field(default_factory=dict)              # "ast1"/"ast2" -> records sent
    samples: np.ndarray = field(default_factory=lambda: empty(FswSample, 0))   # FSW_SAMPLE records received
    # closed loop: the Sun sensor and tachometer readings sent, the FSW's commands received (one per cycle)
    sun: np.ndarray = field(default_factory=lambda: empty(SunSensorMessage, 0))
    tach: np.ndarray = field(default_factory=lambda: empty(WheelTach, 0))
    wheel_cmds: np.ndarray = field(default_factory=lambda: empty(WheelCommand, 0))
    thruster_cmds: np.ndarray = field(default_factory=lambda: empty(ThrusterCommand, 0))
    messages: list[tuple[str, float, Message]] = field(default_factory=list)   # (topic, MET, message): the rest
    pacing: np.ndarray = field(default_factory=lambda: np.zeros(0, PACING.dtype))  # wall lag / FSW latency rows

    def of_type(self, cls: type[Message]) -> list[Message]:
        return [m for _, _, m in self.messages if isinstance(m, cls)]
