"""The bench's pytest plugin (entry point pytest11 "hil"): a `hil_run` fixture that runs a profile
against an FSW and returns the typed RunResult, so that a user's test reads

    def test_my_fsw(hil_run):
        result = hil_run("paper_burst", fsw="./my_fsw --port {serial_url}", duration=600)
        assert result.passed

Command-line options choose the link and the default FSW for every hil_run of a session; a
failing test's report lists each of its runs with the failing criteria and the output folder.
"""
from __future__ import annotations

from pathlib import Path

import pytest

RUNS_KEY = pytest.StashKey[list]()


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("hil", "messenger-hil bench runs (the hil_run fixture)")
    group.addoption("--hil-fsw", default=None, help="FSW for every hil_run that names none (default build49)")
    group.addoption("--hil-link", choices=("serial", "can"), default=None, help="link for every hil_run (default serial)")
    group.addoption("--hil-classic-can", action="store_true", help="classic CAN framing on --hil-link can")
    group.addoption("--hil-clock", choices=("virtual", "realtime"), default=None, help="default virtual")
    group.addoption("--hil-out", type=Path, default=None,
                    help="keep every run's outputs under this folder (default: the test's tmp_path)")


@pytest.fixture
def hil_run(request: pytest.FixtureRequest, tmp_path: Path):
    """hil_run(profile, fsw=None, **RunOptions fields) -> RunResult; each call its own out_dir."""
    from harness.api import run
    config = request.config
    keep = config.getoption("--hil-out")
    base = Path(keep) / request.node.name if keep else tmp_path
    runs = request.node.stash.setdefault(RUNS_KEY, [])

    def call(profile, fsw: str | None = None, **options):
        defaults = {"link": config.getoption("--hil-link"), "clock": config.getoption("--hil-clock")}
        if config.getoption("--hil-classic-can"):
            defaults["framing"] = "can"
        options = {**{k: v for k, v in defaults.items() if v is not None}, "progress": False, **options}
        options.setdefault("out_dir", base / f"run{len(runs) + 1}")
        result = run(profile, fsw=fsw or config.getoption("--hil-fsw") or "build49", **options)
        runs.append(result)
        return result

    return call


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    report = yield
    runs = item.stash.get(RUNS_KEY, [])
    if report.failed and runs and call.when == "call":
        report.sections.append(("hil runs", "\n".join(_describe(r) for r in runs)))
    return report


def _describe(result) -> str:
    lines = [f"{result.verdict} {result.summary.fsw} on {result.summary.link}: {result.out_dir}/report.html"]
    if result.broken:
        lines.append(f"  broke: {result.broken_detail}")
    lines += [f"  {c.describe()}" for c in result.failed_criteria]
    return "\n".join(lines)
