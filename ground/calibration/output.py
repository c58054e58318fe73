"""What `hil calibrate` writes: calibration.json (every parameter's estimate, 1-sigma, prior and,
for scoring only, the emulator's truth), fsw_params.toml (a block a profile's [fsw_params] takes as
it is) and report.html (Tables 6-9 style, observability beside any compared maneuver set)."""
from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from ground.calibration import Calibration
from ground.calibration.time_sync import TimeSync
from icd.geometry import GYRO_NAMES

COMMON_ROTATION = ("the common rotation of all six sensors (4 gyros, 2 trackers) relative to the body: no maneuver "
                   "observes it; AST1 is the fiducial frame (its alignment is taken as nominal), as in the paper")


def write_json(cal: Calibration, path: Path) -> None:
    rows = []
    for k, name in enumerate(cal.names):
        row = {"name": name, "unit": cal.units[k], "estimate": float(cal.estimate[k]), "sigma": float(cal.sigma[k]),
               "prior_sigma": float(cal.prior_sigma[k]), "estimated": bool(cal.estimated[k]),
               "observed": bool(cal.observed[k])}
        if cal.truth is not None:
            row["truth"] = float(cal.truth[k])
        rows.append(row)
    out = {"recording": str(cal.recording), "tag_source": cal.tag_source, "duration_s": cal.duration_s,
           "iterations": cal.iterations, "measurements": cal.measurements,
           "residual_rms_arcsec": cal.residual_rms_arcsec, "unobservable": COMMON_ROTATION, "parameters": rows,
           "time_sync_rate_alignment": {name: vars(s) if isinstance(s, TimeSync) else {"none": s}
                                        for name, s in cal.time_sync.items()}}
    if cal.truth is not None:
        z = cal.z_scores()
        out["scoring"] = {"max_abs_z": float(np.max(np.abs(z))), "nees": float(np.sum(z ** 2)), "dof": len(z)}
    path.write_text(json.dumps(out, indent=2) + "\n")


def fsw_params_text(cal: Calibration) -> str:
    """The [fsw_params] block: gyro du/dv and scale factors, AST2 alignment, tracker latency. Biases
    stay out: the onboard filter estimates them (calibration.json has the ground's values)."""
    v = cal.value
    duv = [round(v(f"{kind}_{g}"), 2) for g in GYRO_NAMES for kind in ("du", "dv")]
    lines = [f"# hil calibrate {cal.recording} (tags: {cal.tag_source}); paste into a profile as it is",
             "[fsw_params]",
             f"gyro_misalignment_arcsec = {duv}   # du, dv per gyro A-D",
             f"gyro_scale_factor_ppm = {[round(v(f'sf_{g}'), 2) for g in GYRO_NAMES]}",
             f"gyro_asym_scale_factor_ppm = {[round(v(f'asf_{g}'), 2) for g in GYRO_NAMES]}"]
    if all(cal.observed[cal.names.index(f"ast2_{a}")] for a in "xyz"):
        lines.append(f"ast2_alignment_arcsec = {[round(v(f'ast2_{a}'), 2) for a in 'xyz']}")
    lines.append(f"trk_latency_s = {v('tracker_offset'):.6f}")
    return "\n".join(lines) + "\n"


def write_report(cal: Calibration, path: Path, compare: list[Calibration] = ()) -> None:
    head = ["parameter", "unit", "estimate", "1-sigma", "prior 1-sigma"]
    if cal.truth is not None:
        head += ["truth", "error / sigma"]
    head += [f"1-sigma, {html.escape(c.recording.parent.name or str(c.recording))}" for c in compare]
    body = []
    for k, name in enumerate(cal.names):
        cells = [name, cal.units[k], f"{cal.estimate[k]:.4g}", f"{cal.sigma[k]:.3g}", f"{cal.prior_sigma[k]:.3g}"]
        if cal.truth is not None:
            z = (cal.estimate[k] - cal.truth[k]) / cal.sigma[k]
            cells += [f"{cal.truth[k]:.4g}", f"{z:+.2f}" if cal.estimated[k] else "not estimated"]
        cells += [f"{c.sigma[k]:.3g}" + ("" if c.observed[k] else " (not observed)") for c in compare]
        style = "" if cal.observed[k] else ' class="unobserved"'
        body.append(f"<tr{style}>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
    unobserved = [n for n, o in zip(cal.names, cal.observed) if not o]
    summary = [f"<p>Recording {html.escape(str(cal.recording))}, {cal.duration_s:.0f} s, IMU time tags: "
               f"{html.escape(cal.tag_source)}, {cal.iterations} iterations; tracker residual RMS (arcsec, x y z): "
               + "; ".join(f"{k} {', '.join(f'{x:.2f}' for x in v)}" for k, v in cal.residual_rms_arcsec.items())
               + "</p>",
               f"<p>Not observable by any maneuver: {html.escape(COMMON_ROTATION)}.</p>",
               "<p>Not observed by these maneuvers (posterior above half the prior): "
               + (html.escape(", ".join(unobserved)) if unobserved else "none") + "</p>"]
    if cal.truth is not None:
        z = cal.z_scores()
        summary.append(f"<p>Against the emulator's truth (read afterwards): largest |error| / sigma "
                       f"{np.max(np.abs(z)):.2f}, NEES {np.sum(z ** 2):.1f} over {len(z)} parameters.</p>")
    path.write_text("<!doctype html><html><head><meta charset='utf-8'><title>IMU calibration</title><style>"
                    "td,th{padding:2px 8px;text-align:right} .unobserved{color:#999}</style></head><body>"
                    "<h1>IMU and tracker calibration</h1>" + "".join(summary)
                    + "<table><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>" + "".join(body)
                    + "</table>" + _time_sync_table(cal, compare) + "</body></html>\n")


def _time_sync_table(cal: Calibration, compare: list[Calibration]) -> str:
    """Each tracker's offset by rate alignment (the paper's Fig 16 method) beside the filter's, for
    this recording and each compared one: the rate alignment needs angular acceleration."""
    rows = []
    for c in [cal, *compare]:
        k = c.names.index("tracker_offset")
        kf = f"{c.estimate[k] * 1e3:.2f} +/- {c.sigma[k] * 1e3:.3f}"
        truth = "" if c.truth is None else f"{c.truth[k] * 1e3:.2f}"
        for name, s in c.time_sync.items():
            found = (f"{s.offset_s * 1e3:.1f} +/- {s.sigma_s * 1e3:.1f}", f"{s.chi2_per_dof:.2f}", str(s.pairs)) \
                if isinstance(s, TimeSync) else (s, "", "")
            rows.append([c.recording.parent.name or str(c.recording), name, *found, kf, truth])
    head = ["recording", "tracker", "rate alignment (ms)", "chi2 / dof", "rate pairs", "filter's offset (ms)",
            "truth (ms)"]
    return ("<h2>Tracker-to-IMU time offset</h2><p>Rate alignment: the tracker rates over pairs of successive "
            "measurements against the IMU's, shifted in time (AAS 06-086, Fig 16); it sees the offset only "
            "through angular acceleration (rate steps, a ringing structural mode), where the filter sees it "
            "as rate x offset.</p><table><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr>"
            + "".join("<tr>" + "".join(f"<td>{html.escape(x)}</td>" for x in r) + "</tr>" for r in rows) + "</table>")
