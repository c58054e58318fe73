"""summary.json / junit.xml / report.html from a scored synthetic run; plotting speed."""
from __future__ import annotations

import base64
import json
import re
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from harness import plots
from harness.profile import Criterion
from harness.report import write_reports
from harness.run_data import RunData, Table, load_run
from harness.scoring import score
from icd.messages import SAMPLE_NEW, SAMPLE_RATE_VALID, SAMPLE_TAG_VALID
from synthetic_runs import START, Synthetic, record

CRITERIA = [Criterion(metric="time_tag_error_max_ms", max=2.0), Criterion(metric="stale_truth", max=0),
            Criterion(metric="no_such_metric", min=1)]
SUMMARY_KEYS = {"passed", "profile", "fsw", "link", "clock", "seed", "sim_seconds", "wall_seconds",
                "criteria", "metrics", "broken"}


def _make_reports(tmp_path, stop):
    path = tmp_path / "run.mcap"
    record(path, Synthetic(seconds=30, stale={1000, 1101, 1202}, skip={999, 1100, 1201}), stop=stop)
    run = load_run(path)
    summary = score(run, CRITERIA, warmup_s=1.0)
    return run, summary, write_reports(run, summary, tmp_path / "out")


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    return _make_reports(tmp_path_factory.mktemp("ok"), stop=True)


@pytest.fixture(scope="module")
def broken_reports(tmp_path_factory):
    return _make_reports(tmp_path_factory.mktemp("broken"), stop=False)


def test_summary_json_has_exactly_the_contract_keys(reports):
    _, summary, paths = reports
    data = json.loads(paths["summary"].read_text())
    assert set(data) == SUMMARY_KEYS
    assert all(set(c) == {"name", "value", "limit", "passed"} for c in data["criteria"])
    assert [c["passed"] for c in data["criteria"]] == [True, False, False]
    assert data["criteria"][1]["value"] == 3 and data["criteria"][1]["limit"] == 0
    assert data["passed"] is False and data["broken"] is None and data["seed"] == 7
    assert data["metrics"]["messages_per_second"] == {"100": 29}


def test_junit_has_one_testcase_per_criterion(reports):
    _, _, paths = reports
    root = ET.parse(paths["junit"]).getroot()
    cases = root.findall(".//testcase")
    assert len(cases) == len(CRITERIA)
    failures = [c.find("failure") for c in cases]
    assert failures[0] is None
    assert "value 3 vs limit 0" in failures[1].get("message")
    assert "missing" in cases[2].get("name") and "missing" in failures[2].get("message")
    assert root.find("testsuite").get("failures") == "2"


def test_broken_run_adds_a_failing_testcase_and_banner(broken_reports):
    _, summary, paths = broken_reports
    cases = ET.parse(paths["junit"]).getroot().findall(".//testcase")
    assert len(cases) == len(CRITERIA) + 1
    assert summary.broken in cases[-1].find("failure").get("message")
    html = paths["report"].read_text()
    assert f'<div class="broken">Run broken: {summary.broken.replace(chr(39), "&#x27;")}</div>' in html


def test_report_html_is_self_contained_with_the_plots(reports):
    _, _, paths = reports
    html = paths["report"].read_text()
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)
    assert len(images) == 5
    assert all(base64.b64decode(i).startswith(b"\x89PNG\r\n\x1a\n") for i in images)
    assert not re.search(r'(?:src|href)\s*=\s*["\'](?!data:)', html)
    assert "http://" not in html and "https://" not in html and "<link" not in html
    assert "[run]" in html and "FAIL" in html


def test_pull_dt_shows_the_paper_pattern():
    """A skip reads a message two puts later (20 ms), the stale pull after it repeats it (0 ms)."""
    pos = np.arange(400)
    index = np.cumsum([0] + [2 if p == 150 else 0 if p == 151 else 1 for p in pos[1:]])
    pulls = Table("/truth/pull", pos * 0.01, pos * 0.0,
                  {"pull_seq": pos, "met": START + pos * 0.01, "time_tag": (index * 2500) % 65536})
    run = RunData("mem", {"/truth/pull": pulls}, {}, True)
    _, dt = plots.pull_dt(run)
    assert dt[149] == 20.0 and dt[150] == 0.0
    assert set(np.delete(dt, [149, 150]).tolist()) == {10.0}


def _big_run(seconds: int = 1000) -> RunData:
    n = seconds * 100
    pos = np.arange(n)
    met = START + pos * 0.01 + 0.01
    rng = np.random.default_rng(1)
    idx = pos - (rng.random(n) < 0.002).cumsum() + (rng.random(n) < 0.002).cumsum()
    idx = np.maximum.accumulate(idx)
    sm = START + 0.005 + idx * 0.01
    msgs = np.unique(idx)
    seconds_col = np.arange(START, START + seconds)
    flags = np.full(n, SAMPLE_NEW | SAMPLE_TAG_VALID | SAMPLE_RATE_VALID)
    per_second = {"second": seconds_col, "messages": np.full(seconds, 100)}
    t = seconds_col * 1.0
    tables = {
        "/truth/pull": Table("", met, met, {
            "pull_seq": pos, "met": met, "index": idx, "stale": np.r_[False, idx[1:] == idx[:-1]],
            "skipped": np.r_[0, np.maximum(np.diff(idx) - 1, 0)], "time_tag": (idx * 2500) % 65536,
            "sample_met": sm}),
        "/truth/imu_message": Table("", msgs * 0.01, msgs * 0.0, {
            "index": msgs, "sample_met": START + 0.005 + msgs * 0.01,
            "body_angle": np.outer(msgs * 0.01, [0, 1e-3, 0]), "imu_clock": msgs * 0.01}),
        "/fsw/sample": Table("", met, met, {
            "pull_seq": pos, "flags": flags, "time_tag": sm + rng.normal(0, 1e-5, n),
            "rate": np.tile([0, 1e-3, 0], (n, 1))}),
        "/truth/second": Table("", t, t, dict(per_second)),
        "/fsw/second": Table("", t, t, dict(per_second)),
    }
    return RunData("mem", tables, {}, True)


def test_figures_for_a_1000_s_run_take_under_5_s():
    run = _big_run()
    began = time.perf_counter()
    figures = plots.all_figures(run, START, START + 10)
    assert time.perf_counter() - began < 5.0
    assert len(figures) == 5 and all(png.startswith(b"\x89PNG") for png in figures.values())
