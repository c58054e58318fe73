"""summary.json / junit.xml / report.html from a scored synthetic run; envelopes of long series."""
from __future__ import annotations

import base64
import json
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from harness.analysis import RunAnalysis
from harness.recording import RunReader, batches
from harness.report import RecordingInfo
from harness.report.envelope import MAX_BINS, Envelope
from harness.profile import Criterion
from harness.scoring import ScoringSetup
from harness.scoring.joins import TruthJoiner
from synthetic_runs import START, Synthetic, record, records

CRITERIA = [Criterion(metric="time_tag_error_max_ms", max=2.0), Criterion(metric="stale_truth", max=0),
            Criterion(metric="no_such_metric", min=1)]
SUMMARY_KEYS = {"passed", "profile", "fsw", "link", "clock", "seed", "sim_seconds", "wall_seconds", "notes",
                "criteria", "metrics", "broken", "faults"}


def _make_reports(tmp_path, stop):
    path = tmp_path / "run.mcap"
    record(path, Synthetic(seconds=30, stale={1000, 1101, 1202}, skip={999, 1100, 1201}), stop=stop)
    reader = RunReader(path)
    analysis = RunAnalysis(ScoringSetup(START, 1.0, None, CRITERIA, "synthetic", "perfect", "serial", "virtual", 7),
                           30.0, tmp_path / "out")
    for r in reader.records():
        analysis.add(r)
    summary, paths = analysis.finish(reader.events, RecordingInfo(str(path), reader.metadata, reader.versions,
                                                                  reader.complete))
    return None, summary, paths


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
    assert all(set(c) == {"name", "value", "limit", "passed", "unit"} for c in data["criteria"])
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
    s = Synthetic(seconds=4, skip={150}, stale={151})
    joins = [j for j in (TruthJoiner().add(b) for b in batches(records(s), 32))]
    dt = joins[0].pull_dt_ms
    assert dt[150] == 20.0 and dt[151] == 0.0
    assert set(np.delete(dt[1:], [149, 150]).tolist()) == {10.0}


def test_an_80_hour_series_keeps_one_spike_in_bounded_bins():
    seconds = 290_000
    t = START + np.arange(seconds, dtype=float)
    y = np.full(seconds, 10.0)
    y[123_457] = 20.0                              # one skip's 20 ms in 80 hours
    env = Envelope(START, seconds)
    for a in range(0, seconds, 3_600):            # fed an hour at a time, as a run does
        env.add(t[a:a + 3_600], y[a:a + 3_600])
    x, lo, hi, mean = env.series()
    assert env.bins <= MAX_BINS + 1 and not env.exact
    assert hi.max() == 20.0 and lo.min() == 10.0 and np.sum(hi == 20.0) == 1
    assert x[np.argmax(hi)] == pytest.approx(t[123_457], abs=env.width)
    assert mean.max() == pytest.approx(10.0 + 10.0 / np.ceil(seconds / MAX_BINS), rel=0.05)


def test_no_legend_covers_the_data(tmp_path, monkeypatch):
    """Every legend of every figure (IMU and attitude reports) lies outside its axes."""
    import harness.report.figures as figures
    import harness.report.figures_attitude as figures_attitude
    from harness.analysis import analyse_recording
    from synthetic_attitude import ARCSEC, AttitudeRun, record_attitude
    captured = []

    def keep(fig):
        fig.canvas.draw()
        for ax in fig.axes:
            legend = ax.get_legend()
            if legend is not None:
                captured.append((ax.get_title() or fig.axes[0].get_title(), legend.get_window_extent(),
                                 ax.get_window_extent()))
        return b""
    monkeypatch.setattr(figures, "png", keep)
    monkeypatch.setattr(figures_attitude, "png", keep)
    (tmp_path / "imu").mkdir()
    _make_reports(tmp_path / "imu", stop=True)
    rng = np.random.default_rng(3)
    run = AttitudeRun(seconds=120, att_error=rng.standard_normal((120, 3)) * 5 * ARCSEC,
                      bias_error=rng.standard_normal((120, 3)) * 0.01, chi2=rng.chisquare(3, 120))
    (tmp_path / "att").mkdir()
    record_attitude(tmp_path / "att" / "run.mcap", run)
    analyse_recording(tmp_path / "att" / "run.mcap", tmp_path / "att")
    assert len(captured) >= 6
    covering = [title for title, legend, axes in captured if legend.overlaps(axes)]
    assert covering == []
