"""The issue's "done when": the paper's burst profile, run by the `hil` command as a user would,
fails Build 4.7 with the failing criteria named and passes Build 4.9, over serial and over CAN.

The four runs (build, link) start together when the module's first test starts, one per core at
a time (tests/run_pool.py); each test waits for its own."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from harness import netns
from run_pool import RunPool, param, selected

ROOT = Path(__file__).parent.parent
BURST = ROOT / "profiles" / "paper_burst.toml"
LINK_NAMES = {"serial": "serial", "can": "canfd"}   # summary.json names the framing: CAN FD by default
# 700 s keep one scored burst (warm-up 450 s); the whole profile is `make bench`'s to time
DURATION = {"build47": ("--duration", "700"), "build49": ()}


def hil(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "harness.cli", *args, "--no-progress"], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def run_burst(fsw: str, link: str, out: Path, *duration: str) -> tuple[subprocess.CompletedProcess, dict, Path]:
    done = hil("run", str(BURST), "--fsw", fsw, "--link", link, "--out", str(out), *duration, cwd=ROOT)
    return done, json.loads((out / "summary.json").read_text()), out


def _can_skip(link: str) -> None:
    if link == "can" and not netns.unshare_available():
        pytest.skip("no private network namespace here for udp_multicast")


@pytest.fixture(scope="module")
def pool(request, tmp_path_factory):
    runs = RunPool()
    for item in selected(request):
        link = param(item, "link")
        for fsw in DURATION:
            if f"{fsw}_run" in item.fixturenames and (fsw, link) not in runs.futures \
                    and (link != "can" or netns.unshare_available()):
                runs.submit((fsw, link), run_burst, fsw, link, tmp_path_factory.mktemp(f"{fsw}-{link}"), *DURATION[fsw])
    yield runs
    runs.close()


@pytest.fixture
def build47_run(pool, link):
    _can_skip(link)
    return pool.get(("build47", link))


@pytest.fixture
def build49_run(pool, link):
    _can_skip(link)
    return pool.get(("build49", link))


@pytest.mark.slow
@pytest.mark.parametrize("link", ["serial", "can"])
def test_build47_fails_the_burst_profile_with_the_failures_named(link, build47_run):
    done, summary, out = build47_run
    assert done.returncode == 1, done.stdout + done.stderr
    failed = [c["name"] for c in summary["criteria"] if not c["passed"]]
    # the paper's defects, each caught: MET tags, spikes at skips, two rejections per stale, no skip detection
    assert set(failed) >= {"time tags within 1 ms RMS (the paper's claim for Build 4.9)",
                           "no rate spike above 0.01 deg/s", "no valid IMU sample rejected",
                           "every skipped message detected"}
    for name in failed:
        assert name in done.stdout
    metrics = summary["metrics"]
    assert metrics["rejected_samples"] == 2 * metrics["stale_truth"]
    assert (summary["fsw"], summary["link"], summary["passed"]) == ("build47", LINK_NAMES[link], False)
    for name in ("run.mcap", "junit.xml", "report.html"):
        assert (out / name).stat().st_size > 0


@pytest.mark.slow
@pytest.mark.parametrize("link", ["serial", "can"])
def test_build49_passes_the_burst_profile(link, build49_run):
    done, summary, _ = build49_run
    assert done.returncode == 0, done.stdout + done.stderr
    metrics = summary["metrics"]
    assert summary["passed"] and all(c["passed"] for c in summary["criteria"])
    assert metrics["time_tag_error_rms_ms"] < 1.0 and metrics["rate_spikes"] == 0
    assert metrics["stale_truth"] > 0 and metrics["skipped_truth"] > 0   # there were bursts to handle
    assert set(metrics["messages_per_second"]) <= {"99", "100", "101"}
