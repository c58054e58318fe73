"""A recoverable gyro failure (`until_s`): the device model, the profile check, the scenario truth, and
"gyro data lost -> tracker-only mode entered AND LEFT, nothing diverges" end to end (gyro_dropout)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from devices.gyro_model import GyroModel
from devices.motion import Motion
from harness.profile import GyroFailure, GyroSection, MotionSection, ProfileError, Segment, load_profile, parse_profile
from harness.scenario import Scenario
from test_attitude_acceptance import run_profile

ROOT = Path(__file__).parent.parent
START = 10_000.0
MOTION = MotionSection(segments=(Segment(duration_s=1e6, rate_deg_s=(0.1, -0.25, 0.2)),))
MINIMAL = '[run]\nname = "t"\nduration_s = 10.0\n'


def gyro_model(failures=()) -> GyroModel:
    """Noisy gyros (ARW, bias walk) with a fixed seed: two models differ only by their failures."""
    section = GyroSection(arw_deg_rt_h=0.05, brw_deg_h_rt_h=0.5, failures=tuple(failures))
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(3).spawn(4)]
    return GyroModel(section, Motion.from_profile(MOTION, START), rngs, START)


@pytest.mark.parametrize("mode", ["dead", "stuck"])
def test_failure_window_freezes_then_the_counter_follows_the_true_angle_again(mode):
    t = START + 0.0045 + 0.01 * np.arange(600)           # 6 s of samples, in batches across the window
    failed = gyro_model([GyroFailure(gyro="B", at_s=2.0, until_s=4.0, mode=mode)])
    healthy = gyro_model()
    parts = [(failed.sample(t[a:b]), healthy.sample(t[a:b])) for a, b in ((0, 150), (150, 250), (250, 600))]
    counts = np.vstack([p.counts for p, _ in parts]).astype(np.int64)
    valid = np.vstack([p.valid for p, _ in parts])
    ref = np.vstack([h.counts for _, h in parts]).astype(np.int64)
    inside = (t >= START + 2.0) & (t < START + 4.0)
    assert inside.sum() == 200
    assert np.array_equal(valid[:, 1], ~inside if mode == "dead" else np.ones(len(t), bool))
    assert valid[:, [0, 2, 3]].all()
    last_good = np.flatnonzero(~inside)[np.flatnonzero(~inside) < np.flatnonzero(inside)[0]][-1]
    assert np.all(counts[inside, 1] == ref[last_good, 1])                 # frozen at the last good count
    assert np.all(np.diff(ref[inside, 1]) != 0)                           # while the true one moved on
    assert np.array_equal(counts[~inside], ref[~inside])                  # outside: the healthy gyros' counts
    assert np.array_equal(counts[:, [0, 2, 3]], ref[:, [0, 2, 3]])


def test_noisy_only_inside_its_window():
    t = START + 0.0045 + 0.01 * np.arange(600)
    noisy = gyro_model([GyroFailure(gyro="D", at_s=2.0, until_s=4.0, mode="noisy", noise_factor=50.0)])
    healthy = gyro_model()
    offset = noisy.sample(t).counts[:, 3].astype(np.int64) - healthy.sample(t).counts[:, 3].astype(np.int64)
    diff = np.diff((offset + 32768) % 65536 - 32768)                   # the counters wrap independently
    inside = (t[1:] >= START + 2.0) & (t[1:] < START + 4.0)
    assert np.all(diff[t[1:] < START + 2.0] == 0)
    assert np.abs(diff[inside]).max() > 10
    assert np.abs(diff[t[1:] >= START + 4.0]).max() <= 1        # the extra noise stays, no more is added


@pytest.mark.parametrize("until", ["5.0", "4.0"])
def test_until_s_not_after_at_s_is_refused_naming_the_field(tmp_path, until):
    path = tmp_path / "bad.toml"
    path.write_text(MINIMAL + f'[[gyros.failures]]\ngyro = "B"\nat_s = 5.0\nuntil_s = {until}\nmode = "dead"\n')
    with pytest.raises(ProfileError) as err:
        load_profile(path)
    assert str(path) in str(err.value) and "'gyros.failures.0'" in str(err.value)
    assert "'until_s'" in str(err.value) and "'at_s'" in str(err.value)


def test_until_s_must_be_positive_and_defaults_to_permanent():
    with pytest.raises(ProfileError, match="'gyros.failures.0.until_s'"):
        parse_profile(MINIMAL + '[[gyros.failures]]\ngyro = "B"\nat_s = 0.0\nuntil_s = 0.0\nmode = "dead"\n')
    assert parse_profile(MINIMAL + '[[gyros.failures]]\ngyro = "B"\nat_s = 1.0\nmode = "dead"\n'
                         ).gyros.failures[0].until_s is None


def test_scenario_body_bias_truth_counts_the_gyros_working_again():
    """Two gyros out: no 3-gyro body bias (NaN); after the window all four give it again."""
    text = MINIMAL + ('[[gyros.failures]]\ngyro = "B"\nat_s = 1.5\nuntil_s = 3.5\nmode = "dead"\n'
                      '[[gyros.failures]]\ngyro = "C"\nat_s = 1.5\nuntil_s = 3.5\nmode = "stuck"\n')
    frames = list(Scenario(parse_profile(text)).major_frames(5))
    finite = [bool(np.isfinite(f.truth.bias_body_deg_h).all()) for f in frames]
    assert finite == [True, False, False, True, True]      # truth at each second's last sample (n + 0.99)
    assert np.allclose(frames[4].truth.bias_body_deg_h, frames[0].truth.bias_body_deg_h, atol=1e-3)


@pytest.mark.slow
def test_gyro_dropout_enters_and_leaves_tracker_only_mode(tmp_path):
    profile = load_profile(ROOT / "profiles" / "gyro_dropout.toml")
    outage = {(f.at_s, f.until_s) for f in profile.gyros.failures}
    assert len(outage) == 1
    (at_s, until_s), = outage
    code, m = run_profile("gyro_dropout", tmp_path)
    assert code == 0
    assert m["tracker_only_entries"] >= 1 and m["tracker_only_exits"] >= 1
    assert abs(m["tracker_only_seconds"] - (until_s - at_s)) <= 5          # the true 60 s outage
    assert m["attitude_error_max_arcsec"] < 300.0 and m["attitude_resets"] == 0
    assert m["attitude_status_good_fraction"] > 0.85
