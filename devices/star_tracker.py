"""A-STR star tracker: 10 Hz epochs on the bus schedule, noise, misalignment, coded covariance.

Measured q_TI = q_BI q_BT_true exp(n_T), q_BT_true = q_BT_nominal exp(misalignment_T), n_T
Gaussian in tracker axes (small cross-boresight x, y; large about the boresight z). Reported
q = q_TI conj(q_BT_nominal): the nominal inertial-to-body quaternion. Time tag = epoch + latency.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from icd.geometry import TRACKER_ALIGNMENTS
from icd.bulk import crc_fill, empty, from_record, message_dtype
from icd.messages import QUATERNION_LSB, TRACKER_VALID, TrackerMessage
from scipy.spatial.transform import Rotation

from devices.motion import Motion

ARCSEC = np.pi / (180.0 * 3600.0)
RATE_HZ = 10
FEW_EPOCHS = 8          # up to this many measurements per call, the quaternions in plain floats
INT32 = (-(2**31), 2**31 - 1)


@dataclass
class TrackerBatch:
    name: str
    epoch_met: np.ndarray
    tag_met: np.ndarray
    q_true: np.ndarray       # (n, 4) true q_BI at the epoch
    q: np.ndarray            # (n, 4) int32 as sent (x, y, z, w; w >= 0)
    cov: np.ndarray          # (n, 3) uint16 raw covariance counts
    valid: np.ndarray        # (n,) bool
    seq: np.ndarray

    def records(self) -> np.ndarray:
        """TrackerMessage records (icd.bulk) of the batch, CRCs set."""
        if len(self.seq) <= FEW_EPOCHS:       # the closed loop's one per call: the ICD's encoder, one frombuffer
            data = b"".join(TrackerMessage(k, TRACKER_VALID if v else 0, t, tuple(q), tuple(c)).encode()
                            for k, v, t, q, c in zip(self.seq.tolist(), self.valid.tolist(), self.tag_met.tolist(),
                                                     self.q.tolist(), self.cov.tolist()))
            return np.frombuffer(data, message_dtype(TrackerMessage)).copy()
        out = empty(TrackerMessage, len(self.seq))
        out["seq"], out["status"] = self.seq, np.where(self.valid, TRACKER_VALID, 0)
        out["tag_met"], out["q"], out["cov"] = self.tag_met, self.q, self.cov
        return crc_fill(out)

    def message(self, row: int) -> TrackerMessage:
        return from_record(TrackerMessage, self.records()[row])


def encode_quaternion(rot: Rotation) -> np.ndarray:
    q = rot.as_quat()
    q = np.where(q[:, 3:] < 0, -q, q)
    return np.round(q / QUATERNION_LSB).astype(np.int64).clip(-(2**31), 2**31 - 1).astype(np.int32)


# scipy's Rotation for one quaternion at a time, in plain floats: the closed loop measures one
# epoch per tracker every 10 cycles, and five Rotation operations cost ~100x their arithmetic.
# The formulas are scipy's (1.17: the product normalised, from_rotvec's series below 1e-3 rad);
# tests/test_closed_loop_golden.py checks them against scipy bit for bit.
def _normalized(q: tuple) -> tuple[float, float, float, float]:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return q[0] / n, q[1] / n, q[2] / n, q[3] / n


def compose_quat(p: tuple, q: tuple) -> tuple[float, float, float, float]:
    """(Rotation.from_quat(p) * Rotation.from_quat(q)).as_quat() of two unit quaternions (scalar last)."""
    c0, c1, c2 = p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2], p[0] * q[1] - p[1] * q[0]
    return _normalized((p[3] * q[0] + q[3] * p[0] + c0, p[3] * q[1] + q[3] * p[1] + c1,
                        p[3] * q[2] + q[3] * p[2] + c2, p[3] * q[3] - p[0] * q[0] - p[1] * q[1] - p[2] * q[2]))


def rotvec_quat(v: tuple) -> tuple[float, float, float, float]:
    """Rotation.from_rotvec(v).as_quat()."""
    a = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    k = 0.5 - a * a / 48 + a * a * a * a / 3840 if a <= 1e-3 else math.sin(a / 2) / a
    return k * v[0], k * v[1], k * v[2], math.cos(a / 2)


def code_covariance(sigma_rad: np.ndarray, lsb: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """raw = clip(round((sigma^2 - bias) / lsb), 0, 65535)."""
    return np.clip(np.round((sigma_rad ** 2 - bias) / lsb), 0, 65535).astype(np.uint16)


class StarTracker:
    def __init__(self, name: str, section, motion: Motion, start_met: float, rng: np.random.Generator) -> None:
        self.name, self.section, self.motion, self.rng = name, section, motion, rng
        self.start_met = int(start_met)
        self.nominal = TRACKER_ALIGNMENTS[name]
        self.true_alignment = self.nominal * Rotation.from_rotvec(np.asarray(section.misalignment_arcsec) * ARCSEC)
        cross, about = section.noise_cross_arcsec * ARCSEC, section.noise_about_arcsec * ARCSEC
        self.sigma = np.array([cross, cross, about])
        self._sigma_reported = self.sigma * section.reported_sigma_scale
        self._cov_lsb, self._cov_bias = np.asarray(section.cov_lsb_rad2), np.asarray(section.cov_bias_rad2)
        self._alignment_q = tuple(self.true_alignment.as_quat().tolist())
        self._nominal_inv_q = tuple(self.nominal.inv().as_quat().tolist())
        self.next_epoch = 0          # epoch j is at start_met + j / 10

    def epoch_met(self, j: np.ndarray) -> np.ndarray:
        return (self.start_met * RATE_HZ + np.asarray(j, float)) / RATE_HZ

    def next_tag_met(self) -> float:
        """The time tag of the next measurement not yet generated."""
        return (self.start_met * RATE_HZ + self.next_epoch) / RATE_HZ + self.section.latency_s

    def until(self, tag_met: float) -> TrackerBatch:
        """All not yet generated measurements whose time tag is <= tag_met."""
        s = self.section
        last = int(np.floor((tag_met - s.latency_s - self.start_met) * RATE_HZ + 1e-9))
        j = np.arange(self.next_epoch, max(last + 1, self.next_epoch))
        j = j[self.epoch_met(j) + s.latency_s <= tag_met]
        self.next_epoch = int(j[-1]) + 1 if len(j) else self.next_epoch
        return self._measure(j)

    def _valid(self, epoch: np.ndarray) -> np.ndarray:
        after = epoch - self.start_met
        valid = np.ones(len(epoch), bool)
        for start, end in self.section.outages:
            valid &= ~((after >= start) & (after < end))
        return valid

    def _measure(self, j: np.ndarray) -> TrackerBatch:
        s, n = self.section, len(j)
        epoch = self.epoch_met(j)
        draws = self.rng.standard_normal((n, 6))     # one draw per call: batch sizes do not matter
        noise, spread = draws[:, :3] * self.sigma, draws[:, 3:]
        valid = self._valid(epoch)
        q, cov = np.zeros((n, 4), np.int32), np.full((n, 3), 65535, np.uint16)
        q_true = np.zeros((n, 4))
        if n:
            q_bi = self.motion.attitude(epoch)
            q = self._encode_few(q_bi, noise) if n <= FEW_EPOCHS else \
                encode_quaternion(q_bi * self.true_alignment * Rotation.from_rotvec(noise) * self.nominal.inv())
            if n <= FEW_EPOCHS:
                cov = self._covariance_few(spread)
            else:
                sigma_rep = self._sigma_reported * (1.0 + s.reported_sigma_spread * spread)
                cov = code_covariance(sigma_rep, self._cov_lsb, self._cov_bias)
            q_true = q_bi.as_quat()
            q_true = np.where(q_true[:, 3:] < 0, -q_true, q_true)
        q[~valid], cov[~valid] = 0, 65535      # no solution: zero quaternion, no information
        return TrackerBatch(self.name, epoch, epoch + s.latency_s, q_true, q, cov, valid,
                            np.mod(j, 256).astype(np.uint8))

    def _encode_few(self, q_bi: Rotation, noise: np.ndarray) -> np.ndarray:
        """encode_quaternion(q_bi * true_alignment * exp(noise) * nominal^-1) in plain floats."""
        out = []
        for qb, nz in zip(q_bi.as_quat().tolist(), noise.tolist()):
            q = compose_quat(compose_quat(compose_quat(tuple(qb), self._alignment_q), rotvec_quat(nz)),
                             self._nominal_inv_q)
            q = tuple(-v for v in q) if q[3] < 0 else q
            out.append([min(max(round(v / QUATERNION_LSB), INT32[0]), INT32[1]) for v in q])   # half to even
        return np.array(out, np.int32).reshape(-1, 4)

    def _covariance_few(self, spread: np.ndarray) -> np.ndarray:
        """code_covariance() of the reported sigmas, in plain floats (x**2 is x * x in numpy too)."""
        scale, spr = self._sigma_reported.tolist(), self.section.reported_sigma_spread
        lsb, bias = self._cov_lsb.tolist(), self._cov_bias.tolist()
        rows = []
        for row in spread.tolist():
            sigma = [g * (1.0 + spr * d) for g, d in zip(scale, row)]
            rows.append([min(max(round((x * x - b) / q), 0), 65535) for x, b, q in zip(sigma, bias, lsb)])
        return np.array(rows, np.uint16).reshape(-1, 3)
