"""report.html: one self-contained page (inline CSS, PNGs as data URIs, no external reference)."""
from __future__ import annotations

import base64
from dataclasses import dataclass
from html import escape

from harness.scoring import Summary

CSS = """body{font-family:sans-serif;margin:1.5em;max-width:1100px}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;padding:2px 8px;text-align:left}
.pass{background:#d4f7d4}.fail{background:#f9d0d0}.banner{font-size:1.6em;padding:.4em;margin:.5em 0}
.notes{background:#fff3cd;border:2px solid #b58900;padding:.3em .6em;margin:.5em 0}
.broken{background:#f4b400;font-size:1.3em;padding:.5em;border:3px solid #a00}
pre{background:#f4f4f4;padding:.5em;overflow:auto}
img{max-width:100%}"""


def _fmt(value) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict):
        return ", ".join(f"{k}: {v}" for k, v in value.items())
    return str(value)


def _rows(pairs, cls=None) -> str:
    return "".join(f"<tr{cls(p) if cls else ''}>" + "".join(f"<td>{escape(_fmt(c))}</td>" for c in p) + "</tr>"
                   for p in pairs)


def _criteria_table(summary: Summary) -> str:
    if not summary.criteria:
        return "<p>No criteria in the profile.</p>"
    rows = [(c.name, c.value, c.limit, c.unit, "PASS" if c.passed else "FAIL") for c in summary.criteria]
    body = _rows(rows, lambda r: f' class="{"pass" if r[4] == "PASS" else "fail"}"')
    return ("<table><tr><th>criterion</th><th>value</th><th>limit</th><th>unit</th><th>result</th></tr>"
            + body + "</table>")


def _metadata(rec: "RecordingInfo") -> str:
    meta = {k: v for k, v in rec.metadata.items() if k != "profile_text"}
    parts = ["<h2>Run metadata</h2><table>" + _rows(sorted(meta.items())) + "</table>",
             "<h3>Versions</h3><table>" + _rows(sorted(rec.versions.items())) + "</table>",
             f"<p>Recording: {escape(str(rec.path))} ({'complete' if rec.complete else 'NO FOOTER: cut short'})</p>"]
    if rec.metadata.get("profile_text"):
        parts.append("<h3>Profile</h3><pre>" + escape(rec.metadata["profile_text"]) + "</pre>")
    return "".join(parts)


def _figures(figures: dict[str, bytes] | str) -> str:
    if isinstance(figures, str):
        return figures
    return "".join(f"<h3>{escape(name)}</h3><img alt=\"{escape(name)}\" "
                   f"src=\"data:image/png;base64,{base64.b64encode(png).decode()}\">"
                   for name, png in figures.items())


ATTITUDE_KEYS = ("attitude_error_rms_arcsec", "attitude_error_max_arcsec", "bias_error_max_deg_h",
                 "bias_error_slope_max_deg_h_per_h", "bias_within_3sigma_fraction", "nees_mean", "nees_bound_low",
                 "nees_bound_high", "nees_effective_bound_low", "nees_effective_bound_high", "nis_mean",
                 "nis_bound_low", "nis_bound_high", "tracker_rejections_pct", "attitude_status_seconds",
                 "tracker_only_seconds", "attitude_resets", "misalignment_error_max_arcsec")


GROWTH_DEG_H_PER_H = 0.01   # a bias-error trend above this, per hour, is growth "as in Fig 2"


def bias_verdict(metrics: dict) -> str:
    """One sentence for the G&C reader: does the bias estimate leave its 3-sigma, and does it grow?"""
    slope, inside = metrics.get("bias_error_slope_max_deg_h_per_h"), metrics.get("bias_within_3sigma_fraction")
    if slope is None or inside is None:
        return "Too few scored seconds for a bias verdict."
    grows = "grows" if slope > GROWTH_DEG_H_PER_H else "does not grow"
    return (f"The bias error {grows} as in the paper's Fig 2 (largest trend {slope:.4g} deg/h per hour, "
            f"growth above {GROWTH_DEG_H_PER_H:g}) and stays inside the filter's 3-sigma in "
            f"{100 * inside:.0f} % of scored seconds (max error {_fmt(metrics.get('bias_error_max_deg_h'))} deg/h).")


def _attitude(summary: Summary, figures: dict[str, bytes] | None | str) -> str:
    """figures: the section's plots, None for no section, or the HTML saying they were not drawn."""
    if figures is None:
        return ""
    rows = [(k, summary.metrics.get(k)) for k in ATTITUDE_KEYS]
    return ("<h2>Attitude filter</h2>" f"<p><b>{escape(bias_verdict(summary.metrics))}</b></p><table>"
            + _rows(rows) + "</table>"
            f"<p>Scored from MET {_fmt(summary.metrics.get('attitude_scored_from_met'))}.</p>" + _figures(figures))


CONTROL_KEYS = ("spin_rate_dip_max_deg_s", "spin_rate_trend_deg_s_per_h", "bias_estimate_trend_deg_h_per_h",
                "spin_rate_after_command_mean_deg_s", "bias_estimate_after_command_deg_h", "pointing_error_max_deg",
                "wheel_momentum_max_nms", "tcm_dv_error_mm_s", "tcm_burn_time_s", "tcm_burn_time_error_ms",
                "tcm_dv_fsw_mm_s", "control_cycles", "wheel_commands_missing")


def _control(summary: Summary, figures: dict[str, bytes] | None | str) -> str:
    if figures is None:
        return ""
    rows = [(k, summary.metrics[k]) for k in CONTROL_KEYS if k in summary.metrics]
    return "<h2>Closed loop</h2><table>" + _rows(rows) + "</table>" + _figures(figures)


def _faults(summary: Summary) -> str:
    """The profile's injected faults, when and where, and the metrics that show what became of each."""
    if not summary.faults:
        return ""
    rows = [(f["fault"], f["what"], f["from_met"], f["until_met"],
             ", ".join(f"{k} = {_fmt(v)}" for k, v in f["evidence"].items())) for f in summary.faults]
    return ("<h2>Injected faults</h2><table><tr><th>fault</th><th>on</th><th>from MET</th><th>until MET</th>"
            "<th>evidence</th></tr>" + _rows(rows) + "</table>")


@dataclass
class RecordingInfo:
    """What the report says about the recording itself."""
    path: str
    metadata: dict[str, str]
    versions: dict[str, str]
    complete: bool


NOT_DRAWN = "<p>Not drawn: the run was asked for no figures (<code>--no-figures</code>).</p>"


def render_html(rec: RecordingInfo, summary: Summary, figures: dict[str, bytes] | None,
                attitude_figures: dict[str, bytes] | None = None,
                control_figures: dict[str, bytes] | None = None) -> str:
    verdict = "BROKEN" if summary.broken else ("PASS" if summary.passed else "FAIL")
    head = (f'<div class="banner {"pass" if summary.passed else "fail"}">{verdict}: '
            f"{escape(summary.profile)} — FSW {escape(summary.fsw)}, link {escape(summary.link)}, "
            f"clock {escape(summary.clock)}, seed {summary.seed}</div>")
    if summary.broken:
        head += f'<div class="broken">Run broken: {escape(summary.broken)}</div>'
    if summary.notes:                   # beside the verdict, never only deep in the tables
        head += ('<div class="notes"><b>Not judged by any criterion, but found:</b><ul>'
                 + "".join(f"<li>{escape(note)}</li>" for note in summary.notes) + "</ul></div>")
    info = (f"<p>{summary.sim_seconds:g} simulated s in {_fmt(summary.wall_seconds)} wall s; "
            f"scored from MET {_fmt(summary.metrics.get('scored_from_met'))}.</p>")
    if figures is None:                 # not drawn: the sections still there, with words for plots
        seen = lambda key: summary.metrics.get(key) is not None                    # noqa: E731
        figures = NOT_DRAWN
        attitude_figures = NOT_DRAWN if seen("attitude_error_rms_arcsec") else None
        control_figures = NOT_DRAWN if seen("control_cycles") else None
    figs = _figures(figures) + _attitude(summary, attitude_figures) + _control(summary, control_figures)
    metrics = "<table>" + _rows(sorted(summary.metrics.items())) + "</table>"
    title = escape(f"HIL run {summary.profile} {verdict}")
    return (f"<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>{title}</title><style>{CSS}</style>"
            f"</head><body><h1>{title}</h1>{head}{info}<h2>Criteria</h2>{_criteria_table(summary)}{_faults(summary)}"
            f"<h2>Figures</h2>{figs}<h2>Metrics</h2>{metrics}{_metadata(rec)}"
            "</body></html>")
