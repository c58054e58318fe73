"""The pytest plugin (entry point pytest11 "hil"): a user's own test file with the hil_run fixture,
run by pytest in a subprocess as the user would run it."""
from __future__ import annotations

import sys
from importlib.metadata import entry_points

pytest_plugins = ["pytester"]

USER_TESTS = '''
import json

def test_build49_meets_the_paper(hil_run):
    result = hil_run("paper_burst", duration=500)
    assert result.passed
    assert json.loads((result.out_dir / "summary.json").read_text())["fsw"] == result.summary.fsw

def test_build47_meets_the_paper(hil_run):
    result = hil_run("paper_burst", fsw="build47", duration=500)
    assert result.passed
'''


def test_the_plugin_is_registered_by_its_entry_point():
    assert [e.value for e in entry_points(group="pytest11") if e.name == "hil"] == ["harness.pytest_plugin"]


def test_a_user_test_passes_and_fails_as_it_should_and_shows_the_failing_criteria(pytester):
    pytester.makepyfile(test_user=USER_TESTS)
    outcome = pytester.runpytest_subprocess("-p", "no:cacheprovider", "--hil-out", str(pytester.path / "runs"))
    outcome.assert_outcomes(passed=1, failed=1)
    text = outcome.stdout.str()
    # the failure shows the criteria Build 4.7 fails (its MET-at-pull tags) and where its outputs are
    assert "hil runs" in text and "FAILED" in text and "1 ms RMS" in text
    assert (pytester.path / "runs" / "test_build47_meets_the_paper" / "run1" / "report.html").is_file()


def test_command_line_options_choose_the_fsw_of_every_run(pytester):
    pytester.makepyfile(test_user='''
def test_any(hil_run):
    result = hil_run("paper_burst", duration=500)
    assert result.summary.fsw == "build47" and not result.passed
''')
    outcome = pytester.runpytest_subprocess("-p", "no:cacheprovider", "--hil-fsw", "build47")
    outcome.assert_outcomes(passed=1)


def test_a_command_line_fsw_gets_its_serial_port(pytester):
    """A user's FSW is a command line with {serial_url}: this one opens only the port it is given
    (Build 4.9 behind a wrapper that drops the bench's HIL_SERIAL_URL)."""
    pytester.makepyfile(my_fsw='''
import os, sys
os.environ["HIL_SERIAL_URL"] = sys.argv[sys.argv.index("--port") + 1]
os.execv(sys.executable, [sys.executable, "-m", "fsw_under_test.build49"])
''')
    pytester.makepyfile(test_user=f'''
def test_mine(hil_run):
    result = hil_run("paper_burst", fsw="{sys.executable} my_fsw.py --port {{serial_url}}", duration=500)
    assert result.passed, result.explain()
''')
    outcome = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    outcome.assert_outcomes(passed=1)
