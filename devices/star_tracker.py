"""A-STR star tracker: 10 Hz epochs on the bus schedule, noise, misalignment, coded covariance.

Measured q_TI = q_BI q_BT_true exp(n_T), q_BT_true = q_BT_nominal exp(misalignment_T), n_T
Gaussian in tracker axes (small cross-boresight x, y; large about the boresight z). Reported
q = q_TI conj(q_BT_nominal): the nominal inertial-to-body quaternion. Time tag = epoch + latency.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from icd.geometry import TRACKER_ALIGNMENTS
from icd.bulk import crc_fill, empty, from_record
from icd.messages import QUATERNION_LSB, TRACKER_VALID, TrackerMessage
from scipy.spatial.transform import Rotation

from devices.motion import Motion

ARCSEC = np.pi / (180.0 * 3600.0)
RATE_HZ = 10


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
            q_ti = q_bi * self.true_alignment * Rotation.from_rotvec(noise)
            q = encode_quaternion(q_ti * self.nominal.inv())
            sigma_rep = self.sigma * s.reported_sigma_scale * (1.0 + s.reported_sigma_spread * spread)
            cov = code_covariance(sigma_rep, np.asarray(s.cov_lsb_rad2), np.asarray(s.cov_bias_rad2))
            q_true = q_bi.as_quat()
            q_true = np.where(q_true[:, 3:] < 0, -q_true, q_true)
        q[~valid], cov[~valid] = 0, 65535      # no solution: zero quaternion, no information
        return TrackerBatch(self.name, epoch, epoch + s.latency_s, q_true, q, cov, valid,
                            np.mod(j, 256).astype(np.uint8))
