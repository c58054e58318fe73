"""The topics of a run recording and how each is encoded (docs/RECORDING.md lists them).

Bulk (one record block per major frame, harness.recording.blocks): the frames of each direction,
the IMU_PULL, AST1/AST2 and FSW_SAMPLE messages as icd.bulk records (their wire layout), and the
truth tables. Low-rate (one JSON row per message, Foxglove opens them): every other ICD message,
/truth/second and /run/events.
"""
from __future__ import annotations

import numpy as np

from harness.recording.blocks import BlockLayout
from icd.bulk import message_dtype
from icd.messages import (Ack, FswAttitude, FswAttitudeCov, FswControl, FswSample, FswSecond, GroundCommand, Hello,
                          ImuPull, Stop, SunSensorMessage, Sync, ThrusterCommand, TrackerMessage, WheelCommand, WheelTach)

FRAME_DOCS = {"can_id": "CAN arbitration id; -1 on serial", "length": "frame bytes",
              "met": "MET when the frame crossed the bus", "imu_clock": "IMU clock then (unwrapped)",
              "wall": "wall clock, s since the Unix epoch", "fault": "0 none, 1 corrupt, 2 drop, 3 duplicate, 4 garbage",
              "data": "raw frame bytes as they crossed (serial: COBS frame with its 0x00)"}
FRAMES = BlockLayout(
    "hil.bus.Frames",
    np.dtype([("can_id", "<i2"), ("length", "<u2"), ("met", "<f8"), ("imu_clock", "<f8"), ("wall", "<f8"),
              ("fault", "u1")]),
    bytes_field="data", units={"met": "s", "imu_clock": "s", "wall": "s", "length": "byte"}, docs=FRAME_DOCS,
    doc="every link frame of one direction in one major frame, in crossing order")


def message_block(cls) -> BlockLayout:
    docs = {f.name: f.doc for f in cls.LAYOUT}
    units = {f.name: f.unit for f in cls.LAYOUT if f.unit}
    return BlockLayout(f"hil.icd.{cls.NAME}", message_dtype(cls), units=units, docs=docs,
                       doc=f"{cls.NAME} messages of one major frame, in the ICD's byte layout (docs/ICD.md), CRC last")


TRUTH_PULLS = BlockLayout(
    "hil.truth.Pulls",
    np.dtype([("pull_seq", "<u4"), ("met", "<f8"), ("index", "<i8"), ("stale", "u1"), ("skipped", "<u2")]),
    units={"met": "s"},
    docs={"met": "true pull MET", "index": "S-SIRU message read", "stale": "1: the same message as the previous pull",
          "skipped": "messages missed before this one"}, doc="one row per bus pull")
TRUTH_MESSAGES = BlockLayout(
    "hil.truth.ImuMessages",
    np.dtype([("index", "<i8"), ("time_tag", "<u2"), ("sample_met", "<f8"), ("put_met", "<f8"), ("read_by", "<i8"),
              ("body_angle", "<f8", (3,)), ("imu_clock", "<f8")]),
    units={"sample_met": "s", "put_met": "s", "body_angle": "rad", "imu_clock": "s", "time_tag": "count"},
    docs={"read_by": "first pull_seq that read it, -1 = skipped",
          "body_angle": "integral of the true body rate since start_met, body axes",
          "imu_clock": "IMU clock at sampling (unwrapped count / 250,000)"},
    doc="one row per S-SIRU message put in this major frame's windows")
TRUTH_TRACKERS = BlockLayout(
    "hil.truth.Trackers",
    np.dtype([("tracker", "u1"), ("epoch_met", "<f8"), ("tag_met", "<f8"), ("q_true", "<f8", (4,)), ("valid", "u1")]),
    units={"epoch_met": "s", "tag_met": "s"},
    docs={"tracker": "0 AST1, 1 AST2", "q_true": "true q_BI at the epoch, x y z w"},
    doc="one row per tracker message sent")
TRUTH_ATTITUDE = BlockLayout(
    "hil.truth.Attitude",
    np.dtype([("met", "<f8"), ("q", "<f8", (4,)), ("rate", "<f8", (3,))]),
    units={"met": "s", "rate": "rad/s"}, docs={"q": "true q_BI, x y z w (w >= 0)", "rate": "true body rate"},
    doc="attitude truth at 10 Hz")
TRUTH_CONTROL = BlockLayout(
    "hil.truth.Control",
    np.dtype([("met", "<f8"), ("q", "<f8", (4,)), ("rate", "<f8", (3,)), ("wheel_speed", "<f8", (4,)),
              ("wheel_torque", "<f8", (4,)), ("wheel_momentum", "<f8", (3,)), ("sun_error", "<f8"),
              ("dv", "<f8", (3,)), ("valves", "u1")]),
    units={"met": "s", "rate": "rad/s", "wheel_speed": "rad/s", "wheel_torque": "N m", "wheel_momentum": "N m s",
           "sun_error": "deg", "dv": "m/s"},
    docs={"met": "end of the 50 Hz control cycle", "q": "true q_BI, x y z w (w >= 0)", "rate": "true body rate",
          "wheel_speed": "true wheel speeds relative to the body", "wheel_torque": "motor torques applied (saturated)",
          "wheel_momentum": "sum of the wheels' spin momenta, body axes",
          "sun_error": "angle between the Sun sensor boresight and the Sun",
          "dv": "CoM velocity change from thrust since the start, inertial axes",
          "valves": "bit i: thruster i+1's valve open at the cycle's end"},
    doc="closed loop: the dynamics' truth at the end of each 50 Hz control cycle")
PACING = BlockLayout(
    "hil.run.Pacing", np.dtype([("met", "<f8"), ("wall_lag", "<f8"), ("fsw_latency", "<f8")]),
    units={"met": "s", "wall_lag": "s", "fsw_latency": "s"},
    docs={"wall_lag": "realtime: wall clock behind the frame's schedule", "fsw_latency": "SYNC sent -> ACK received"},
    doc="realtime pacing of one major frame")

BLOCK_TOPICS = {
    "/bus/down/frames": FRAMES, "/bus/up/frames": FRAMES,
    "/bus/imu_pull": message_block(ImuPull), "/bus/ast1": message_block(TrackerMessage),
    "/bus/ast2": message_block(TrackerMessage), "/fsw/sample": message_block(FswSample),
    "/truth/pull": TRUTH_PULLS, "/truth/imu_message": TRUTH_MESSAGES, "/truth/tracker": TRUTH_TRACKERS,
    "/truth/attitude": TRUTH_ATTITUDE, "/run/pacing": PACING,
    "/truth/control": TRUTH_CONTROL, "/bus/sun_sensor": message_block(SunSensorMessage),
    "/bus/wheel_tach": message_block(WheelTach), "/fsw/wheel_cmd": message_block(WheelCommand),
    "/fsw/thruster_cmd": message_block(ThrusterCommand),
}
MESSAGE_TOPICS = {Sync: "/harness/sync", Stop: "/harness/stop", Hello: "/fsw/hello", Ack: "/fsw/ack",
                  FswSecond: "/fsw/second", FswAttitude: "/fsw/attitude", FswAttitudeCov: "/fsw/attitude_cov",
                  FswControl: "/fsw/control", GroundCommand: "/harness/ground_cmd"}
TYPE_OF_TOPIC = {topic: cls for cls, topic in MESSAGE_TOPICS.items()}
TRUTH_SECOND = "/truth/second"
EVENTS = "/run/events"
# Written for Foxglove only, derived from the rows above; the bench's reader skips them
RUN_LOG = "/run/log"                      # foxglove.Log: the events
TRUTH_TF = "/truth/tf"                    # foxglove.FrameTransform inertial -> body_truth, 1 Hz
FSW_TF = "/fsw/tf"                        # foxglove.FrameTransform inertial -> body_estimate (FSW_ATTITUDE)
SAMPLE_ENVELOPE = "/fsw/sample_envelope"  # per second: min/max of FSW_SAMPLE dt and rate
VIEW_TOPICS = frozenset({RUN_LOG, TRUTH_TF, FSW_TF, SAMPLE_ENVELOPE})
