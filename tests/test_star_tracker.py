"""A-STR: noise in tracker axes, AST2 misalignment via q_err, covariance coding, latency, 10 Hz."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.motion import Motion
from devices.star_tracker import StarTracker
from harness.profile import MotionSection, Profile, RunSection, Segment, TrackersSection, TrackerSection
from harness.scenario import Scenario
from icd.geometry import TRACKER_ALIGNMENTS
from icd.messages import QUATERNION_LSB, TrackerMessage

ARCSEC = np.pi / 648_000
START = 10_000
EA = MotionSection()            # default: 1 rev / 3.5 h about +Y


def tracker(name: str, motion_section=EA, seed: int = 3, **section) -> StarTracker:
    return StarTracker(name, TrackerSection(**section), Motion.from_profile(motion_section, START), START,
                       np.random.default_rng(seed))


def reported(batch) -> Rotation:
    return Rotation.from_quat(batch.q * QUATERNION_LSB)


def tracker_axis_error(name: str, batch) -> np.ndarray:
    """Rotation vector of truth^-1 * measured, expressed in the tracker's axes (rad)."""
    body = (Rotation.from_quat(batch.q_true).inv() * reported(batch)).as_rotvec()
    return TRACKER_ALIGNMENTS[name].inv().apply(body)


@pytest.mark.parametrize("name", ["ast1", "ast2"])
def test_noise_is_small_across_and_large_about_the_boresight(name):
    b = tracker(name, misalignment_arcsec=(0, 0, 0)).until(START + 2_000)
    err = tracker_axis_error(name, b) / ARCSEC
    assert len(b.epoch_met) == 20_000
    assert np.allclose(err.std(axis=0), [4.5, 4.5, 41.0], rtol=0.03)
    assert np.allclose(err.mean(axis=0), 0, atol=1.0)


def test_ast2_relative_misalignment_is_recovered_by_q_err_in_body_axes():
    mis = np.array([1333.4, -640.9, -428.3])
    one = tracker("ast1", seed=1).until(START + 1_000)
    two = tracker("ast2", seed=2, misalignment_arcsec=tuple(mis)).until(START + 1_000)
    assert np.array_equal(one.epoch_met, two.epoch_met)      # synchronous measurements
    q_err = reported(one).inv() * reported(two)
    mean = q_err.mean().as_rotvec() / ARCSEC
    body = TRACKER_ALIGNMENTS["ast2"].apply(mis * ARCSEC) / ARCSEC   # AST2 x_T is body -Z, z_T body +X
    assert np.allclose(mean, body, atol=1.5), (mean, body)
    assert np.allclose(body, [-428.3, -640.9, -1333.4], atol=1e-6)


def test_covariance_coding_reads_zero_for_the_cross_boresight_terms():
    b = tracker("ast1", cov_lsb_rad2=(1e-9, 1e-9, 1e-9)).until(START + 10)
    about = round((41.0 * ARCSEC) ** 2 / 1e-9)            # 39.5 -> 40 counts
    assert np.all(b.cov[:, :2] == 0) and np.all(b.cov[:, 2] == about) and about == 40
    # the ICD's nominal coding reads every term (4.5" -> 476 counts, 41" -> 3951 counts)
    nominal = tracker("ast1").until(START + 10)
    assert np.all(nominal.cov[:, :2] == 476) and np.all(nominal.cov[:, 2] == 3951)
    # a per-term step and a bias make the small terms readable (the Build 4.9 flight parameters)
    lsb, bias = (1e-11, 1e-11, 1e-9), (1e-10, 1e-10, 0.0)
    b = tracker("ast1", cov_lsb_rad2=lsb, cov_bias_rad2=bias).until(START + 10)
    assert np.all(b.cov[:, 0] == round(((4.5 * ARCSEC) ** 2 - 1e-10) / 1e-11))
    spread = tracker("ast1", cov_lsb_rad2=(1e-9, 1e-9, 1e-9), reported_sigma_scale=2.0,
                     reported_sigma_spread=0.1).until(START + 500)
    assert abs(np.mean(spread.cov[:, 2]) - (2 * 41 * ARCSEC) ** 2 * (1 + 0.01) / 1e-9) < 3


def test_latency_and_quaternion_at_the_epoch():
    rate = 0.3                                      # deg/s about body Z, noise off
    motion = MotionSection(segments=(Segment(duration_s=1e6, rate_deg_s=(0.0, 0.0, rate)),))
    b = tracker("ast2", motion, noise_cross_arcsec=0.0, noise_about_arcsec=0.0, latency_s=0.1).until(START + 50)
    assert np.allclose(b.tag_met - b.epoch_met, 0.1)
    assert np.allclose(np.diff(b.epoch_met), 0.1) and b.epoch_met[0] == START    # 10 Hz on the MET grid
    truth = Rotation.from_euler("z", rate * (b.epoch_met - START)[:, None], degrees=True)
    angle = (truth.inv() * reported(b)).magnitude()
    assert np.max(angle) < 4 * QUATERNION_LSB
    at_tag = Rotation.from_euler("z", rate * (b.tag_met - START)[:, None], degrees=True)
    assert np.min((at_tag.inv() * reported(b)).magnitude()) > 0.9 * np.radians(0.03)
    assert np.all(b.q[:, 3] > 0)


def test_incremental_generation_and_outages():
    trk = tracker("ast1", outages=((5.0, 7.0),))
    first, rest = trk.until(START + 3.05), trk.until(START + 10.0)
    assert first.tag_met[-1] <= START + 3.05 < rest.tag_met[0]
    assert np.allclose(np.diff(np.concatenate([first.epoch_met, rest.epoch_met])), 0.1)
    epoch = rest.epoch_met - START
    out = (epoch >= 5.0 - 1e-9) & (epoch < 7.0 - 1e-9)
    assert np.array_equal(~rest.valid, out) and out.sum() == 20
    msg = rest.message(int(np.flatnonzero(out)[0]))
    assert msg.status == 0 and TrackerMessage.decode(msg.encode()) == msg


def test_scenario_delivers_ten_messages_per_frame_in_the_slot_of_their_tag():
    p = Profile(run=RunSection(name="trk", duration_s=30),
                trackers=TrackersSection(ast2=TrackerSection(enabled=True)))
    names = {0x110: "ast1", 0x111: "ast2"}
    for frame in Scenario(p).major_frames():
        k = 0
        tags = {"ast1": [], "ast2": []}
        for met, can_id, message in frame.bus_messages():
            if can_id not in names:
                k += 1
                continue
            assert k % 10 == 0 and abs(message.tag_met - (frame.second + k / 100)) < 1e-9
            assert abs(met - message.tag_met) < 2e-4        # the pull at the tag, jitter aside
            tags[names[can_id]].append(message.tag_met)
        for name in tags:   # epochs n + 0.1 j, j = 0..9: tags n + 0.1 .. n + 1.0 (the pull before SYNC)
            assert np.allclose(tags[name], frame.second + np.arange(1, 11) / 10)
        t = frame.truth
        assert t.trk_name == ["ast1", "ast2"] * 10
        assert np.allclose(t.trk_epoch_met, np.repeat(frame.second + np.arange(10) / 10, 2))
    p1 = Profile(run=RunSection(name="trk", duration_s=5))                          # AST2 off by default
    assert all(set(f.tracker_ids.tolist()) <= {0x110} for f in Scenario(p1).major_frames())
