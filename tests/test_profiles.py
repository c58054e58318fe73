"""Profiles are data: every shipped profile loads, and bad ones are refused naming file and field."""
from pathlib import Path

import pytest

from harness.profile import ProfileError, load_profile, parse_profile

PROFILES = sorted(Path(__file__).parent.parent.joinpath("profiles").glob("*.toml"))
MINIMAL = '[run]\nname = "t"\nduration_s = 10.0\n'


def test_the_five_issue_profiles_ship():
    names = {load_profile(p).run.name for p in PROFILES}
    assert {"paper-burst", "fast-clock", "zero-jitter", "rollover-stress", "noisy-bus"} <= names


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.stem)
def test_profile_loads_and_states_criteria(path):
    profile = load_profile(path)
    assert profile.criteria, f"{path.name} states no acceptance criteria"
    assert all(c.limit is not None for c in profile.criteria)
    assert profile.source == path.read_text()


def test_paper_profile_has_paper_clocks():
    profile = load_profile(Path(__file__).parent.parent / "profiles/paper_burst.toml")
    assert profile.imu_clock.rate_error_ppm == -50.0       # READING-NOTES item 1
    assert profile.bus.first_pull_delay_s == pytest.approx(0.0008)   # MET.0108
    assert profile.trackers.ast1.noise_cross_arcsec == 4.5
    assert profile.trackers.ast1.noise_about_arcsec == 41.0


def test_fast_and_zero_jitter_profiles_differ_where_they_should():
    root = Path(__file__).parent.parent / "profiles"
    assert load_profile(root / "fast_clock.toml").imu_clock.rate_error_ppm > 0
    zero = load_profile(root / "zero_jitter.toml")
    assert (zero.imu_clock.put_jitter_s, zero.bus.pull_jitter_s, zero.bus.first_pull_delay_s) == (0, 0, 0)


@pytest.mark.parametrize("text, field", [
    (MINIMAL + '[imu_clock]\nrate_error_ppm = "fast"\n', "imu_clock.rate_error_ppm"),
    (MINIMAL + '[bus]\npull_jiter_s = 1e-5\n', "bus.pull_jiter_s"),
    (MINIMAL.replace("10.0", "-1.0"), "run.duration_s"),
    (MINIMAL + '[[gyros.failures]]\ngyro = "E"\nat_s = 1.0\nmode = "dead"\n', "gyros.failures.0.gyro"),
    (MINIMAL + '[[criteria]]\nmetric = "rate_error_max_deg_s"\n', "criteria.0"),
    (MINIMAL + '[faults]\ndrop_probability = 1.5\n', "faults.drop_probability"),
    # each of these used to start the link and FSW, then fail far away (or never)
    (MINIMAL.replace("10.0", "inf"), "run.duration_s"),
    (MINIMAL.replace("10.0", "1e-9"), "run.duration_s"),
    (MINIMAL + 'start_met = 99999999999999\n', "run.start_met"),
    (MINIMAL + 'start_met = 4294967290\n', "run"),
    (MINIMAL + 'seed = -1\n', "run.seed"),
    (MINIMAL + '[imu_clock]\nrate_error_ppm = nan\n', "imu_clock.rate_error_ppm"),
    (MINIMAL + '[imu_clock]\nrate_error_ppm = -1e6\n', "imu_clock.rate_error_ppm"),
    (MINIMAL + '[bus]\npull_jitter_s = 1e3\n', "bus.pull_jitter_s"),
    (MINIMAL + '[motion]\ninitial_attitude = [0.0, 0.0, 0.0, 0.0]\n', "motion"),
    (MINIMAL + '[[motion.segments]]\nduration_s = 5.0\nrate_deg_s = [nan, 0.0, 0.0]\n', "motion.segments.0.rate_deg_s.0"),
    (MINIMAL + '[[criteria]]\nmetric = "rate_error_max_deg_s"\nmax = nan\n', "criteria.0.max"),
    (MINIMAL + '[fsw_params]\ngyro_scale_factor_ppm = [inf, 0.0, 0.0, 0.0]\n', "fsw_params"),
])
def test_bad_profile_error_names_file_and_field(tmp_path, text, field):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ProfileError) as err:
        load_profile(path)
    assert str(path) in str(err.value) and f"'{field}'" in str(err.value)
    if field == "fsw_params":
        assert "gyro_scale_factor_ppm" in str(err.value)


def test_unparseable_and_missing_files_name_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[run\nname=")
    with pytest.raises(ProfileError, match="broken.toml: not valid TOML"):
        load_profile(path)
    with pytest.raises(ProfileError, match="absent.toml: cannot read"):
        load_profile(tmp_path / "absent.toml")


def test_a_binary_profile_names_the_file(tmp_path):
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(ProfileError, match="binary.toml: not UTF-8 text"):
        load_profile(path)


def test_missing_run_section_is_named():
    with pytest.raises(ProfileError, match="field 'run'"):
        parse_profile("[imu_clock]\nrate_error_ppm = 1.0\n", "p.toml")


def test_criterion_limits():
    profile = parse_profile(MINIMAL + '[[criteria]]\nmetric = "rejected_samples"\nmax = 2.0\n'
                                      '[[criteria]]\nmetric = "time_tag_samples"\nmin = 1.0\n')
    upper, lower = profile.criteria
    assert upper.passes(2.0) and not upper.passes(2.0001)
    assert lower.passes(1.0) and not lower.passes(0.999)
    assert upper.label == "rejected_samples <= 2" and lower.label == "time_tag_samples >= 1"


def test_shipped_profiles_load_their_gyro_calibration_or_say_they_do_not():
    from harness.profile import load_profile, shipped_profiles
    from harness.scoring.notes import CalibrationGap
    for name, path in shipped_profiles().items():
        profile = load_profile(path)
        if CalibrationGap.of(profile).uncalibrated:
            assert "uncalibrated on purpose" in profile.run.description, name
