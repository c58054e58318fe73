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
    result = run(parse_profile(PROFILE), RunOptions(fsw=fsw, out_dir=tmp_path, progress=False, ready_timeout_s=5))
    assert bool(result.broken_detail) == broken, result.broken_detail
    assert _running_with(f"sleep {marker}") == []
