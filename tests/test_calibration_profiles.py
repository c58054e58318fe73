"""The calibration maneuvers (profiles/calibration_2004.toml, calibration_2005.toml) against
AAS 06-086 Tables 4 and 5, on the profiles' own truth: the scripted Motion built from the parsed
profile as the scenario builds it (harness.scenario_chunk: Motion.from_profile(profile.motion,
start_met)), and the star trackers' messages as devices/star_tracker.py sends them.

Sun convention (the profiles' descriptions): the Sun fixed at inertial -Y; in body axes s,
azimuth = atan2(s_x, -s_y), elevation = asin(s_z)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from devices.motion import Motion
from devices.star_tracker import StarTracker
from harness.profile import GyroSection, TrackersSection, load_profile
from harness.recording.reader import RunReader
from harness.scoring.notes import CalibrationGap
from icd.messages import TRACKER_VALID
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
P2004, P2005 = ROOT / "profiles/calibration_2004.toml", ROOT / "profiles/calibration_2005.toml"
SUN_I = np.array([0.0, -1.0, 0.0])
RATE_DEG_S = 0.29
HOLD_S = 20.0
X, Y, Z = np.eye(3)
# the body axis at the Sun after +X 10, +Z 10 (az -10, el +10 in this convention)
SUN_AXIS = np.array([-np.sin(np.radians(10)) * np.cos(np.radians(10)), -np.cos(np.radians(10)) ** 2,
                     np.sin(np.radians(10))])
TABLE_4 = [(Y, 90), (X, 28), (X, -28), (Y, -90), (Z, -26), (Z, 26)]
TABLE_5 = [(X, 10), (X, -20), (X, 20), (X, -10), (Z, 10), (Z, -20), (Z, 20), (Z, -10),
           (Y, 360), (Y, -720), (Y, 360), (X, 10), (Z, 10), (SUN_AXIS, 360), (Z, -10), (X, -10)]


def _truth(path):
    profile = load_profile(path)
    start = profile.run.start_met
    motion = Motion.from_profile(profile.motion, start)
    bounds = start + np.concatenate([[0.0], np.cumsum([s.duration_s for s in profile.motion.segments])])
    rates = np.array([s.rate_deg_s for s in profile.motion.segments])
    return profile, motion, bounds, rates


@pytest.fixture(scope="module", params=[P2004, P2005], ids=["2004", "2005"])
def truth(request):
    return _truth(request.param)


def sun_az_el(motion: Motion, met) -> tuple[np.ndarray, np.ndarray]:
    s = motion.attitude(met).inv().apply(SUN_I)
    return np.degrees(np.arctan2(s[:, 0], -s[:, 1])), np.degrees(np.arcsin(np.clip(s[:, 2], -1.0, 1.0)))


def turns(bounds, rates):
    """(start MET, end MET, rate deg/s) of each turn, in order: the segments with a non-zero rate."""
    return [(bounds[k], bounds[k + 1], rates[k]) for k in range(len(rates)) if np.any(rates[k])]


def expected(path):
    return TABLE_4 * 3 if path == P2004 else TABLE_5


def run_grid(profile, step=0.5):
    start = profile.run.start_met
    return start + np.arange(0.0, profile.run.duration_s + step / 2, step)


# ---- the sequence: holds, rates, axes and sizes


def test_holds_before_the_first_turn_and_between_turns(truth):
    profile, motion, bounds, rates = truth
    moving = np.any(rates != 0, axis=1)
    assert not moving[0] and list(moving) == [False, True] * (len(rates) // 2), "hold, turn, hold, turn, ..."
    holds = [s.duration_s for s, m in zip(profile.motion.segments, moving) if not m]
    assert holds == [HOLD_S] * len(holds)
    t = np.concatenate([np.linspace(a + 1e-6, b - 1e-6, 7) for a, b, m in zip(bounds, bounds[1:], moving) if not m])
    assert not np.any(motion.body_rate(t))
    assert not np.any(motion.body_rate(bounds[-1] + np.array([1e-6, 10.0, 1e3])))   # at rest after the last


def test_each_turn_a_constant_rate_just_under_0_3_deg_s(truth):
    profile, motion, bounds, rates = truth
    for a, b, rate in turns(bounds, rates):
        inside = motion.body_rate(np.linspace(a + 1e-6, b - 1e-6, 50))
        assert np.all(inside == inside[0])
        assert np.linalg.norm(np.degrees(inside[0])) == pytest.approx(RATE_DEG_S, abs=1e-12)
        assert 0.28 < np.linalg.norm(np.degrees(inside[0])) < 0.3


def test_each_turn_is_the_table_turn_between_its_holds(truth):
    """Axis and size: the body-axis integral of the rate (360 and 720 included), the rotation from
    the hold before to the hold after, and the rotation a quarter of the way through."""
    profile, motion, bounds, rates = truth
    table = expected(Path(profile.path))
    found = turns(bounds, rates)
    assert len(found) == len(table)
    for (a, b, _), (axis, size) in zip(found, table):
        angle = np.degrees(motion.body_angle([b + HOLD_S / 2])[0] - motion.body_angle([a - HOLD_S / 2])[0])
        np.testing.assert_allclose(angle, size * axis, atol=1e-9)
        before, after = motion.attitude([a - HOLD_S / 2]), motion.attitude([b + HOLD_S / 2])
        want = Rotation.from_rotvec(np.radians(size) * axis)
        assert ((before.inv() * after) * want.inv()).magnitude()[0] < 1e-10
        quarter = motion.attitude([a + (b - a) / 4])
        assert ((before.inv() * quarter) * Rotation.from_rotvec(np.radians(size / 4) * axis).inv()).magnitude()[0] < 1e-10


def test_the_run_covers_the_sequence_and_about_30_s_more(truth):
    profile, motion, bounds, rates = truth
    sequence = bounds[-1] - profile.run.start_met
    n = len(expected(Path(profile.path)))
    total_deg = sum(abs(size) for _, size in expected(Path(profile.path)))
    assert sequence == pytest.approx(n * HOLD_S + total_deg / RATE_DEG_S, abs=1e-9)
    assert 25.0 <= profile.run.duration_s - sequence <= 35.0


# ---- devices and scoring as the briefs say


def test_defaults_kept_and_uncalibrated_on_purpose(truth):
    profile = truth[0]
    assert profile.gyros == GyroSection()              # Table 7/9 errors, PPSM A
    default = TrackersSection()
    assert profile.trackers.ast2.enabled and profile.trackers.ast1.enabled
    assert profile.trackers.ast2.misalignment_arcsec == default.ast2.misalignment_arcsec
    assert profile.trackers.ast1.misalignment_arcsec == default.ast1.misalignment_arcsec
    assert profile.trackers.ast1.latency_s == profile.trackers.ast2.latency_s == default.ast1.latency_s == 0.1
    assert CalibrationGap.of(profile).uncalibrated and "uncalibrated on purpose" in profile.run.description
    assert profile.closed_loop is None and profile.criteria
    assert profile.too_short(30.0) is None             # a 30 s check run can be scored


# ---- 2005: the Sun keep-in


def test_2005_starts_with_the_sun_on_body_minus_y():
    profile, motion, *_ = _truth(P2005)
    s = motion.attitude([profile.run.start_met]).inv().apply(SUN_I)[0]
    np.testing.assert_allclose(s, [0.0, -1.0, 0.0], atol=1e-12)


def test_2005_sun_stays_within_the_ski_box():
    """Table 5's +/-12 deg design (and the +/-15 deg SKI): scripted turns, no overshoot, +/-10."""
    profile, motion, *_ = _truth(P2005)
    az, el = sun_az_el(motion, run_grid(profile))
    assert np.abs(az).max() == pytest.approx(10.0, abs=1e-6) and np.abs(el).max() == pytest.approx(10.0, abs=1e-6)
    assert np.abs(az).max() <= 12.0 and np.abs(el).max() <= 12.0


def test_2005_sun_end_points_of_table_5():
    profile, motion, bounds, rates = _truth(P2005)
    t = turns(bounds, rates)

    def during(k, n=60):
        return sun_az_el(motion, np.linspace(t[k][0], t[k][1], n))

    def after(k):
        az, el = sun_az_el(motion, [t[k][1] + HOLD_S / 2])
        return az[0], el[0]

    az, el = np.concatenate([during(k)[0] for k in range(4)]), np.concatenate([during(k)[1] for k in range(4)])
    assert np.abs(az).max() < 1e-9 and el.min() == pytest.approx(-10, abs=1e-9) and el.max() == pytest.approx(10, abs=1e-9)
    az, el = np.concatenate([during(k)[0] for k in range(4, 8)]), np.concatenate([during(k)[1] for k in range(4, 8)])
    assert np.abs(el).max() < 1e-9 and az.min() == pytest.approx(-10, abs=1e-9) and az.max() == pytest.approx(10, abs=1e-9)
    for k in (3, 7):
        np.testing.assert_allclose(after(k), (0.0, 0.0), atol=1e-9)
    for k in (8, 9, 10):                       # the Y turns: about the Sun line
        az, el = during(k, 400)
        assert np.abs(az).max() < 1e-9 and np.abs(el).max() < 1e-9
    np.testing.assert_allclose(after(12), (-10.0, 10.0), atol=1e-9)
    az, el = during(13, 400)                   # the 3-axis turn: the Sun holds still
    np.testing.assert_allclose(az, -10.0, atol=1e-9)
    np.testing.assert_allclose(el, 10.0, atol=1e-9)
    np.testing.assert_allclose(after(15), (0.0, 0.0), atol=1e-9)
    end = motion.attitude([bounds[-1]]) * motion.attitude([profile.run.start_met]).inv()
    assert end.magnitude()[0] < 1e-10          # back to the starting attitude


def test_2005_the_papers_minus_10_elevation_needs_elevation_towards_minus_z():
    """Table 5: +X 10, +Z 10 'end at azimuth and elevation of -10'. With elevation = asin(s_z) and a
    +X turn a positive body rate, the Sun ends at elevation +10; measured towards -Z it is -10."""
    profile, motion, bounds, rates = _truth(P2005)
    s = motion.attitude([turns(bounds, rates)[12][1]]).inv().apply(SUN_I)[0]
    assert np.degrees(np.arcsin(s[2])) == pytest.approx(10.0, abs=1e-9)
    assert np.degrees(np.arcsin(-s[2])) == pytest.approx(-10.0, abs=1e-9)
    np.testing.assert_allclose(s, SUN_AXIS, atol=1e-12)


# ---- 2004: the Sun envelope, the repeats and the trackers


def test_2004_starts_at_sun_azimuth_170_elevation_10():
    profile, motion, *_ = _truth(P2004)
    az, el = sun_az_el(motion, [profile.run.start_met])
    assert np.mod(az[0], 360) == pytest.approx(170.0, abs=1e-9) and el[0] == pytest.approx(10.0, abs=1e-9)


def test_2004_each_repeat_returns_to_the_start():
    profile, motion, bounds, rates = _truth(P2004)
    per = len(rates) // 3
    assert [s for s in profile.motion.segments[:per]] * 3 == list(profile.motion.segments)
    q0 = motion.attitude([profile.run.start_met])
    for k in (1, 2, 3):
        assert (motion.attitude([bounds[k * per]]) * q0.inv()).magnitude()[0] < 1e-10


def test_2004_sun_envelope():
    """The paper: azimuth 165-195, elevation +15 to -15. These turns from 170/10 give azimuth
    170-196 and elevation -17.7..+14.1 (the 28 deg X turn starts from elevation 9.8 after +Y 90):
    the paper's box holds but for up to 1 deg of azimuth and 2.7 deg of elevation."""
    profile, motion, bounds, rates = _truth(P2004)
    az, el = sun_az_el(motion, run_grid(profile, 0.25))
    az = np.mod(az, 360.0)
    assert az.min() == pytest.approx(170.0, abs=1e-6) and az.max() == pytest.approx(196.0, abs=1e-6)
    assert el.min() == pytest.approx(-17.717, abs=1e-3) and el.max() == pytest.approx(14.106, abs=2e-3)
    assert 165.0 <= az.min() and az.max() <= 195.0 + 1.0
    assert el.max() <= 15.0 and el.min() >= -15.0 - 2.75
    t = turns(bounds, rates)
    outside = np.abs(el) > 15.0
    in_x_turns = np.zeros_like(outside)
    grid = run_grid(profile, 0.25)
    for k in range(len(t)):
        if k % 6 in (1, 2):                   # +X 28, -X 28 and the hold between them
            in_x_turns |= (grid >= t[k][0]) & (grid <= t[k][1] + HOLD_S)
    assert outside.any() and not np.any(outside & ~in_x_turns)


def _tracker_valid(profile, motion):
    """Each tracker's messages as sent (10 Hz epochs): epoch MET, status valid, quaternion zero."""
    out = {}
    for name in ("ast1", "ast2"):
        section = getattr(profile.trackers, name)
        tracker = StarTracker(name, section, motion, profile.run.start_met, np.random.default_rng(0))
        batch = tracker.until(profile.run.start_met + profile.run.duration_s)
        records = batch.records()
        valid = (records["status"] & TRACKER_VALID) != 0
        assert np.array_equal(valid, batch.valid)
        assert not np.any(records["q"][~valid])      # no solution: the ground sees a zero quaternion
        out[name] = (batch.epoch_met, valid)
    return out


def test_2004_tracker_windows_ast1_then_ast2_then_both():
    profile, motion, bounds, rates = _truth(P2004)
    sent = _tracker_valid(profile, motion)
    per = len(rates) // 3
    t = turns(bounds, rates)
    want = [{"ast1": True, "ast2": False}, {"ast1": False, "ast2": True}, {"ast1": True, "ast2": True}]
    for k, on in enumerate(want):
        first_turn, last_turn = t[6 * k][0], t[6 * k + 5][1]
        for name, (epoch, valid) in sent.items():
            during = (epoch >= first_turn) & (epoch <= last_turn)
            assert during.sum() > 9000 and np.all(valid[during] == on[name]), (k, name)
    for name, (epoch, valid) in sent.items():      # every switch falls in a hold before a first turn
        switches = epoch[1:][valid[1:] != valid[:-1]]
        assert len(switches) == {"ast1": 2, "ast2": 1}[name]
        for when in switches:
            assert any(bounds[k * per] <= when <= bounds[k * per + 1] for k in (1, 2)), (name, switches)


def test_2005_both_trackers_valid_throughout():
    profile, motion, *_ = _truth(P2005)
    for name, (epoch, valid) in _tracker_valid(profile, motion).items():
        assert valid.all() and len(epoch) >= 10 * profile.run.duration_s - 2, name


# ---- end to end: each profile parses and runs


@pytest.mark.parametrize("path", [P2005, P2004], ids=["2005", "2004"])
def test_profile_runs_30_s(tmp_path, path):
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "harness.cli", "run", str(path), "--fsw", "build49",
                           "--duration", "30", "--out", str(out), "--no-progress", "--no-figures"],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode in (0, 1), done.stderr
    reader = RunReader(out / "run.mcap")
    records = [r for r in reader.records() if r.truth is not None]
    assert reader.complete and len(records) == 30
    ast2_valid = np.concatenate([(r.trackers["ast2"]["status"] & TRACKER_VALID) != 0 for r in records])
    ast1_valid = np.concatenate([(r.trackers["ast1"]["status"] & TRACKER_VALID) != 0 for r in records])
    assert len(ast1_valid) >= 290 and ast1_valid.all()
    assert len(ast2_valid) >= 290 and (ast2_valid.all() if path == P2005 else not ast2_valid.any())
