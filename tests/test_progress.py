"""A run's progress away from a terminal: one meter line per interval, not a bar's carriage returns."""
from __future__ import annotations

import io
import re
import shlex
import sys

import harness.progress as progress
from harness.options import RunOptions
from harness.profile import parse_profile
from harness.runner import run
from test_runner import CRASHER, PROFILE_TOML


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_log_gets_one_line_per_interval_with_the_count_and_the_time_left(monkeypatch):
    clock = iter([0.0, 30.0, 59.0, 61.0, 90.0, 130.0])       # construction, then one reading per update
    monkeypatch.setattr(progress.time, "perf_counter", lambda: next(clock))
    log = io.StringIO()
    bar = progress.Progress(500, "s", "MET", stream=log)
    for _ in range(5):
        bar.update(10)
    bar.close()
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    # due at 60 s (the update read at 61 s: 30 done) and 60 s after that (130 s: 50 done)
    assert [re.search(r"(\d+)/500", line).group(1) for line in lines] == ["30", "50"]
    assert all(line.startswith("hil: MET:") for line in lines)
    left = int((500 - 30) * 61.0 / 30)      # 470 more at the mean rate so far, 30 per 61 s
    assert f"01:01<{left // 60:02d}:{left % 60:02d}" in lines[0]


def test_a_terminal_gets_the_bar_and_a_disabled_one_nothing():
    terminal, log = _Terminal(), io.StringIO()
    for stream, enabled in ((terminal, True), (log, False)):
        bar = progress.Progress(3, "s", "MET", enabled=enabled, stream=stream)
        bar.update(3)
        bar.close()
    assert "\rMET:" in terminal.getvalue() and "hil:" not in terminal.getvalue()     # tqdm's bar, no lines
    assert log.getvalue() == ""


def test_a_run_away_from_a_terminal_logs_its_progress(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(progress, "LINE_INTERVAL_S", 0.0)
    cmd = f"{shlex.quote(sys.executable)} -c {shlex.quote(CRASHER)}"     # ACKs 5 seconds, then exits
    run(parse_profile(PROFILE_TOML, "test.toml"), RunOptions(fsw=cmd, out_dir=tmp_path, figures=False,
                                                             duration=30.0, progress=True))
    counts = [int(m) for m in re.findall(r"hil: MET:.*?(\d+)/30 ", capsys.readouterr().err)]
    assert counts and counts == sorted(counts) and 1 <= counts[0] and counts[-1] <= 30


def test_a_closed_log_stops_the_lines_not_the_run(monkeypatch):
    class _Gone(io.StringIO):
        def write(self, text):
            raise BrokenPipeError("the reader went away")
    monkeypatch.setattr(progress, "LINE_INTERVAL_S", 0.0)
    bar = progress.Progress(10, "s", "MET", stream=_Gone())
    for _ in range(10):
        bar.update()                    # raises nothing
    bar.close()
    assert bar.done == 10 and not bar.lines
