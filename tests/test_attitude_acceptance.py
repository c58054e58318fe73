"""Issue 3's acceptance through the bench as a user runs it: `hil run` with Build 4.9 over serial,
scored against the emulator's truth (the profiles state the limits; here they are checked too).

The three profile runs start together when the module's first test starts, one per core at a time
(tests/run_pool.py); each test waits for its own."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from run_pool import RunPool, wanted

ROOT = Path(__file__).parent.parent


def run_profile(name: str, out: Path, fsw: str = "build49") -> tuple[int, dict]:
    done = subprocess.run([sys.executable, "-m", "harness.cli", "run", str(ROOT / "profiles" / f"{name}.toml"),
                           "--fsw", fsw, "--out", str(out), "--no-progress", "--no-figures"],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    return done.returncode, json.loads((out / "summary.json").read_text())["metrics"]


PROFILE_RUNS = ("quantised_covariance", "covariance_fix", "tracker_outage")     # each a fixture of its name


@pytest.fixture(scope="module")
def pool(request, tmp_path_factory):
    runs, needed = RunPool(), wanted(request)
    for name in PROFILE_RUNS:
        if name in needed:
            runs.submit(name, run_profile, name, tmp_path_factory.mktemp(name))
    yield runs
    runs.close()


@pytest.fixture
def quantised_covariance(pool):
    return pool.get("quantised_covariance")


@pytest.fixture
def covariance_fix(pool):
    return pool.get("covariance_fix")


@pytest.fixture
def tracker_outage(pool):
    return pool.get("tracker_outage")


@pytest.mark.slow
def test_quantised_covariance_rejects_about_half_and_toggles_6_7(quantised_covariance):
    code, m = quantised_covariance
    assert code == 0
    assert 35.0 <= m["tracker_rejections_pct"] <= 65.0          # Fig 15: "roughly 50 %"
    assert m["attitude_status_toggles_6_7"] > 50 and set(m["attitude_status_seconds"]) <= {"6", "7"}
    assert m["attitude_resets"] == 0                            # 50 consecutive zeros: very unlikely
    assert m["attitude_error_rms_arcsec"] < 20.0                # the rejections are cosmetic


@pytest.mark.slow
def test_covariance_fix_removes_the_rejections(covariance_fix):
    code, m = covariance_fix
    assert code == 0 and m["tracker_rejections_pct"] < 2.0 and m["attitude_resets"] == 0


@pytest.mark.slow
def test_tracker_outage_longer_than_50_s_resets_once_and_recovers(tracker_outage):
    code, m = tracker_outage
    assert code == 0 and m["attitude_resets"] == 1
    assert m["attitude_error_max_arcsec"] < 60.0 and m["tracker_only_seconds"] == 0


@pytest.mark.slow
def test_monte_carlo_ensemble_nees_inside_its_interval_for_build49(tmp_path):
    """CI-sized version of the 20-seed EA-spin ensemble (profiles/ea_spin_monte_carlo.toml, 1 h per
    seed): 6 seeds of 600 s, scored after 200 s, through `hil montecarlo`."""
    text = (ROOT / "profiles" / "ea_spin_monte_carlo.toml").read_text()
    short = tmp_path / "ea_spin_mc_short.toml"
    short.write_text(text.replace("duration_s = 3600.0", "duration_s = 600.0").replace("warmup_s = 3000.0",
                                                                                         "warmup_s = 200.0"))
    assert "duration_s = 600.0" in short.read_text() and "warmup_s = 200.0" in short.read_text()
    out = tmp_path / "mc"
    subprocess.run([sys.executable, "-m", "harness.cli", "montecarlo", str(short), "--fsw", "build49", "--seeds", "6",
                    "--jobs", "2", "--out", str(out), "--no-progress", "--no-figures"], cwd=ROOT, capture_output=True,
                   timeout=900)
    nees = json.loads((out / "ensemble.json").read_text())["consistency"]["nees"]
    assert nees["runs"] == 6 and nees["samples"] >= 6 * 390
    assert nees["run_bound_low"] < nees["mean"] < nees["run_bound_high"], nees["run_means"]
    assert nees["per_second_fraction_in_bounds"] > 0.5
