"""The S-SIRU: its clock puts a message every 2,500 counts; gyro and accelerometer counters.

Message m is sampled when the IMU count reaches initial_count + 2500 m (m = 0 at MET
start_met + initial_phase_s; negative m is the pre-roll before start_met) and put in the output
buffer latency + jitter later (one-sided: exponential delay, clipped). Generated in sequential
batches; the RNG streams make the output independent of the batch sizes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from icd.bulk import from_record, message_dtype
from icd.messages import (ACCEL_VALID_BITS, GYRO_VALID_BITS, IMU_COUNTS_PER_MESSAGE, IMU_COUNTS_PER_S,
                          MODE_BIT_OK, MODE_PPSM_B, TIME_TAG_MODULUS, ImuMessage)

from devices.accel_model import AccelModel
from devices.clock import ImuClock
from devices.gyro_model import FEW_SAMPLES, GyroModel
from devices.imu_codec import encode_imu
from devices.motion import Motion

PRE_ROLL_MESSAGES = 100   # the IMU runs 1 s before start_met so every pull finds a message


@dataclass
class ImuBatch:
    index: np.ndarray        # message index m
    count: np.ndarray        # unwrapped IMU count at sampling
    sample_met: np.ndarray
    put_met: np.ndarray
    gyro: np.ndarray         # (n, 4) uint16
    accel: np.ndarray        # (n, 4) uint16
    status: np.ndarray
    mode: np.ndarray
    seq: np.ndarray
    bias_deg_h: np.ndarray   # (n, 4) true gyro bias at sampling
    records: np.ndarray      # ImuMessage records (icd.bulk) as the S-SIRU puts them, CRCs set

    @property
    def time_tag(self) -> np.ndarray:
        return np.mod(self.count, TIME_TAG_MODULUS).astype(np.uint16)

    @property
    def imu_clock(self) -> np.ndarray:
        return self.count / IMU_COUNTS_PER_S

    def message(self, row: int) -> ImuMessage:
        return from_record(ImuMessage, self.records[row])


def imu_clock_from_profile(section, start_met: float) -> ImuClock:
    return ImuClock(t0=start_met + section.initial_phase_s, tau0=section.initial_count / IMU_COUNTS_PER_S,
                    rate_error_ppm=section.rate_error_ppm, wander_ppm=section.wander_ppm,
                    wander_period_s=section.wander_period_s, wander_phase_deg=section.wander_phase_deg)


class Ssiru:
    def __init__(self, profile, motion: Motion, seed: np.random.SeedSequence) -> None:
        start = float(profile.run.start_met)
        put_ss, accel_ss, *gyro_ss = seed.spawn(6)
        self.section = profile.imu_clock
        self.clock = imu_clock_from_profile(profile.imu_clock, start)
        self.gyros = GyroModel(profile.gyros, motion, [np.random.default_rng(s) for s in gyro_ss], start)
        self.accels = AccelModel(profile.accels, np.random.default_rng(accel_ss), motion)
        self._put_rng = np.random.default_rng(put_ss)
        self._mode = (MODE_PPSM_B if profile.gyros.ppsm == "B" else 0)
        self.first_index = -PRE_ROLL_MESSAGES
        self.next_index = self.first_index

    def sample_met(self, index: np.ndarray) -> np.ndarray:
        """MET at which message `index` is sampled (exact inverse of the IMU clock)."""
        return self.clock.t_of_elapsed(np.asarray(index, float) * (IMU_COUNTS_PER_MESSAGE / IMU_COUNTS_PER_S))

    def _put_delay(self, n: int) -> np.ndarray:
        s = self.section
        jitter = self._put_rng.exponential(s.put_jitter_s, n) if s.put_jitter_s > 0 else np.zeros(n)
        return s.latency_s + np.minimum(jitter, s.put_jitter_max_s)

    def _status(self, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        status = valid @ np.array(GYRO_VALID_BITS) + sum(ACCEL_VALID_BITS)
        mode = np.where(valid.all(axis=1), self._mode | MODE_BIT_OK, self._mode)  # BIT fails with a dead gyro
        return status.astype(np.uint8), mode.astype(np.uint8)

    def messages(self, first: int, count: int) -> ImuBatch:
        """Messages first .. first + count - 1; batches must follow one another."""
        batch = self.timing(first, count)
        self.fill(batch, slice(None))
        return batch

    def timing(self, first: int, count: int) -> ImuBatch:
        """Messages first .. first + count - 1 with their clock and put times only (values unset:
        fill() sets them once the truth they sample exists, as in the closed loop)."""
        if first != self.next_index:
            raise ValueError(f"S-SIRU batches are sequential: expected message {self.next_index}, got {first}")
        index = np.arange(first, first + count, dtype=np.int64)
        sample = self.sample_met(index)
        put = sample + self._put_delay(count)
        imu_count = self.section.initial_count + IMU_COUNTS_PER_MESSAGE * index
        self.next_index = first + count
        zeros4 = np.zeros((count, 4), np.uint16)
        return ImuBatch(index, imu_count, sample, put, zeros4, zeros4.copy(), np.zeros(count, np.uint8),
                        np.zeros(count, np.uint8), np.mod(index, 256).astype(np.uint8), np.full((count, 4), np.nan),
                        np.zeros(count, message_dtype(ImuMessage)))

    def fill(self, batch: ImuBatch, rows: slice) -> None:
        """The gyro and accelerometer values of batch[rows] (in message order, after the rows before)."""
        sample = batch.sample_met[rows]
        if 0 < len(sample) <= FEW_SAMPLES and self.gyros.started and self.accels.started:
            self._fill_few(batch, rows, sample)
            return
        gyro = self.gyros.sample(sample)
        accel = self.accels.sample(sample)
        status, mode = self._status(gyro.valid)
        records = encode_imu(batch.seq[rows], status, mode, np.mod(batch.count[rows], TIME_TAG_MODULUS), gyro.counts,
                             accel)
        batch.gyro[rows], batch.accel[rows], batch.status[rows], batch.mode[rows] = gyro.counts, accel, status, mode
        batch.bias_deg_h[rows], batch.records[rows] = gyro.bias_deg_h, records

    def _fill_few(self, batch: ImuBatch, rows: slice, sample: np.ndarray) -> None:
        """fill() of the closed loop's ~2 messages per 50 Hz cycle: the models' plain-float paths,
        status and mode as _status() computes them, the records by ImuMessage.encode() (byte-identical
        to encode_imu: tests/test_ssiru.py) and one frombuffer, instead of ~30 numpy calls on 2 rows."""
        counts, valid, bias = self.gyros.sample_few(sample)
        accel = self.accels.sample_few(sample)
        accel_ok = sum(ACCEL_VALID_BITS)
        status = [sum(b for v, b in zip(row, GYRO_VALID_BITS) if v) + accel_ok for row in valid]
        mode = [self._mode | MODE_BIT_OK if all(row) else self._mode for row in valid]
        tags = [c % TIME_TAG_MODULUS for c in batch.count[rows].tolist()]      # as np.mod (ints)
        encoded = b"".join(ImuMessage(q, st, m, tag, tuple(g), tuple(a)).encode()
                           for q, st, m, tag, g, a in zip(batch.seq[rows].tolist(), status, mode, tags, counts, accel))
        batch.gyro[rows], batch.accel[rows], batch.status[rows], batch.mode[rows] = counts, accel, status, mode
        batch.bias_deg_h[rows], batch.records[rows] = bias, np.frombuffer(encoded, batch.records.dtype)
