"""The 1 Hz attitude task wired into real FSW processes: `python -m fsw_under_test.build49` /
`build47` over a pty, fed a real Scenario (both trackers on), checked against the scenario's
truth (attitude at the estimate's epoch, three-gyro and tracker-only modes) and the protocol
order FSW_SECOND, FSW_ATTITUDE, FSW_ATT_COV, ACK.

Flight parameters are a perfect ground calibration (the profile's true gyro errors and AST2
misalignment) and a covariance scale that reads the tracker's variances exactly, so the attitude
errors seen here are the filter's, not a calibration's.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from harness.profile import Profile, parse_profile
from harness.scenario import Scenario
from icd.framing import make_framing
from icd.messages import (ATT_RESET, ATT_STATUS_GOOD, ATT_STATUS_TRACKER_ONLY, ATT_TRACKER_ONLY, QUATERNION_LSB,
                          READY_SECOND, Ack, FswAttitude, FswAttitudeCov, FswSecond, Stop, Sync)
from icd.transport import Endpoint, SerialTransport, open_pty_pair

ROOT = Path(__file__).resolve().parents[1]
ARCSEC = np.pi / 648_000
FINE_LSB = [1e-12, 1e-12, 1e-11]       # covariance coding fine enough to be exact
CONVERGED_S = 30                       # seconds after start (and after a gyro failure) to settle


def profile(seconds: int, gyros: str = "") -> Profile:
    return parse_profile(f'[run]\nname = "wiring"\nduration_s = {seconds}\n'
                         f'[trackers.ast1]\ncov_lsb_rad2 = {FINE_LSB}\n'
                         f'[trackers.ast2]\nenabled = true\ncov_lsb_rad2 = {FINE_LSB}\n'
                         f'[gyros]\n{gyros}\n')


def ground_calibration(prof: Profile) -> dict:
    g = prof.gyros
    return {"gyro_misalignment_arcsec": [x for pair in g.misalignment_arcsec for x in pair],
            "gyro_scale_factor_ppm": list(g.scale_factor_ppm),
            "gyro_asym_scale_factor_ppm": list(g.asym_scale_factor_ppm),
            "trk_cov_scale_rad2": FINE_LSB,
            "ast2_alignment_arcsec": list(prof.trackers.ast2.misalignment_arcsec),
            "link_silence_s": 5.0}


@dataclass
class Published:
    second: FswSecond
    attitude: FswAttitude
    cov: FswAttitudeCov
    truth_q: np.ndarray          # true q_BI at the end of the major frame
    valid_trackers: int          # valid tracker messages sent this second

    def error_arcsec(self) -> np.ndarray:
        """Rotation vector estimate^-1 * truth, body axes."""
        q = Rotation.from_quat(np.array(self.attitude.q) * QUATERNION_LSB)
        return (q.inv() * Rotation.from_quat(self.truth_q)).as_rotvec() / ARCSEC


def recv_until_ack(harness: Endpoint, second: int, timeout: float = 10.0) -> list:
    got: list = []
    for _ in range(int(timeout / 0.05)):
        got += harness.recv(0.05)
        if got and got[-1] == Ack(second):
            return got
    raise AssertionError(f"no ACK({second}); last: {got[-3:]}")


def fly(module: str, prof: Profile) -> list[Published]:
    """Run the FSW process over a pty for the whole profile, in lockstep; one Published per second."""
    master, slave = open_pty_pair()
    harness = Endpoint(SerialTransport(master), make_framing("serial"))
    env = {**os.environ, "HIL_LINK": "serial", "HIL_SERIAL_URL": slave, "PYTHONPATH": str(ROOT),
           "HIL_FSW_PARAMS": json.dumps(ground_calibration(prof))}
    proc = subprocess.Popen([sys.executable, "-m", f"fsw_under_test.{module}"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        hello = []
        while Ack(READY_SECOND) not in hello:
            hello += harness.recv(0.1)
            assert proc.poll() is None, proc.stderr.read()
        out = [_second(harness, frame) for frame in Scenario(prof).major_frames()]
        harness.send(Stop(out[-1].second.second))
        assert proc.wait(10) == 0
        return out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        harness.close()


def _second(harness: Endpoint, frame) -> Published:
    framing = harness.framing
    frames = [f for _, can_id, message in frame.bus_messages() for f in framing.encode(message, can_id)]
    harness.send_frames(frames + framing.encode(Sync(frame.second)))
    got = recv_until_ack(harness, frame.second)
    tail = got[-4:]
    assert [type(m) for m in tail] == [FswSecond, FswAttitude, FswAttitudeCov, Ack], tail
    assert tail[0].second == tail[1].second == tail[2].second == frame.second
    assert tail[1].epoch == frame.second + 1.0
    truth = frame.truth
    assert truth.att_met[-1] == pytest.approx(frame.second + 1.0)
    return Published(tail[0], tail[1], tail[2], truth.att_q[-1], int(np.sum(truth.trk_valid)))


# --- Build 4.9 ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def build49_gyro_failures() -> tuple[Profile, list[Published]]:
    """Gyro A dies at 60 s (three-gyro operation), gyro C at 100 s (tracker-only mode)."""
    prof = profile(130, 'failures = [{gyro = "A", at_s = 60.0, mode = "dead"}, '
                        '{gyro = "C", at_s = 100.0, mode = "dead"}]')
    return prof, fly("build49", prof)


def test_build49_attitude_within_arcsec_of_truth_with_status_7(build49_gyro_failures):
    _, out = build49_gyro_failures
    settled = out[CONVERGED_S:60]
    assert all(p.attitude.status == ATT_STATUS_GOOD and p.attitude.flags == 0 for p in settled)
    assert all(p.attitude.accepted == p.valid_trackers == 20 for p in settled)
    err = np.array([p.error_arcsec() for p in settled])
    # 20 tracker measurements a second (4.5" cross-boresight each, the two boresights apart)
    assert np.all(np.abs(err) < 3.0), np.abs(err).max(axis=0)
    sigma = np.sqrt(np.array([p.cov.cov[:3] for p in settled])) / ARCSEC
    assert 0.2 < np.mean(np.sum((err / sigma) ** 2, axis=1)) / 3 < 3.0      # covariance means it
    assert np.all(np.isfinite([p.cov.misalignment for p in settled]))   # both trackers paired


def test_build49_three_gyro_operation_after_one_failure(build49_gyro_failures):
    _, out = build49_gyro_failures
    three = out[60 + CONVERGED_S // 3:100]
    assert all(p.attitude.status == ATT_STATUS_GOOD for p in three)
    err = np.array([p.error_arcsec() for p in three])
    assert np.all(np.abs(err) < 3.0), np.abs(err).max(axis=0)


def test_build49_tracker_only_mode_after_two_failures(build49_gyro_failures):
    _, out = build49_gyro_failures
    lost = out[101:]
    assert all(p.attitude.status == ATT_STATUS_TRACKER_ONLY for p in lost)
    assert all(p.attitude.flags & ATT_TRACKER_ONLY and not p.attitude.flags & ATT_RESET for p in lost)
    assert not any(p.attitude.flags & ATT_TRACKER_ONLY for p in out[:100])
    # attitude from the latest valid measurement (41" about its boresight, 4.5" across): no filter
    err = np.array([p.error_arcsec() for p in lost])
    assert np.all(np.linalg.norm(err, axis=1) < 200.0), np.linalg.norm(err, axis=1).max()
    assert np.mean(np.linalg.norm(err, axis=1)) > 3.0        # no longer the filter's accuracy


# --- Build 4.7 ----------------------------------------------------------------------------------

def test_build47_process_publishes_and_accepts_every_valid_measurement():
    out = fly("build47", profile(60))
    assert all(p.attitude.status == ATT_STATUS_GOOD for p in out[1:])
    assert all(p.attitude.accepted == p.valid_trackers and p.attitude.rejected == 0 for p in out[1:])
    err = np.array([p.error_arcsec() for p in out[CONVERGED_S:]])
    assert np.all(np.abs(err) < 30.0), np.abs(err).max(axis=0)
    # process noise x 10: its own attitude sigma is wider than Build 4.9's few tenths of an arcsec
    assert np.all(np.isfinite([p.attitude.bias for p in out]))
