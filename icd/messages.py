"""The bench's message catalogue: one layout table per message, one struct codec for all.

Every message is little-endian and ends with a CRC-16/CCITT-FALSE (init 0xFFFF) over the
bytes before it, so corruption is caught end to end whatever the link framing does.
The same tables generate the DBC file (icd/dbc.py) and are described in docs/ICD.md.
"""
from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, fields
from operator import attrgetter
from typing import ClassVar

from icd.errors import HilError

# FSW_ATTITUDE status (bits: 4 IMU good, 2 tracker valid, 1 tracker used) and flags
ATT_STATUS_GOOD = 7              # IMU and tracker good (the paper's 7)
ATT_STATUS_TRACKER_REJECTED = 6  # IMU good, tracker rejected by the chi-square test (the paper's 6)
ATT_STATUS_IMU_ONLY = 4          # IMU good, no valid tracker measurement
ATT_STATUS_TRACKER_ONLY = 3      # gyro data lost: tracker-only mode
ATT_STATUS_NO_DATA = 0
ATT_RESET = 0x01                 # the filter was reset this second
ATT_TRACKER_ONLY = 0x02          # tracker-only mode this second

# --- S-SIRU constants (documented in docs/ICD.md) ---------------------------------------
IMU_COUNTS_PER_S = 250_000          # time-tag clock
IMU_COUNTS_PER_MESSAGE = 2_500      # one message every 10 ms of IMU time
TIME_TAG_MODULUS = 1 << 16          # 16-bit time tag wraps every 0.262144 s
COUNTER_MODULUS = 1 << 16           # gyro-angle and dV counters are 16-bit and wrap
GYRO_LSB_RAD = 0.05 / 206_264.806   # 0.05 arcsec per count: wraps every 0.91 deg
ACCEL_LSB_M_S = 1.0e-5              # 10 um/s per count: wraps every 0.655 m/s
QUATERNION_LSB = 1.0 / (1 << 30)    # tracker quaternion components, signed 32-bit
IMU_NOMINAL_LATENCY_S = 0.0005      # sample -> put, nominal (the put jitter adds to it)
TRACKER_NOMINAL_LATENCY_S = 0.1     # measurement epoch -> time tag
TRACKER_COV_LSB_RAD2 = (1e-12, 1e-12, 1e-11)  # nominal covariance coding x, y (cross-boresight), z
SUN_ANGLE_LSB_RAD = 3.141592653589793 * (128.0 / 2**14) / 180.0   # 14-bit over +/-64 deg
CONTROL_HZ = 50                     # control cycles per second: two pulls each
READY_SECOND = 0xFFFF_FFFF          # ACK.second value that announces a started FSW

# IMU status bits
GYRO_VALID_BITS = (0x01, 0x02, 0x04, 0x08)      # gyro A..D
ACCEL_VALID_BITS = (0x10, 0x20, 0x40, 0x80)     # accelerometer A..D
MODE_PPSM_B = 0x01                              # 0: PPSM A powers the IMU, 1: PPSM B
MODE_BIT_OK = 0x02                              # built-in test passed

# tracker status bits
TRACKER_VALID = 0x01

# FSW_SAMPLE flag bits
SAMPLE_NEW = 0x01        # the pull delivered a message not seen before
SAMPLE_STALE = 0x02      # the pull repeated the previous message
SAMPLE_SKIPPED = 0x04    # at least one message was missed before this one (n_skipped says how many)
SAMPLE_REJECTED = 0x08   # the FSW's own checks rejected this sample
SAMPLE_RATE_VALID = 0x10  # rate[] holds a rate
SAMPLE_TAG_VALID = 0x20   # time_tag holds a time tag


class CorruptMessage(HilError, ValueError):
    """A message whose length, CRC or identifier does not check."""


def crc16(data: bytes) -> int:
    return binascii.crc_hqx(data, 0xFFFF)


_CRC = struct.Struct("<H")


def _field_slices(values: tuple[Field, ...]):
    """(start, end) of each field's values in the unpacked tuple; end None for a single value."""
    at = 0
    for f in values:
        yield at, (at + f.count if f.count > 1 else None)
        at += f.count


@dataclass(frozen=True)
class Field:
    """One field of a layout: struct code, repeat count, physical scale and unit (for the DBC)."""
    name: str
    code: str
    count: int = 1
    scale: float = 1.0
    unit: str = ""
    doc: str = ""


class Message:
    """Base of all messages: subclasses declare NAME, CAN_ID and LAYOUT (a tuple of Field)."""
    NAME: ClassVar[str]
    CAN_ID: ClassVar[int]
    LAYOUT: ClassVar[tuple[Field, ...]]
    _struct: ClassVar[struct.Struct]
    _values: ClassVar[tuple[Field, ...]]

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "LAYOUT" in cls.__dict__:
            codes = "".join(f.code if f.code.endswith(("s", "x")) else f.code * f.count for f in cls.LAYOUT)
            cls._struct = struct.Struct("<" + codes + "H")
            cls._body = struct.Struct("<" + codes)
            cls._values = tuple(f for f in cls.LAYOUT if f.code != "x")
            getter = attrgetter(*(f.name for f in cls._values))
            cls._getter = getter if len(cls._values) > 1 else staticmethod(lambda m: (getter(m),))
            cls._array_at = tuple(i for i, f in reversed(list(enumerate(cls._values))) if f.count > 1)
            cls._slices = tuple(_field_slices(cls._values))

    @classmethod
    def size(cls) -> int:
        """Encoded length in bytes, CRC included."""
        return cls._struct.size

    def encode(self) -> bytes:
        values = self._getter(self)
        if self._array_at:                     # array fields spliced in place, last first
            values = list(values)
            for i in self._array_at:
                values[i:i + 1] = values[i]
        body = self._body.pack(*values)
        return body + _CRC.pack(crc16(body))

    @classmethod
    def decode(cls, data: bytes):
        if len(data) != cls.size():
            raise CorruptMessage(f"{cls.NAME}: {len(data)} bytes, expected {cls.size()}")
        crc = int.from_bytes(data[-2:], "little")
        if crc16(data[:-2]) != crc:
            raise CorruptMessage(f"{cls.NAME}: CRC {crc:#06x} != {crc16(data[:-2]):#06x}")
        flat = cls._struct.unpack(data)
        return cls(*[flat[at] if array is None else flat[at:array] for at, array in cls._slices])

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


# --- device messages ------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class ImuMessage(Message):
    """What the S-SIRU puts in its output buffer every 2,500 counts of its own clock."""
    seq: int
    status: int
    mode: int
    time_tag: int
    gyro: tuple[int, int, int, int]
    accel: tuple[int, int, int, int]

    NAME = "SSIRU_IMU"
    CAN_ID = 0x0F0   # never sent alone: carried inside IMU_PULL
    LAYOUT = (
        Field("seq", "B", doc="rolling message counter, +1 per put"),
        Field("status", "B", doc="bits 0-3 gyro A-D valid, bits 4-7 accelerometer A-D valid"),
        Field("mode", "B", doc="bit 0 PPSM B (0 = PPSM A), bit 1 built-in test passed"),
        Field("spare", "x"),
        Field("time_tag", "H", unit="count", doc="IMU clock at sampling, 250,000 counts/s, mod 65,536"),
        Field("gyro", "H", 4, GYRO_LSB_RAD, "rad", "accumulated angle counters A-D, mod 65,536"),
        Field("accel", "H", 4, ACCEL_LSB_M_S, "m/s", "accumulated dV counters A-D, mod 65,536"),
    )


@dataclass(frozen=True, slots=True)
class ImuPull(Message):
    """The bus controller's read of the IMU buffer at one minor-frame pull, with its MET."""
    pull_seq: int
    met: float
    imu: bytes

    NAME = "IMU_PULL"
    CAN_ID = 0x100
    LAYOUT = (
        Field("pull_seq", "I", doc="pull counter since the start of the run"),
        Field("met", "d", unit="s", doc="spacecraft clock (MET) at the pull"),
        Field("imu", "24s", doc="the S-SIRU message read from the buffer, as the IMU put it"),
    )

    @property
    def imu_message(self) -> ImuMessage:
        return ImuMessage.decode(self.imu)


@dataclass(frozen=True, slots=True)
class TrackerMessage(Message):
    """A-STR attitude: inertial-to-body quaternion (nominal optical alignment applied)."""
    seq: int
    status: int
    tag_met: float
    q: tuple[int, int, int, int]
    cov: tuple[int, int, int]

    NAME = "AST"
    CAN_ID = 0x110   # AST1; AST2 is CAN_ID + 1 (see TRACKER_CAN_IDS)
    LAYOUT = (
        Field("seq", "B", doc="rolling message counter"),
        Field("status", "B", doc="bit 0 valid"),
        Field("tag_met", "d", unit="s", doc="tracker time tag (MET); the measurement epoch is earlier by the latency"),
        Field("q", "i", 4, QUATERNION_LSB, "", "quaternion x, y, z, w (scalar last, Hamilton)"),
        Field("cov", "H", 3, 1.0, "count", "covariance diagonal x, y, z in tracker axes, raw counts"),
    )


TRACKER_CAN_IDS = {"ast1": 0x110, "ast2": 0x111}


@dataclass(frozen=True, slots=True)
class SunSensorMessage(Message):
    """The digital Sun sensor head's two slit angles, read once per control cycle (closed loop)."""
    seq: int
    status: int
    alpha: int
    beta: int

    NAME = "SUN_SENSOR"
    CAN_ID = 0x120
    LAYOUT = (
        Field("seq", "B", doc="rolling message counter"),
        Field("status", "B", doc="bit 0 valid: Sun in front of the head and within its field of view"),
        Field("alpha", "h", 1, SUN_ANGLE_LSB_RAD, "rad", "atan2(s_x, s_z) in head axes (boresight +Z_S)"),
        Field("beta", "h", 1, SUN_ANGLE_LSB_RAD, "rad", "atan2(s_y, s_z) in head axes"),
    )


@dataclass(frozen=True, slots=True)
class WheelTach(Message):
    """The four wheel tachometers, read once per control cycle (closed loop)."""
    seq: int
    count: tuple[int, int, int, int]
    speed: tuple[float, float, float, float]

    NAME = "WHEEL_TACH"
    CAN_ID = 0x130
    LAYOUT = (
        Field("seq", "B", doc="rolling message counter"),
        Field("spare", "x"),
        Field("count", "H", 4, 1.0, "count", "wrapping pulse counters, wheels 1-4"),
        Field("speed", "f", 4, 1.0, "rad/s", "speed from the pulses since the last reading, relative to the body"),
    )


# ground commands (GROUND_CMD.opcode; docs/ICD.md 3.6)
CMD_BIAS_ESTIMATION = 1     # arg[0] 0: off (the estimate is zeroed and held), 1: on
CMD_MODE = 2                # arg[0] a MODE_* value
CMD_TCM = 3                 # arg[0] target dV (m/s) along the thrust axis, arg[1] longest burn (s)
MODE_EA = 0                 # Earth acquisition: Sun axis on the Sun sensor, spin about it at the command
MODE_INERTIAL = 1           # hold the attitude estimate at its value when the mode was entered
MODE_TCM = 2                # inertial hold while the thrusters burn to the dV target


@dataclass(frozen=True, slots=True)
class GroundCommand(Message):
    """A command from the ground, delivered on the bus before the control cycle it is due in."""
    seq: int
    opcode: int
    met: float
    arg: tuple[float, float, float]

    NAME = "GROUND_CMD"
    CAN_ID = 0x150
    LAYOUT = (
        Field("seq", "H", doc="command counter since the start of the run"),
        Field("opcode", "B", doc="CMD_*: 1 bias estimation on/off, 2 mode, 3 TCM start"),
        Field("spare", "x"),
        Field("met", "d", unit="s", doc="MET at which the command is due"),
        Field("arg", "f", 3, 1.0, "", "arguments of the opcode"),
    )


# --- harness control ------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Sync(Message):
    """End of a major frame: the FSW runs its 1 Hz path, publishes, then answers ACK."""
    second: int
    NAME = "SYNC"
    CAN_ID = 0x7F0
    LAYOUT = (Field("second", "I", doc="the major frame (integer MET second) that just ended"),)


@dataclass(frozen=True, slots=True)
class Cycle(Message):
    """End of a 50 Hz control cycle (closed loop): the FSW runs its control task on what the cycle
    brought and answers THRUSTER_CMD (if any) then WHEEL_CMD for the same cycle."""
    second: int
    cycle: int
    NAME = "CYCLE"
    CAN_ID = 0x7F4
    LAYOUT = (Field("second", "I", doc="major frame"),
              Field("cycle", "B", doc="control cycle 0-49: pulls 2 cycle + 1 and 2 cycle + 2 of the frame"))


@dataclass(frozen=True, slots=True)
class Stop(Message):
    """End of the run: the FSW answers ACK(second) and exits 0."""
    second: int
    NAME = "STOP"
    CAN_ID = 0x7F3
    LAYOUT = (Field("second", "I", doc="last major frame of the run"),)


# --- FSW outputs ----------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Ack(Message):
    """The FSW has published everything for this second (or, with READY_SECOND, has started)."""
    second: int
    NAME = "ACK"
    CAN_ID = 0x7F1
    LAYOUT = (Field("second", "I", doc="major frame acknowledged; 0xFFFFFFFF = FSW ready"),)


@dataclass(frozen=True, slots=True)
class Hello(Message):
    """Sent once by the FSW right after it opens the link: who it is."""
    name: bytes
    NAME = "HELLO"
    CAN_ID = 0x7F2
    LAYOUT = (Field("name", "24s", doc="FSW name and version, ASCII, NUL padded"),)


@dataclass(frozen=True, slots=True)
class FswSample(Message):
    """One per pull: the 50 Hz path's rate and the time tag of the message that pull read."""
    pull_seq: int
    flags: int
    n_skipped: int
    time_tag: float
    dt: float
    rate: tuple[float, float, float]

    NAME = "FSW_SAMPLE"
    CAN_ID = 0x200
    LAYOUT = (
        Field("pull_seq", "I", doc="pull this sample answers"),
        Field("flags", "B", doc="SAMPLE_* bits: new, stale, skipped, rejected, rate valid, tag valid"),
        Field("n_skipped", "B", doc="messages missed before this one"),
        Field("time_tag", "d", unit="s", doc="FSW's MET of the message's sampling instant"),
        Field("dt", "f", unit="s", doc="time step the rate was computed over"),
        Field("rate", "f", 3, 1.0, "rad/s", "body rate x, y, z"),
    )


@dataclass(frozen=True, slots=True)
class FswSecond(Message):
    """One per major frame: the 1 Hz path's view of the IMU interface."""
    second: int
    messages: int
    status: int
    stale: int
    skipped: int
    rejected: int
    frames_corrupted: int
    frames_lost: int
    drift_ppm: float
    drift_period: float

    NAME = "FSW_SECOND"
    CAN_ID = 0x210
    LAYOUT = (
        Field("second", "I", doc="major frame"),
        Field("messages", "B", doc="IMU messages put during the second, from the time tags"),
        Field("status", "B", doc="FSW status bits (FSW-specific, documented in docs/ICD.md)"),
        Field("stale", "I", doc="stale pulls since start"),
        Field("skipped", "I", doc="skipped messages since start"),
        Field("rejected", "I", doc="samples rejected by the FSW's checks since start"),
        Field("frames_corrupted", "I", doc="frames or messages that failed their checks since start"),
        Field("frames_lost", "I", doc="pulls or tracker messages missing from the sequence since start"),
        Field("drift_ppm", "f", unit="ppm", doc="estimated IMU clock rate error (NaN if none)"),
        Field("drift_period", "f", unit="s", doc="estimated clock drift period (NaN if none)"),
    )


@dataclass(frozen=True, slots=True)
class FswAttitude(Message):
    """One per major frame from the 1 Hz attitude task: the estimate at the end of the second."""
    second: int
    status: int
    flags: int
    accepted: int
    rejected: int
    epoch: float
    q: tuple[int, int, int, int]
    rate: tuple[float, float, float]
    bias: tuple[float, float, float]

    NAME = "FSW_ATTITUDE"
    CAN_ID = 0x220
    LAYOUT = (
        Field("second", "I", doc="major frame"),
        Field("status", "B", doc="ATT_STATUS_*: 7 IMU and tracker good, 6 tracker rejected (chi-square)"),
        Field("flags", "B", doc="ATT_* bits: filter reset this second, tracker-only mode"),
        Field("accepted", "B", doc="tracker measurements accepted this second"),
        Field("rejected", "B", doc="tracker measurements rejected by the gate this second"),
        Field("epoch", "d", unit="s", doc="MET the estimate applies to"),
        Field("q", "i", 4, QUATERNION_LSB, "", "attitude q_BI x, y, z, w (scalar last, Hamilton)"),
        Field("rate", "f", 3, 1.0, "rad/s", "body rate estimate x, y, z"),
        Field("bias", "f", 3, 1.0, "deg/h", "gyro bias estimate, body axes x, y, z"),
    )


@dataclass(frozen=True, slots=True)
class FswAttitudeCov(Message):
    """One per major frame after FSW_ATTITUDE: covariance, innovation and alignment estimate."""
    second: int
    cov: tuple[float, float, float, float, float, float]
    innovation: tuple[float, float, float]
    chi2: float
    misalignment: tuple[float, float, float]

    NAME = "FSW_ATT_COV"
    CAN_ID = 0x221
    LAYOUT = (
        Field("second", "I", doc="major frame"),
        Field("cov", "f", 6, 1.0, "", "covariance diagonal: attitude error x, y, z (rad^2), bias x, y, z ((deg/h)^2)"),
        Field("innovation", "f", 3, 1.0, "rad", "latest tracker innovation, body axes (NaN if none)"),
        Field("chi2", "f", doc="its chi-square value (NaN if none)"),
        Field("misalignment", "f", 3, 1.0, "arcsec", "AST2-vs-AST1 misalignment estimate, AST2 axes (NaN if none)"),
    )


@dataclass(frozen=True, slots=True)
class WheelCommand(Message):
    """The control task's answer to CYCLE: motor torques held over the next control cycle."""
    second: int
    cycle: int
    mode: int
    torque: tuple[float, float, float, float]

    NAME = "WHEEL_CMD"
    CAN_ID = 0x300
    LAYOUT = (
        Field("second", "I", doc="major frame of the CYCLE answered"),
        Field("cycle", "B", doc="control cycle answered"),
        Field("mode", "B", doc="MODE_* the command was computed in"),
        Field("torque", "f", 4, 1.0, "N m", "motor torque of wheels 1-4 over the next cycle"),
    )


@dataclass(frozen=True, slots=True)
class ThrusterCommand(Message):
    """Thruster on-times for the next control cycle, sent before that cycle's WHEEL_CMD."""
    second: int
    cycle: int
    on_time: tuple[float, float, float, float]

    NAME = "THRUSTER_CMD"
    CAN_ID = 0x301
    LAYOUT = (
        Field("second", "I", doc="major frame of the CYCLE answered"),
        Field("cycle", "B", doc="control cycle answered"),
        Field("spare", "x"),
        Field("on_time", "f", 4, 1.0, "s", "on-time of thrusters 1-4 from the next cycle's start (0.02: full cycle)"),
    )


@dataclass(frozen=True, slots=True)
class FswControl(Message):
    """One per major frame from the control task (closed loop): what it believed and commanded."""
    second: int
    mode: int
    flags: int
    rate: tuple[float, float, float]
    sun: tuple[float, float, float]
    dv: float
    cutoff_met: float

    NAME = "FSW_CONTROL"
    CAN_ID = 0x230
    LAYOUT = (
        Field("second", "I", doc="major frame"),
        Field("mode", "B", doc="MODE_* at the end of the second"),
        Field("flags", "B", doc="CONTROL_* bits: bias estimation on, burn active, burn cut off, Sun valid"),
        Field("rate", "f", 3, 1.0, "rad/s", "mean over the second of the rate the controller held: 50 Hz rate - bias estimate"),
        Field("sun", "f", 3, 1.0, "", "the last valid body Sun vector from the Sun sensor (NaN if none)"),
        Field("dv", "f", 1, 1.0, "m/s", "accelerometer dV integrated along the thrust axis since the burn started"),
        Field("cutoff_met", "d", unit="s", doc="MET of the cycle whose end the burn was cut off at (NaN if none)"),
    )


# FSW_CONTROL.flags
CONTROL_BIAS_ESTIMATION = 0x01
CONTROL_BURNING = 0x02
CONTROL_CUT_OFF = 0x04
CONTROL_SUN_VALID = 0x08

DOWNLINK = (ImuPull, TrackerMessage, SunSensorMessage, WheelTach, GroundCommand, Sync, Cycle, Stop)
UPLINK = (Ack, Hello, FswSample, FswSecond, FswAttitude, FswAttitudeCov, FswControl, WheelCommand, ThrusterCommand)
ALL_MESSAGES = DOWNLINK + UPLINK


def message_types_by_id() -> dict[int, type[Message]]:
    """CAN id -> message class, with both tracker ids mapped to TrackerMessage."""
    table = {cls.CAN_ID: cls for cls in ALL_MESSAGES}
    table.update({can_id: TrackerMessage for can_id in TRACKER_CAN_IDS.values()})
    return table
