"""Ground calibration (ground.calibration): against closed-form synthetic data of the documented gyro
and tracker models, and end to end on an emulator run of the Table 4 profile."""
from __future__ import annotations

import multiprocessing
import re
import subprocess
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ground.calibration import calibrate, model
from ground.calibration.filter import AlignmentFilter
from ground.calibration.truth import read_truth
from ground.telemetry import CalibrationData, TrackerData
from harness.cli import main as hil
from icd.geometry import GYRO_AXES, TRACKER_ALIGNMENTS, gyro_error_axes
from run_pool import wanted

ROOT = Path(__file__).resolve().parent.parent
ARCSEC = np.pi / 648000.0
# du A-D, dv A-D (arcsec), sf, asf (ppm), bias (deg/h), AST2 misalignment (arcsec), tracker offset (s)
TRUTH = np.array([480, 438, 839, 839, -272, 308, 266, -302, 209, 357, 480, 303, 5, -3, 4, -6,
                  0.55, -0.043, 0.04, -0.033, 1333.4, -640.9, -428.3, 0.1])
RATE = np.radians(0.29)


def _synthetic(axes_turns, seed: int = 5, dt: float = 0.01) -> CalibrationData:
    """Gyro counters and tracker quaternions written from the models' formulas (not the emulators):
    m_i = (1 + sf) a_i.phi + asf |a_i.phi| + b dt, q_rep = q_BI q_BT exp(m) exp(n) q_BT^-1."""
    rng = np.random.default_rng(seed)
    segments = [(20.0, np.zeros(3))]
    for axis, degrees in axes_turns:
        duration = round(degrees / 0.29 / dt) * dt        # whole samples: the rates step on sample instants
        segments += [(duration, np.asarray(axis, float) / np.linalg.norm(axis) * RATE), (20.0, np.zeros(3))]
    t = np.arange(round(sum(s for s, _ in segments) / dt)) * dt
    bounds = np.cumsum([0.0] + [s for s, _ in segments])
    seg = np.clip(np.searchsorted(bounds, t + dt / 2, "right") - 1, 0, len(segments) - 1)
    w = np.array([w for _, w in segments])[seg]
    u, v = gyro_error_axes(GYRO_AXES)
    tilted = GYRO_AXES + TRUTH[0:4, None] * ARCSEC * u + TRUTH[4:8, None] * ARCSEC * v
    axes = tilted / np.linalg.norm(tilted, axis=1, keepdims=True)
    x = w @ axes.T * dt
    m = (1 + TRUTH[8:12] * 1e-6) * x + TRUTH[12:16] * 1e-6 * np.abs(x) + np.radians(TRUTH[16:20] / 3600) * dt
    arw = np.radians(0.0003) / 60 * np.sqrt(dt) * rng.standard_normal(m.shape)
    angle = np.vstack([np.zeros(4), np.cumsum(m[:-1] + arw[:-1], axis=0)])
    angle = np.floor(angle / (0.05 * ARCSEC)) * 0.05 * ARCSEC            # the counters' 0.05 arcsec LSB
    starts = [Rotation.identity()]                       # piecewise-constant rates: exact attitude
    for duration, rate in segments:
        starts.append(starts[-1] * Rotation.from_rotvec(rate * duration))
    attitude = Rotation.concatenate(starts[:-1])[seg] * Rotation.from_rotvec(w * (t - bounds[seg])[:, None])
    epochs = np.arange(100, len(t) - 100, 10)
    trackers = {}
    for name in ("ast1", "ast2"):
        nominal = TRACKER_ALIGNMENTS[name]
        mis = Rotation.from_rotvec(TRUTH[20:23] * ARCSEC) if name == "ast2" else Rotation.identity()
        noise = Rotation.from_rotvec(rng.standard_normal((len(epochs), 3)) * np.array([4.5, 4.5, 41.0]) * ARCSEC)
        q_rep = attitude[epochs] * nominal * mis * noise * nominal.inv()
        trackers[name] = TrackerData(t[epochs] + TRUTH[23], q_rep.as_quat())
    return CalibrationData(Path("synthetic"), "synthetic", t, np.arange(len(t)), angle, trackers)


TABLE5_LIKE = [((1, 0, 0), 20), ((-1, 0, 0), 20), ((0, 0, 1), 20), ((0, 0, -1), 20), ((0, 1, 0), 90),
               ((0, -1, 0), 90), ((1, 1, 1), 40), ((-1, -1, -1), 40)]


def _scaled(result):
    scale = np.array([i.scale for i in model.param_info()])
    return result.p / scale, np.sqrt(np.diag(result.cov)) / scale


def test_recovers_every_parameter_of_the_closed_form_models_within_its_sigma():
    result = AlignmentFilter().run(_synthetic(TABLE5_LIKE))
    estimate, sigma = _scaled(result)
    z = (estimate - TRUTH) / sigma
    assert np.all(np.abs(z) < 4.0), dict(zip([i.name for i in model.param_info()], z.round(2)))
    assert 24 * 0.4 < np.sum(z ** 2) < 24 * 2.0            # chi-square, 24 dof: the sigmas are honest
    assert np.all(sigma < 0.05 * model.PRIOR_SIGMA)        # every parameter observed by these turns
    for name, rms in result.residual_rms_arcsec.items():   # residuals at the trackers' noise
        assert rms == pytest.approx([4.5, 4.5, 41.0], rel=0.1), name


def test_a_gap_in_the_imu_tags_across_a_turn_start_leaves_the_estimates_within_their_sigma():
    """An FSW may leave tags untrusted for a while (ours before its clock fit locks in): the
    ground drops those samples, and tracker epochs inside the gap have no IMU angle to compare."""
    from dataclasses import replace
    data = _synthetic(TABLE5_LIKE[:4])
    kept = (data.imu_tag < 250.0) | (data.imu_tag > 340.0)     # the end of +Z, its hold, the start of -Z
    gapped = replace(data, imu_tag=data.imu_tag[kept], imu_pull_seq=data.imu_pull_seq[kept],
                     gyro_angle=data.gyro_angle[kept])
    estimate, sigma = _scaled(AlignmentFilter().run(gapped))
    z = (estimate - TRUTH) / sigma
    assert np.all(np.abs(z) < 4.0), dict(zip([i.name for i in model.param_info()], z.round(2)))


def test_turns_about_one_axis_leave_the_other_axes_parameters_unobserved_at_their_prior():
    result = AlignmentFilter().run(_synthetic([((0, 1, 0), 90), ((0, -1, 0), 90)]))
    estimate, sigma = _scaled(result)
    # about +Y each gyro's u axis (y x a_i) is normal to the rate: du changes no reading (nor the
    # parity); dv changes it as the scale factor does, so only their combination is seen
    assert np.all(sigma[model.DU] > 0.9 * model.PRIOR_SIGMA[model.DU])
    assert np.all(sigma[model.DV] > 0.1 * model.PRIOR_SIGMA[model.DV])
    assert np.all(sigma[model.BIAS] < 0.01 * model.PRIOR_SIGMA[model.BIAS])
    assert np.all(np.abs(estimate) < 3 * model.PRIOR_SIGMA)     # held by the prior, not diverging
    assert np.all(np.abs(estimate - TRUTH)[model.BIAS] < 4 * sigma[model.BIAS])
    assert sigma[model.OFFSET] < 0.01                           # the turns' starts and stops time it


def test_the_ground_tool_imports_no_fsw_and_no_dynamics():
    # (the emulators' modules load with harness.recording's reader, whose records hold SecondTruth)
    code = ("import sys, ground.calibration.command; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('fsw_under_test', 'dynamics')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0


@pytest.fixture(scope="module")
def table4_runs(request, tmp_path_factory):
    """The Table 4 profile (3,370 s: AST1 alone, AST2 alone, both), build49, serial: the run, its
    calibration and, if a selected test reads it, a second one from the pull METs (Build 4.7's
    tags) in a worker process beside the first. (The first 575 s of Table 5, X and Z turns only, are
    not enough: build49's tags still converging there, errors of ms, pull the weak
    asymmetry/bias combination 6 sigma off.)"""
    out = tmp_path_factory.mktemp("cal4")
    assert hil(["run", str(ROOT / "profiles/calibration_2004.toml"), "--fsw", "build49",
                "--out", str(out / "run"), "--no-progress", "--no-figures"]) in (0, 1)
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork")) as pool:
        pulled = pool.submit(calibrate, out / "run/run.mcap", "pull") if "table4_pull_tags" in wanted(request) else None
        assert hil(["calibrate", str(out / "run/run.mcap"), "--out", str(out / "cal")]) == 0
        yield out, pulled


@pytest.fixture(scope="module")
def table4_calibration(table4_runs) -> Path:
    return table4_runs[0]


@pytest.fixture(scope="module")
def table4_pull_tags(table4_runs):
    return table4_runs[1].result()


def test_calibrate_writes_estimates_within_their_sigma_of_the_emulators_truth(table4_calibration):
    import json
    cal = json.loads((table4_calibration / "cal/calibration.json").read_text())
    rows = {r["name"]: r for r in cal["parameters"]}
    assert all(r["observed"] for r in rows.values())
    z = np.array([(r["estimate"] - r["truth"]) / r["sigma"] for r in rows.values()])
    assert np.all(np.abs(z) < 4.0), {n: round(float(v), 2) for n, v in zip(rows, z)}
    assert np.sum(z ** 2) < 24 * 2.0                        # chi-square, 24 dof (measured 30.1)
    assert rows["tracker_offset"]["estimate"] == pytest.approx(0.1, abs=0.002)
    text = (table4_calibration / "cal/report.html").read_text()
    assert "AST1 is the fiducial" in text and "du_A" in text


def test_fsw_params_toml_is_a_profile_block_with_the_calibration(table4_calibration):
    import json
    block = tomllib.loads((table4_calibration / "cal/fsw_params.toml").read_text())["fsw_params"]
    cal = {r["name"]: r["estimate"] for r in json.loads((table4_calibration / "cal/calibration.json").read_text())["parameters"]}
    assert block["gyro_misalignment_arcsec"][:2] == pytest.approx([cal["du_A"], cal["dv_A"]], abs=0.01)
    assert block["trk_latency_s"] == pytest.approx(cal["tracker_offset"], abs=1e-6)
    from harness.profile import parse_profile
    profile_text = (ROOT / "profiles/ea_spin.toml").read_text()
    profile = parse_profile(profile_text.split("[fsw_params]")[0] + (table4_calibration / "cal/fsw_params.toml").read_text())
    assert profile.fsw_params["gyro_scale_factor_ppm"] == block["gyro_scale_factor_ppm"]


def test_build47s_pull_tags_shift_the_offset_and_corrupt_the_calibration(table4_calibration, table4_pull_tags):
    import json
    good = json.loads((table4_calibration / "cal/calibration.json").read_text())
    pulled = table4_pull_tags
    # the MET of the pull is late by the latency, the put delay and 0-10 ms of pull phase
    offset = {r["name"]: r["estimate"] for r in good["parameters"]}["tracker_offset"]
    assert 0.002 < offset - pulled.value("tracker_offset") < 0.008
    rms_good = np.mean([v[0] for v in good["residual_rms_arcsec"].values()])
    rms_pulled = np.mean([v[0] for v in pulled.residual_rms_arcsec.values()])
    assert rms_pulled > rms_good


def test_a_recording_without_tracker_data_is_refused_naming_the_file(tmp_path):
    out = tmp_path / "run"
    profile = tmp_path / "p.toml"
    text = (ROOT / "profiles/calibration_2005.toml").read_text()
    profile.write_text(text.replace("[trackers.ast2]\nenabled = true", "[trackers.ast2]\nenabled = false")
                       + "\n[trackers.ast1]\nenabled = false\n")
    assert hil(["run", str(profile), "--fsw", "build49", "--duration", "30", "--out", str(out), "--no-progress",
                "--no-figures"]) in (0, 1)
    assert hil(["calibrate", str(out / "run.mcap"), "--out", str(tmp_path / "cal")]) == 2


def test_the_grounds_clock_fit_tags_each_message_to_within_the_put_delay():
    from ground.telemetry import imu_tags
    rng = np.random.default_rng(3)
    imu_seconds = np.arange(200_000) * 0.01                          # a message every 2,500 counts
    sample_met = 5000.0 + imu_seconds / (1 - 50e-6) + 3e-4 * np.sin(imu_seconds / 1700)   # slow, wandering
    put = sample_met + 0.0005 + rng.exponential(1.1e-4, len(sample_met))
    pulls = 5000.0 + 0.0008 + 0.01 * np.arange(int((put[-1] - 5000) / 0.01) + 2)
    pull_of = np.searchsorted(pulls, put)                            # the first pull after the put reads it
    counter = np.round(imu_seconds * 250_000).astype(np.int64) % 65536
    error = imu_tags(counter, pulls[pull_of]) - sample_met
    assert np.ptp(error) < 1e-4                                      # one constant (latency) plus < 100 us
    assert 0.0004 < np.median(error) < 0.0007


def test_an_uncorrected_tracker_latency_corrupts_the_scale_factors():
    from ground.calibration.filter import FilterSettings
    data = _synthetic(TABLE5_LIKE[:4] + TABLE5_LIKE[6:])
    timed = _scaled(AlignmentFilter().run(data))
    untimed = _scaled(AlignmentFilter(FilterSettings(estimate_offset=False)).run(data))
    z_timed = np.abs(timed[0] - TRUTH) / timed[1]
    z_untimed = np.abs(untimed[0] - TRUTH) / untimed[1]
    assert z_timed[:23].max() < 4.0
    # 0.1 s of latency at 0.29 deg/s is 104 arcsec at every start and stop of a turn
    assert z_untimed[model.SF].max() > 10.0 or z_untimed[model.DU].max() > 10.0


RAMPED = "[motion]\nmax_accel_deg_s2 = 0.02\n"     # about four 0.075 N m wheels on MESSENGER's inertia
MODE = "structural_mode = {frequency_hz = 0.5, damping_ratio = 0.002, gain = [1.0, 0.5, 0.5]}\n"


@pytest.fixture(scope="module")
def x_turns(tmp_path_factory) -> dict[str, Path]:
    """The Table 5 X turns (first 320 s), acceleration-limited, without and with a structural mode."""
    out = tmp_path_factory.mktemp("sync")
    text = (ROOT / "profiles/calibration_2005.toml").read_text()
    runs = {}
    for name, motion in (("rigid", RAMPED), ("flexible", RAMPED + MODE)):
        profile = out / f"{name}.toml"
        profile.write_text(text.replace("[motion]\n", motion))
        assert hil(["run", str(profile), "--fsw", "build49", "--duration", "320", "--out", str(out / name),
                    "--no-progress", "--no-figures"]) in (0, 1)
        runs[name] = out / name / "run.mcap"
    return runs


def test_a_ringing_structural_mode_makes_the_rate_alignment_see_the_tracker_offset(x_turns, tmp_path):
    import json
    from ground.calibration.output import write_json, write_report
    cals, found = {}, {}
    for name, path in x_turns.items():
        cals[name] = cal = calibrate(path)
        cal.truth = read_truth(path, cal.profile_text, cal.imu_pull_seq, cal.imu_tag)
        truth = cal.truth[cal.names.index("tracker_offset")]
        found[name] = sync = cal.time_sync["ast1"]          # AST1 sees the X turns across its boresight
        assert abs(sync.offset_s - truth) < 3 * sync.sigma_s, (name, sync, truth)
    # smooth ramps leave the offset barely visible (measured sigma 39 ms); the mode rings for
    # minutes after each ramp and shows it (10 ms), as structural vibration did in flight (Fig 16)
    assert found["rigid"].sigma_s > 2.5 * found["flexible"].sigma_s
    assert found["flexible"].sigma_s < 0.02
    write_json(cals["flexible"], tmp_path / "calibration.json")
    write_report(cals["flexible"], tmp_path / "report.html", [cals["rigid"]])
    written = json.loads((tmp_path / "calibration.json").read_text())["time_sync_rate_alignment"]["ast1"]
    assert written["sigma_s"] == pytest.approx(found["flexible"].sigma_s)
    params, table = (tmp_path / "report.html").read_text().split("Tracker-to-IMU time offset")
    for sync in found.values():                             # both recordings' rows, side by side
        assert f"{sync.offset_s * 1e3:.1f} +/- {sync.sigma_s * 1e3:.1f}" in table
    # the observability comparison: each parameter's row ends with the compared recording's sigma
    rigid = cals["rigid"]
    for k, name in enumerate(rigid.names):
        row = re.search(f"<tr[^>]*><td>{name}</td>(.*?)</tr>", params).group(1)
        last = f"{rigid.sigma[k]:.3g}" + ("" if rigid.observed[k] else " (not observed)")
        assert row.endswith(f"<td>{last}</td>"), (name, row[-80:])


def test_the_calibrations_fsw_params_fly_the_ea_spin_as_well_as_the_true_values(table4_calibration, tmp_path):
    """Issue 9 item 7, the loop closed: ea_spin (the second 15 min of 30 scored) with the Table 4
    calibration's fsw_params.toml in place of the profile's [fsw_params] (the true values)."""
    import json
    text = (ROOT / "profiles/ea_spin.toml").read_text().replace("warmup_s = 3600.0", "warmup_s = 900.0")
    head, rest = text.split("[fsw_params]")
    block = (table4_calibration / "cal/fsw_params.toml").read_text()
    profiles = {"true": text, "calibrated": head + block + rest[rest.index("[[criteria]]"):]}
    metrics = {}
    for name, body in profiles.items():
        (tmp_path / f"{name}.toml").write_text(body)
        assert hil(["run", str(tmp_path / f"{name}.toml"), "--fsw", "build49", "--duration", "1800",
                    "--out", str(tmp_path / name), "--no-progress", "--no-figures"]) in (0, 1)
        metrics[name] = json.loads((tmp_path / name / "summary.json").read_text())["metrics"]
    true, cal = metrics["true"], metrics["calibrated"]
    # measured: bias error max 0.00176 deg/h both, NEES 9.09 vs 9.77, attitude NEES 2.95 vs 3.62
    assert cal["bias_error_max_deg_h"] <= 1.25 * true["bias_error_max_deg_h"] + 0.0005
    assert cal["nees_mean"] <= 1.25 * true["nees_mean"]
    assert cal["nees_attitude_mean"] <= 1.25 * true["nees_attitude_mean"]
    assert cal["bias_within_3sigma_fraction"] >= true["bias_within_3sigma_fraction"] - 0.01
    # the scorer's bias truth is the bias the FSW can know (its calibration's error x the body
    # rate): that error must be small beside the profile's 0.02 deg/h criterion (measured: 0.76
    # arcsec, 5.3 ppm of calibration error, ~0.001 deg/h at the EA spin's 103 deg/h)
    spin_deg_h = 0.028571 * 3600
    gap = cal["gyro_calibration_gap_arcsec"] * ARCSEC + cal["gyro_calibration_gap_ppm"] * 1e-6
    assert gap * spin_deg_h < 0.002
