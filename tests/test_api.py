"""The Python API (harness.run, RunOptions, RunResult, load_run, HilError), on real runs."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

import harness
from harness import netns
from icd.framing import make_framing
from icd.messages import ImuPull

needs_unshare = pytest.mark.skipif(not netns.unshare_available(), reason="unshare -rn not permitted here")
# paper_burst scores after a 450 s warm-up; 500 s holds its first bursts after it
SECONDS = 500.0


@pytest.fixture(scope="module")
def build49_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("api49")
    return harness.run("paper_burst", fsw="build49", duration=SECONDS, out_dir=out, progress=False, figures=False)


def test_a_shipped_profile_runs_by_name_with_a_typed_result(build49_run):
    result = build49_run
    assert isinstance(result, harness.RunResult) and result.exit_code == 0 and result.passed
    assert all(isinstance(c, harness.CriterionResult) and c.passed for c in result.criteria)
    assert result.metrics["time_tag_error_rms_ms"] < 1.0          # the paper's claim for Build 4.9
    on_disk = json.loads((result.out_dir / "summary.json").read_text())
    assert on_disk == result.summary.to_dict() and on_disk["fsw"] == "build49"


def test_a_failing_fsw_names_its_failing_criteria(tmp_path):
    result = harness.run("paper_burst", fsw="build47", duration=SECONDS, out_dir=tmp_path, progress=False,
                         figures=False)
    assert result.exit_code == 1 and not result.passed and not result.broken
    failed = {c.name for c in result.failed_criteria}
    assert any("1 ms RMS" in name for name in failed)               # Build 4.7 tags at the pull
    assert result.metrics["time_tag_error_rms_ms"] > 1.0
    assert all(name in repr(result) for name in failed) and "FAILED" in repr(result)


def test_load_run_streams_the_recording_back(build49_run):
    recorded = harness.load_run(build49_run.out_dir)
    assert recorded.summary == build49_run.summary
    assert recorded.metadata["fsw"] == "build49"
    seconds = [r.second for r in recorded.records()]
    start = int(recorded.metadata["start_met"])
    assert seconds[1:-1] == list(range(start, start + int(SECONDS)))   # preamble, every frame, STOP's
    assert sum(len(b.records) for b in recorded.batches(128)) == len(seconds)
    assert [e.kind for e in recorded.events()][:1] == ["fsw_ready"]


@pytest.mark.parametrize("field, value", [("link", "usb"), ("clock", "sundial"), ("framing", "spi")])
def test_bad_options_raise_one_error_naming_the_field(field, value):
    with pytest.raises(harness.OptionsError, match=f"RunOptions.{field}: '{value}'") as caught:
        harness.RunOptions(**{field: value})
    assert isinstance(caught.value, harness.HilError) and isinstance(caught.value, ValueError)


def test_options_that_do_not_go_together_are_refused():
    with pytest.raises(harness.OptionsError, match="framing: canfd does not run on link serial"):
        harness.RunOptions(link="serial", framing="canfd")
    with pytest.raises(harness.OptionsError, match="serial_url: needs link serial"):
        harness.RunOptions(link="can", serial_url="socket://localhost:1")
    with pytest.raises(harness.OptionsError, match="no_such_option"):
        harness.run("paper_burst", no_such_option=1)


def test_every_bench_error_is_a_hil_error(tmp_path):
    with pytest.raises(harness.HilError, match="nope.toml"):
        harness.load_profile(tmp_path / "nope.toml")
    with pytest.raises(harness.HilError, match="no such recording"):
        harness.load_run(tmp_path)
    from icd.messages import CorruptMessage
    from icd.transport import LinkConfigError
    assert issubclass(CorruptMessage, harness.HilError) and issubclass(LinkConfigError, harness.HilError)
    assert issubclass(harness.ProfileError, harness.HilError) and issubclass(netns.NetnsError, harness.HilError)


def test_enums_name_the_icd_framings_and_default_per_link():
    for framing in harness.Framing:
        assert make_framing(framing.value).__class__.__name__      # every value is an icd framing
    assert harness.RunOptions(link="can").framing is harness.Framing.CAN_FD
    assert harness.RunOptions().framing is harness.Framing.SERIAL
    assert harness.RunOptions(link=harness.Link.CAN, framing="can").can_fd is False


@needs_unshare
@pytest.mark.parametrize("framing", ["canfd", "can"])
def test_can_runs_from_the_api_in_a_private_namespace_of_their_own(tmp_path, framing):
    """The caller stays on its own network; the run's bus carried the framing asked for."""
    own_namespace = os.readlink("/proc/self/ns/net")
    short = harness.load_profile("paper_burst").model_copy(update={"criteria": ()})   # 6 s: inside the warm-up
    result = harness.run(short, link="can", framing=framing, duration=6.0, out_dir=tmp_path, progress=False,
                         figures=False)
    assert os.readlink("/proc/self/ns/net") == own_namespace
    assert not result.broken, result.broken_detail
    assert result.summary.link == framing
    pulls = [data for record in harness.load_run(tmp_path).records()
             for can_id, data in zip(record.down.can_id, record.down.data) if can_id == ImuPull.CAN_ID]
    if framing == "canfd":                   # one frame per pull, 100 pulls a second
        assert len(pulls) == 600 and len({len(d) for d in pulls}) == 1 and len(pulls[0]) > 8
    else:                                    # each pull segmented into 8-byte frames
        assert len(pulls) > 600 and max(len(d) for d in pulls) == 8


def test_the_documented_example_runs_as_written(tmp_path):
    """docs/API.md's example block, run as a user would paste it (from another folder)."""
    import re
    import subprocess
    import sys
    from pathlib import Path
    doc = (Path(__file__).resolve().parent.parent / "docs" / "API.md").read_text()
    example = re.search(r"## Example.*?```python\n(.*?)```", doc, re.S).group(1)
    done = subprocess.run([sys.executable, "-c", example], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "Build 4.9: PASS" in done.stdout and "Build 4.7 fails time tags within 1 ms RMS" in done.stdout
    stale = int(re.search(r"stale pulls the emulator recorded as truth: (\d+)", done.stdout).group(1))
    assert stale > 0                                  # the -50 ppm clock's bursts hold stale pulls
    assert "refused: RunOptions.link: 'usb'" in done.stdout
    assert (tmp_path / "out" / "api-example" / "report.html").is_file()


def test_a_run_within_the_warm_up_is_refused_before_it_starts(tmp_path):
    with pytest.raises(harness.OptionsError, match="within the 450 s scoring warm-up"):
        harness.run("paper_burst", duration=100, out_dir=tmp_path)
    assert not (tmp_path / "run.mcap").exists()
