"""The bench as a user installs it: a built wheel (not the editable checkout) in a fresh venv,
run from outside the repository with a shipped profile by name."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def venv(tmp_path_factory) -> Path:
    """A venv that sees this interpreter's dependencies but holds its own copy of the bench."""
    base = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(base), str(ROOT)],
                   check=True, capture_output=True)
    (wheel,) = base.glob("messenger_hil-*.whl")
    env = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(env)], check=True)
    subprocess.run([env / "bin" / "pip", "install", "-q", "--no-deps", str(wheel)], check=True, capture_output=True)
    return env


def test_the_installed_bench_is_the_wheel_not_the_checkout(venv, tmp_path):
    code = "import harness, fsw_under_test.attitude, icd; print(harness.__file__); print(icd.__file__)"
    out = subprocess.run([venv / "bin" / "python", "-c", code], cwd=tmp_path, check=True, capture_output=True,
                         text=True).stdout.split()
    assert all(path.startswith(str(venv)) for path in out), out
    listed = subprocess.run([venv / "bin" / "python", "-c", "from harness.profile import shipped_profiles; "
                             "print(' '.join(sorted(shipped_profiles())))"], cwd=tmp_path, check=True,
                            capture_output=True, text=True).stdout.split()
    assert set(listed) == {p.stem for p in (ROOT / "profiles").glob("*.toml")}
    assert len(list((venv / "lib").glob("python*/site-packages/icd/messenger_hil.dbc"))) == 1
    site = next((venv / "lib").glob("python*/site-packages"))
    assert (site / "harness" / "foxglove" / "messenger-hil-layout.json").read_bytes() == \
        (ROOT / "docs" / "foxglove" / "messenger-hil-layout.json").read_bytes()
    assert {p.name for p in (site / "harness" / "recording" / "foxglove_schemas").iterdir()} >= \
        {"Log.json", "FrameTransform.json", "NOTICE"}


def test_hil_runs_a_shipped_profile_by_name_from_another_folder(venv, tmp_path):
    """The built-in FSW starts from the installed package (its attitude subpackage included) and
    the shipped paper_burst passes past its warm-up."""
    done = subprocess.run([venv / "bin" / "hil", "run", "paper_burst", "--duration", "600", "--out", "o",
                           "--no-progress"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["passed"] and summary["fsw"] == "build49" and summary["sim_seconds"] == 600
    assert (tmp_path / "o" / "fsw.stderr.log").read_text() == ""


def test_hil_montecarlo_takes_a_shipped_profile_by_name_and_a_relative_out(venv, tmp_path):
    """Each seed's run lands in --out, relative to where hil was started (not where its runs work)."""
    done = subprocess.run([venv / "bin" / "hil", "montecarlo", "paper_burst", "--seeds", "1", "--duration", "500",
                           "--out", "mc", "--no-progress", "--no-figures"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode in (0, 1), done.stdout + done.stderr
    (run,) = json.loads((tmp_path / "mc" / "ensemble.json").read_text())["runs"]
    assert not run["broken"] and (tmp_path / "mc" / "seed_1" / "summary.json").exists()
    assert (tmp_path / "mc" / "profile.toml").read_bytes() == (ROOT / "profiles" / "paper_burst.toml").read_bytes()


def test_an_unknown_profile_name_lists_the_shipped_ones(venv, tmp_path):
    done = subprocess.run([venv / "bin" / "hil", "run", "no_such_profile", "--no-progress"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "no_such_profile" in done.stderr and "paper_burst" in done.stderr
