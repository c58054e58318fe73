"""Synthetic attitude runs with closed-form truth, recorded through the real RunRecorder.

Truth: a spin about body y at OMEGA (q_BI(t) = exp(OMEGA (t - START) y)), recorded at 10 Hz; the
FSW estimate of second n has epoch n + 0.55 (between truth points: scoring must slerp) and is
q_true(epoch) exp(e_n), e_n the chosen body-frame error, so scoring's rotvec(conj(q_true) q_est)
must read back e_n. Bias truth BIAS_TRUTH (body, deg/h); FSW bias = truth + the chosen bias error.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from harness.recording import Frames, RunRecorder, SecondRecord
from harness.scenario import SecondTruth
from icd.messages import QUATERNION_LSB, FswAttitude, FswAttitudeCov

START = 20_000
OMEGA = np.radians(360.0 / 12_600.0)          # the EA spin, rad/s
ARCSEC = np.pi / 648_000.0
BIAS_TRUTH = np.array([0.3, -0.05, 0.02])      # deg/h
MIS_TRUTH = np.array([1333.4, -640.9, -428.3])  # arcsec, Table 6
EPOCH_OFFSET = 0.55


@dataclass
class AttitudeRun:
    seconds: int = 100
    att_error: np.ndarray | None = None       # (n, 3) rad, body (est relative to truth)
    bias_error: np.ndarray | None = None      # (n, 3) deg/h
    cov: np.ndarray = field(default_factory=lambda: np.array([(5 * ARCSEC) ** 2] * 3 + [0.01 ** 2] * 3))
    status: np.ndarray | None = None
    flags: np.ndarray | None = None
    accepted: int = 10
    rejected: int = 0
    chi2: np.ndarray | None = None
    mis_error: np.ndarray = field(default_factory=lambda: np.zeros(3))   # arcsec, added to the estimate

    def column(self, name: str, width: int, default: float = 0.0) -> np.ndarray:
        value = getattr(self, name)
        return np.full((self.seconds, width), default) if value is None else np.asarray(value).reshape(self.seconds, width)


def true_q(met) -> Rotation:
    return Rotation.from_rotvec(np.outer(np.asarray(met, float) - START, [0.0, OMEGA, 0.0]))


def est_quaternion(met: float, err: np.ndarray) -> tuple[int, int, int, int]:
    q = (true_q([met]) * Rotation.from_rotvec(err[None, :])).as_quat()[0]
    q = -q if q[3] < 0 else q
    return tuple(int(round(x / QUATERNION_LSB)) for x in q)


def _truth(second: int) -> SecondTruth:
    att = second + 0.1 * np.arange(1, 11)
    q = true_q(att).as_quat()
    one, none = np.array([second * 100]), np.zeros(0)
    return SecondTruth(
        second=second, pull_seq=one, pull_met=np.array([second + 0.5]), pull_index=one,
        pull_stale=np.array([False]), pull_skipped=np.array([0]), msg_index=one, msg_time_tag=one % 65536,
        msg_sample_met=np.array([second + 0.4]), msg_put_met=np.array([second + 0.4005]), msg_read_by=one,
        msg_body_angle=np.zeros((1, 3)), msg_imu_clock=np.array([float(second)]), messages_in_second=100,
        trk_name=[], trk_epoch_met=none, trk_tag_met=none, trk_q_true=np.zeros((0, 4)), trk_valid=none.astype(bool),
        att_met=att, att_q=np.where(q[:, 3:] < 0, -q, q), att_rate=np.tile([0.0, OMEGA, 0.0], (10, 1)),
        gyro_bias_deg_h=np.zeros(4), bias_body_deg_h=BIAS_TRUTH.copy(), ast2_rel_misalignment_arcsec=MIS_TRUTH.copy())


def record_attitude(path, r: AttitudeRun, profile_text: str = "[run]\nname = 'synthetic-att'\nduration_s = 1\n") -> None:
    att_err, bias_err = r.column("att_error", 3), r.column("bias_error", 3)
    status, flags = r.column("status", 1, 7)[:, 0], r.column("flags", 1, 0)[:, 0]
    chi2 = r.column("chi2", 1, 3.0)[:, 0]
    meta = {"profile_text": profile_text, "profile_name": "synthetic-att", "fsw": "synthetic", "link": "serial",
            "clock": "virtual", "seed": "3", "start_met": str(START)}
    with RunRecorder(path, meta) as rec:
        for i in range(r.seconds):
            second = START + i
            epoch = second + EPOCH_OFFSET
            att = FswAttitude(second, int(status[i]), int(flags[i]), r.accepted, r.rejected, epoch,
                              est_quaternion(epoch, att_err[i]), (0.0, OMEGA, 0.0), tuple(BIAS_TRUTH + bias_err[i]))
            cov = FswAttitudeCov(second, tuple(r.cov), (1e-5, -2e-5, 3e-5), float(chi2[i]), tuple(MIS_TRUTH + r.mis_error))
            rec.write(SecondRecord(second, _truth(second), up=Frames(
                np.full(1, -1, np.int16), [b"\x00"], np.full(1, second + 1.0), np.zeros(1), np.full(1, 1.7e9 + i),
                np.zeros(1, np.uint8)), messages=[("/fsw/attitude", second + 1.0, att),
                                                  ("/fsw/attitude_cov", second + 1.0, cov)]))
        rec.event("stopped", START + r.seconds, START + r.seconds, second=START + r.seconds - 1)
