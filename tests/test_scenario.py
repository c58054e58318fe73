"""Scenario: deterministic frames, truth consistent with the bytes on the bus, speed."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from harness.profile import ImuClockSection, Profile, RunSection, TrackersSection, TrackerSection
from harness.scenario import MajorFrame, Scenario, SecondTruth
from icd.messages import ImuPull, TrackerMessage

PROFILE = Profile(run=RunSection(name="scn", duration_s=40, seed=5),
                  imu_clock=ImuClockSection(initial_count=40_000, initial_phase_s=0.0085),  # burst early
                  trackers=TrackersSection(ast2=TrackerSection(enabled=True)))


def wire(frames: list[MajorFrame]) -> list[bytes]:
    return [message.encode() for f in frames for _, _, message in f.bus_messages()]


@pytest.fixture(scope="module")
def frames() -> list[MajorFrame]:
    return list(Scenario(PROFILE).major_frames())


def test_same_seed_same_bytes_whatever_the_chunking(frames):
    assert len(frames) == 40 and [f.second for f in frames] == list(range(10_000, 10_040))
    assert wire(frames) == wire(list(Scenario(PROFILE, seed=5, chunk_s=7).major_frames()))
    again = list(Scenario(PROFILE).major_frames())
    assert all(np.array_equal(a.truth.msg_put_met, b.truth.msg_put_met) for a, b in zip(frames, again))
    assert wire(frames) != wire(list(Scenario(PROFILE, seed=6).major_frames()))
    assert len(list(Scenario(PROFILE).major_frames(2.5))) == 3


def test_pulls_carry_the_message_the_truth_says(frames):
    seq = 0
    for f in frames:
        pulls = [m for _, _, m in f.bus_messages() if isinstance(m, ImuPull)]
        assert len(pulls) == 100
        t = f.truth
        for p, idx, s, met in zip(pulls, t.pull_index, t.pull_seq, t.pull_met):
            assert p.pull_seq == s == seq
            assert abs(p.met - met) <= 0.5e-6                       # MET read to 1 us
            assert p.imu_message.time_tag == (40_000 + 2500 * idx) % 65536
            seq += 1
        mets = [met for met, _, _ in f.bus_messages()]
        assert mets == sorted(mets) and f.second < mets[0] and mets[-1] < f.second + 1.001


def test_stale_and_skip_truth_matches_the_time_tags(frames):
    prev_tag = None
    n_stale = n_skip = 0
    for f in frames:
        t = f.truth
        for p, stale, skipped in zip((m for _, _, m in f.bus_messages() if isinstance(m, ImuPull)),
                                     t.pull_stale, t.pull_skipped):
            tag = p.imu_message.time_tag
            if prev_tag is not None:
                steps = ((tag - prev_tag) % 65536) / 2500
                assert steps == (0 if stale else 1 + skipped)
            prev_tag = tag
            n_stale += stale
            n_skip += skipped
    assert n_stale > 5 and n_skip > 5       # the profile puts a burst in the run


def test_message_truth_rows(frames):
    for prev, f in zip(frames, frames[1:]):
        t = f.truth
        assert t.messages_in_second == len(t.msg_index) == t.pull_index[-1] - prev.truth.pull_index[-1]
        assert t.messages_in_second in (99, 100, 101)
        assert np.array_equal(t.msg_index, np.arange(prev.truth.pull_index[-1] + 1, t.pull_index[-1] + 1))
        # put in this second's windows (pull (n-1, 100), pull (n, 100)]
        assert np.all(t.msg_put_met > prev.truth.pull_met[-1]) and np.all(t.msg_put_met <= t.pull_met[-1])
        assert np.all(t.msg_put_met > t.msg_sample_met)
        assert np.array_equal(t.msg_time_tag, (40_000 + 2500 * t.msg_index) % 65536)
        assert np.allclose(t.msg_imu_clock, (40_000 + 2500 * t.msg_index) / 250_000)
        for m, reader in zip(t.msg_index, t.msg_read_by):
            readers = t.pull_seq[t.pull_index == m]
            assert reader == (readers[0] if len(readers) else -1)
        assert np.count_nonzero(t.msg_read_by < 0) == t.pull_skipped.sum()
        # body angle: EA mode, 360 deg / 12,600 s about +Y from start_met
        assert np.allclose(t.msg_body_angle[:, 1], np.radians(360 / 12_600) * (t.msg_sample_met - 10_000))


def test_tracker_and_attitude_truth(frames):
    for f in frames:
        t = f.truth
        trk = [(can_id, m) for _, can_id, m in f.bus_messages() if isinstance(m, TrackerMessage)]
        assert [{0x110: "ast1", 0x111: "ast2"}[can_id] for can_id, _ in trk] == t.trk_name
        assert np.allclose([m.tag_met for _, m in trk], t.trk_tag_met)
        assert np.allclose(t.trk_tag_met - t.trk_epoch_met, 0.1) and np.all(t.trk_valid)
        assert np.allclose(t.att_met, f.second + np.arange(1, 11) / 10)
        angle = np.radians(360 / 12_600) * (t.att_met - 10_000)
        assert np.allclose(t.att_q[:, 1], np.sin(angle / 2)) and np.allclose(t.att_q[:, 3], np.cos(angle / 2))
        assert np.allclose(t.att_rate, [0, np.radians(360 / 12_600), 0])
        assert np.allclose(t.gyro_bias_deg_h, [0.55, -0.043, 0.04, -0.033], atol=0.01)


def test_truth_fields_are_the_architecture_contract():
    names = [f.name for f in dataclasses.fields(SecondTruth)]
    assert names == ["second", "pull_seq", "pull_met", "pull_index", "pull_stale", "pull_skipped",
                     "msg_index", "msg_time_tag", "msg_sample_met", "msg_put_met", "msg_read_by",
                     "msg_body_angle", "msg_imu_clock", "messages_in_second", "trk_name", "trk_epoch_met",
                     "trk_tag_met", "trk_q_true", "trk_valid", "att_met", "att_q", "att_rate", "gyro_bias_deg_h",
                     "bias_body_deg_h", "ast2_rel_misalignment_arcsec", "control"]


def test_bus_order_puts_each_tracker_message_after_its_pull(frames):
    for f in frames:
        is_tracker, rows = f.bus_order()
        assert (~is_tracker).sum() == 100 and is_tracker.sum() == len(f.trackers) == 20
        pull_before = np.maximum.accumulate(np.where(~is_tracker, np.arange(len(rows)), -1))
        assert np.array_equal(rows[~is_tracker], np.arange(100))
        assert np.array_equal(rows[pull_before[is_tracker]], f.tracker_after)
        assert f.sync_met >= f.pull_met[-1] and f.sync_met >= f.second + 1
