"""The closed-loop scenario: one major frame at a time, each in 50 control cycles.

Per second: the bus's pulls and which message each reads come first (clock timing only, no truth
needed); then per cycle j the dynamics are stepped over (n + 0.02 j, n + 0.02 (j + 1)] with the
command the FSW gave for it, the S-SIRU values of the messages its two pulls read are set from that
truth, and the cycle's downlink is built (pulls and the tracker messages after them, due ground
commands, Sun sensor, tachometers); the FSW's answer to CYCLE(n, j) drives cycle j + 1. At the end
the MajorFrame (the same truth as open loop, plus the 50 Hz control rows) is assembled from what the
cycles generated, so recording and scoring see an open-loop frame with more in it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from devices.bus import PULLS_PER_FRAME
from devices.sun_sensor import SunSensor, SunSensorParams
from dynamics import CycleCommand, Dynamics, InitialState, messenger_like
from harness.closed_loop.commands import command_queue
from harness.closed_loop.motion import DynamicsMotion
from harness.dispersions import disperse
from harness.profile import Profile
from harness.recording.layout import TRUTH_CONTROL
from harness.scenario import MajorFrame, _frames
from harness.scenario_chunk import TRACKER_NAMES, ChunkGenerator, no_trackers
from icd.bulk import encode_records, message_dtype
from icd.messages import CONTROL_HZ, TRACKER_CAN_IDS, Cycle, GroundCommand, ImuPull, SunSensorMessage, WheelTach

SUN_AXIS_B = np.array([0.0, -1.0, 0.0])          # the Sun sensor's boresight (the sunshade)
PULLS_PER_CYCLE = PULLS_PER_FRAME // CONTROL_HZ
CLOSED_LOOP_STREAM = 7                            # the loop's own random streams: SeedSequence(seed, spawn_key=(7,))


@dataclass
class CycleDownlink:
    ids: list[int]
    messages: list[bytes]
    mets: list[float]
    data_messages: int            # the first ones are device data (faults may hit them); then commands, CYCLE
    commands: list[tuple[float, GroundCommand]]


def _canonical(q) -> tuple:
    """q with w >= 0 (the recording's convention)."""
    q = tuple(q)
    return tuple(-v for v in q) if q[3] < 0 else q


def _rotate_back(q: tuple, v: np.ndarray) -> np.ndarray:
    """R(q)^T v: an inertial vector in body axes (q_BI, scalar last)."""
    x, y, z, w = q
    m = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return m.T @ v


class ClosedLoopScenario:
    def __init__(self, profile: Profile, seed: int | None = None) -> None:
        self.seed = profile.run.seed if seed is None else seed
        self.nominal = profile
        self.profile, self.drawn = disperse(profile, self.seed)
        p, loop = self.profile, self.profile.closed_loop
        self.start = int(p.run.start_met)
        rate0 = np.radians(p.motion.segments[0].rate_deg_s) if p.motion.segments else np.zeros(3)
        self.params = messenger_like()
        self.dyn = Dynamics(self.params, InitialState(met=float(self.start), q_bi=tuple(p.motion.initial_attitude),
                                                      omega_b=tuple(rate0.tolist()),
                                                      wheel_speed_rad_s=tuple(loop.initial_wheel_speed_rad_s)))
        self.motion = DynamicsMotion(self.dyn, self.start)
        self.gen = ChunkGenerator(p, self.seed, motion=self.motion)
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(CLOSED_LOOP_STREAM,)))
        self.sun_sensor = SunSensor(SunSensorParams(noise_deg=loop.sun_sensor_noise_deg), rng)
        q0 = Rotation.from_quat(p.motion.initial_attitude)
        sun = np.asarray(loop.sun_direction, float) if loop.sun_direction is not None else q0.apply(SUN_AXIS_B)
        self.sun_i = sun / np.linalg.norm(sun)
        self.ground_commands = command_queue(p)
        self.axes = np.array([w.axis for w in self.params.wheels])
        self.spin_inertia = np.array([w.spin_inertia_kg_m2 for w in self.params.wheels])
        self.command = CycleCommand((0.0,) * len(self.params.wheels))
        self._seq = 0
        self._pending: tuple | None = None        # (cycle, its truth): the control row not yet written

    # --- one second ----------------------------------------------------------------------------
    def begin(self, second: int) -> None:
        self.second = second
        self._read = self.gen.read(second, 1)
        self._trackers: list[dict] = []
        self._control = np.zeros(CONTROL_HZ, TRUTH_CONTROL.dtype)
        self._sun_bytes: list[bytes] = []
        self._tach_bytes: list[bytes] = []
        pulls, index = self._read
        # per pull as plain values: the cycles encode their two pulls with ImuPull.encode()
        self._pull_seq = ((pulls.second - self.start) * PULLS_PER_FRAME + pulls.k - 1).tolist()
        self._pull_met_read, self._pull_met = pulls.met_read.tolist(), pulls.met.tolist()
        self._last_read = index.reshape(-1, PULLS_PER_CYCLE).max(axis=1).tolist()   # per cycle

    def apply(self, wheel_torque: tuple, thruster_on_s: tuple = ()) -> None:
        """The FSW's command for the next cycle (the last one is held when none came)."""
        self.command = CycleCommand(tuple(wheel_torque), tuple(thruster_on_s))

    def cycle(self, j: int) -> CycleDownlink:
        self.after_send()
        truth = self.dyn.step(self.command)
        self.command = CycleCommand(self.command.wheel_torque_nm)       # on-times count for one cycle only
        pulls, index = self._read
        rows = slice(PULLS_PER_CYCLE * j, PULLS_PER_CYCLE * (j + 1))
        self.gen.fill_values(self._last_read[j])
        trk = self.gen.cycle_trackers(pulls.nominal[rows], rows.start)
        if len(trk["tracker_records"]):     # most cycles have none: joining structured empties costs ~1 ms/s
            self._trackers.append(trk)
        self._measure(truth)
        self._pending = (j, truth)
        return self._downlink(j, rows, trk, float(truth.met))

    def after_send(self) -> None:
        """The last cycle's control-truth row: only the record needs it, so the link session calls
        this while the FSW works on the cycle (cycle() and end() call it too when nobody did)."""
        if self._pending is not None:
            self._record_truth(*self._pending)
            self._pending = None

    def _pull_bytes(self, rows: slice) -> list[bytes]:
        """The cycle's IMU_PULL messages: each the S-SIRU record its pull read (the ICD's encoder:
        byte-identical to the bulk records, tests/test_icd_bulk.py; ~2 us a message against
        ~15 us of structured-array work per cycle)."""
        buf, size = self.gen.buffer, self.gen.buffer.records.dtype.itemsize
        imu = buf.records[self._read[1][rows] - buf.first].tobytes()
        return [ImuPull(seq, met, imu[i * size:(i + 1) * size]).encode()
                for i, (seq, met) in enumerate(zip(self._pull_seq[rows], self._pull_met_read[rows]))]

    def _downlink(self, j: int, rows: slice, trk: dict, end: float) -> CycleDownlink:
        trk_bytes = encode_records(trk["tracker_records"]) if len(trk["tracker_records"]) else []
        ids, messages, mets = [], [], []
        after, kind = trk["tracker_after"].tolist(), trk["tracker_kind"].tolist()
        for k, (data, met) in enumerate(zip(self._pull_bytes(rows), self._pull_met[rows])):
            ids.append(ImuPull.CAN_ID), messages.append(data), mets.append(met)
            for t in (t for t, a in enumerate(after) if a == rows.start + k):
                ids.append(TRACKER_CAN_IDS[TRACKER_NAMES[kind[t]]])
                messages.append(trk_bytes[t]), mets.append(met)
        ids += [SunSensorMessage.CAN_ID, WheelTach.CAN_ID]
        messages += [self._sun_bytes[j], self._tach_bytes[j]]
        mets += [end, end]
        data = len(ids)
        due = self.ground_commands.due(end)
        for met, cmd in due:
            ids.append(GroundCommand.CAN_ID), messages.append(cmd.encode()), mets.append(end)
        ids.append(Cycle.CAN_ID), messages.append(Cycle(self.second, j).encode()), mets.append(end)
        return CycleDownlink(ids, messages, mets, data, due)

    def _record_truth(self, j: int, truth) -> None:
        """The cycle's control-truth row (assigned whole: a structured field assignment costs
        microseconds each)."""
        q = _canonical(truth.q_bi)
        rate, speeds = np.array(truth.omega_b), np.array(truth.wheel_speed_rad_s)
        sun_b = _rotate_back(q, self.sun_i)
        momentum = (self.spin_inertia * (speeds + self.axes @ rate)) @ self.axes
        sun_error = math.degrees(math.acos(min(1.0, max(-1.0, float(sun_b @ SUN_AXIS_B)))))
        valves = sum(1 << i for i, v in enumerate(truth.valves_open) if v)
        self._control[j] = (truth.met, q, truth.omega_b, truth.wheel_speed_rad_s, truth.wheel_torque_nm, momentum,
                            sun_error, truth.dv_inertial, valves)

    def _measure(self, truth) -> None:
        """The cycle's Sun sensor and tachometer messages (the ICD's encoders; end() makes the
        second's records of them in one call)."""
        alpha, beta, valid = self.sun_sensor.measure_one(_canonical(truth.q_bi), self.sun_i)
        tach = self.dyn.read_tachometers()
        self._seq += 1
        self._sun_bytes.append(SunSensorMessage(self._seq & 0xFF, int(valid), alpha, beta).encode())
        self._tach_bytes.append(WheelTach(self._seq & 0xFF, tach.count, tach.speed_rad_s).encode())

    def end(self) -> MajorFrame:
        """The second's MajorFrame, assembled from its cycles (call after cycle 49)."""
        self.after_send()
        trk = {k: np.concatenate([t[k] for t in self._trackers]) for k in self._trackers[0]} if self._trackers \
            else no_trackers()
        (frame,) = _frames(self.gen, self.second, 1, self._read, trk)
        frame.truth.control = self._control
        frame.sun = np.frombuffer(b"".join(self._sun_bytes), message_dtype(SunSensorMessage)).copy()
        frame.tach = np.frombuffer(b"".join(self._tach_bytes), message_dtype(WheelTach)).copy()
        return frame

