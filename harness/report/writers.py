"""Run reports: summary.json (machine), junit.xml (CI), report.html (people; self-contained)."""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

from harness.report.collect import FigureData
from harness.report.html import RecordingInfo, render_html
from harness.scoring import Summary

SUMMARY_KEYS = ("passed", "profile", "fsw", "link", "clock", "seed", "sim_seconds", "wall_seconds",
                "criteria", "metrics", "broken", "faults", "notes")


def summary_json(summary: Summary) -> str:
    data = summary.to_dict()
    return json.dumps({k: data[k] for k in SUMMARY_KEYS}, indent=2, allow_nan=False)


def _value(v) -> str:
    return "missing" if v is None else f"{v:g}"


def junit_xml(summary: Summary) -> bytes:
    """One testcase per criterion (failure: value vs limit); a broken run adds a failing case."""
    suite_name = f"hil.{summary.profile or 'run'}"
    cases = [(c.name, None if c.passed else f"value {_value(c.value)} vs limit {c.limit:g} {c.unit}".rstrip())
             for c in summary.criteria]
    if summary.broken:
        cases.append(("run completed", f"broken: {summary.broken}"))
    properties = {key: getattr(summary, key) for key in ("fsw", "link", "clock", "seed", "sim_seconds")}
    return junit_document(suite_name, cases, properties, summary.wall_seconds or 0.0)


def junit_document(suite_name: str, cases: list[tuple[str, str | None]], properties: dict,
                   time_s: float) -> bytes:
    """A JUnit XML document of one suite: (name, failure message or None) per test case."""
    failures = sum(1 for _, failure in cases if failure)
    suite = ET.Element("testsuite", name=suite_name, tests=str(len(cases)), failures=str(failures),
                       errors="0", time=f"{time_s:.3f}")
    props = ET.SubElement(suite, "properties")
    for key, value in properties.items():
        ET.SubElement(props, "property", name=key, value=str(value))
    for name, failure in cases:
        case = ET.SubElement(suite, "testcase", classname=suite_name, name=name, time="0")
        if failure:
            ET.SubElement(case, "failure", message=failure).text = failure
    root = ET.Element("testsuites", tests=str(len(cases)), failures=str(failures))
    root.append(suite)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def write_reports(rec: RecordingInfo, summary: Summary, figures: FigureData | None,
                  out_dir: str | Path) -> dict[str, Path]:
    """figures None: report.html says the plots were not drawn (--no-figures)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"summary": out / "summary.json", "junit": out / "junit.xml", "report": out / "report.html"}
    paths["summary"].write_text(summary_json(summary))
    paths["junit"].write_bytes(junit_xml(summary))
    if figures is None:
        paths["report"].write_text(render_html(rec, summary, None))
        return paths
    # matplotlib (~0.3 s to import) only for a report with plots: --no-figures runs never load it
    from harness.report.figures import all_figures
    from harness.report.figures_attitude import attitude_figures
    from harness.report.figures_control import control_figures
    att = attitude_figures(figures) if figures.has_attitude else None
    ctl = control_figures(figures) if figures.control.seen else None
    paths["report"].write_text(render_html(rec, summary, all_figures(figures), att, ctl))
    return paths
