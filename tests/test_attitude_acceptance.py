"""Issue 3's acceptance through the bench as a user runs it: `hil run` with Build 4.9 over serial,
scored against the emulator's truth (the profiles state the limits; here they are checked too)."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent


def run_profile(name: str, out: Path, fsw: str = "build49") -> tuple[int, dict]:
    done = subprocess.run([sys.executable, "-m", "harness.cli", "run", str(ROOT / "profiles" / f"{name}.toml"),
                           "--fsw", fsw, "--out", str(out), "--no-progress"],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    return done.returncode, json.loads((out / "summary.json").read_text())["metrics"]


@pytest.mark.slow
def test_quantised_covariance_rejects_about_half_and_toggles_6_7(tmp_path):
    code, m = run_profile("quantised_covariance", tmp_path)
    assert code == 0
    assert 35.0 <= m["tracker_rejections_pct"] <= 65.0          # Fig 15: "roughly 50 %"
    assert m["attitude_status_toggles_6_7"] > 50 and set(m["attitude_status_seconds"]) <= {"6", "7"}
    assert m["attitude_resets"] == 0                            # 50 consecutive zeros: very unlikely
    assert m["attitude_error_rms_arcsec"] < 20.0                # the rejections are cosmetic


@pytest.mark.slow
def test_covariance_fix_removes_the_rejections(tmp_path):
    code, m = run_profile("covariance_fix", tmp_path)
    assert code == 0 and m["tracker_rejections_pct"] < 2.0 and m["attitude_resets"] == 0


@pytest.mark.slow
def test_tracker_outage_longer_than_50_s_resets_once_and_recovers(tmp_path):
    code, m = run_profile("tracker_outage", tmp_path)
    assert code == 0 and m["attitude_resets"] == 1
    assert m["attitude_error_max_arcsec"] < 60.0 and m["tracker_only_seconds"] == 0
