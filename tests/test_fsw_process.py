"""The FSW process ends with its run, and so does everything it started (its process group)."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from harness.profile import parse_profile
from harness.runner import RunOptions, run

PROFILE = '[run]\nname = "t"\nduration_s = 5.0\n'


def _running_with(marker: str) -> list[int]:
    """Pids of live (not zombie) processes whose command line holds marker."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if marker in cmdline and state != "Z":
            found.append(int(entry.name))
    return found


@pytest.mark.parametrize("tail, broken", [
    (f"exec {sys.executable} -m fsw_under_test.build49", False),   # a wrapper whose child outlives nothing
    ("exit 3", True),                                              # an FSW that dies at once
])
def test_children_of_the_fsw_do_not_outlive_the_run(tmp_path, tail, broken):
    marker = f"137.{os.getpid()}{len(tail)}"
    fsw = f"sh -c 'sleep {marker} & {tail}'"
    # a wrapper's build49 may start slowly on a loaded host; an FSW that dies is seen at once, not at the timeout
    options = RunOptions(fsw=fsw, out_dir=tmp_path, progress=False, figures=False, ready_timeout_s=20)
    result = run(parse_profile(PROFILE), options)
    assert bool(result.broken_detail) == broken, result.broken_detail
    assert _running_with(f"sleep {marker}") == []


BABBLERS = {"random bytes": "os.urandom(65536)", "no delimiter ever": "b'\\xff' * 65536"}


@pytest.mark.parametrize("kind", BABBLERS)
def test_a_babbling_fsw_is_cut_off_with_bounded_memory_and_disk(tmp_path, kind):
    """An FSW that floods the uplink breaks the run within a major frame's limit: the recording
    is finished (standard reader) and stays small, the harness's memory stays bounded."""
    import resource
    from harness.recording import RunReader
    from harness.link_session import UPLINK_LIMIT_BYTES
    script = tmp_path / "babble.py"
    script.write_text(f"import os, sys\nport = open(sys.argv[1], 'wb', buffering=0)\n"
                      f"while True:\n    port.write({BABBLERS[kind]})\n")
    fsw = f"{sys.executable} {script} {{serial_url}}"
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    options = RunOptions(fsw=fsw, out_dir=tmp_path, progress=False, figures=False, ready_timeout_s=20)
    result = run(parse_profile(PROFILE), options)
    assert result.broken_detail.startswith("the FSW sent over"), result.broken_detail
    assert result.summary.broken.startswith("fsw_babbling")
    size = (tmp_path / "run.mcap").stat().st_size
    assert size < 4 * UPLINK_LIMIT_BYTES
    reader = RunReader(tmp_path / "run.mcap")
    assert list(reader.records()) and reader.complete and "fsw_babbling" in [e.kind for e in reader.events]
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 200, f"harness peak RSS grew by {grown_mb:.0f} MB"
