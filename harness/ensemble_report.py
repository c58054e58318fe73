"""Monte Carlo report files: ensemble.json, junit.xml (one case per criterion with its pass rate,
failing if any run failed it; a broken-runs case; the ensemble NEES case when attitude data exist)
and ensemble.html (self-contained: tables, NEES per run and per second with their intervals,
final error spread against the filter's sigma)."""
from __future__ import annotations

import base64
import io
from html import escape
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from harness.ensemble import Ensemble, RunOutcome  # noqa: E402
from harness.report import junit_document  # noqa: E402
from harness.report.html import CSS, _fmt, _rows  # noqa: E402

DPI = 80


def junit_cases(e: Ensemble) -> list[tuple[str, str | None]]:
    cases = []
    for c in e.criteria:
        rate = c["pass_rate"] or 0.0
        failure = None if c["passed_runs"] == c["runs"] else f"passed {c['passed_runs']} of {c['runs']} runs"
        cases.append((f"{c['name']} (pass rate {100 * rate:.0f} %)", failure))
    broken = [r["seed"] for r in e.runs if r["broken"]]
    cases.append(("every run completed", f"broken seeds: {broken}" if broken else None))
    nees = e.consistency.get("nees", {})
    if nees.get("samples"):
        ok = nees["mean_in_run_bounds"] == 1
        cases.append((f"ensemble NEES mean {nees['mean']:.3g} inside its 95 % interval "
                      f"[{nees['run_bound_low']:.3g}, {nees['run_bound_high']:.3g}] ({nees['runs']} runs)",
                      None if ok else "ensemble NEES outside its 95 % interval"))
    return cases


def junit_xml(e: Ensemble) -> bytes:
    properties = {"fsw": e.fsw, "link": e.link, "seeds": " ".join(map(str, e.seeds))}
    return junit_document(f"hil.montecarlo.{e.profile or 'run'}", junit_cases(e), properties,
                          sum(r["wall_s"] for r in e.runs))


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return f'<img src="data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}">'


def fig_nees_runs(e: Ensemble) -> str:
    nees = e.consistency["nees"]
    fig, ax = plt.subplots(figsize=(10, 3))
    ax.plot(e.seeds[:len(nees["run_means"])], nees["run_means"], "o", label="run time-average")
    ax.axhline(nees["mean"], color="C0", lw=1, label=f"ensemble mean {nees['mean']:.3g}")
    ax.axhspan(nees["run_bound_low"], nees["run_bound_high"], color="g", alpha=0.2,
               label="ensemble 95 % interval (runs independent)")
    ax.axhline(6, color="k", lw=0.8)
    ax.set(xlabel="seed", ylabel="mean NEES (6 dof)", title="NEES per run and for the ensemble")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8)   # beside the data
    return _png(fig)


def fig_spread(e: Ensemble) -> str:
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.5))
    for ax, key, unit in ((axs[0], "bias_deg_h", "deg/h"), (axs[1], "attitude_arcsec", "arcsec")):
        sp = e.final_error_spread.get(key, {})
        if not sp.get("runs"):
            continue
        err, sigma = np.array(sp["errors"]), np.array(sp["filter_sigma_rms"])
        for i in range(3):
            ax.plot(np.full(len(err), i) + np.linspace(-0.15, 0.15, len(err)), err[:, i], "o", ms=4)
            ax.hlines([-sigma[i], sigma[i]], i - 0.3, i + 0.3, colors="k", lw=1)
            ax.hlines([-3 * sigma[i], 3 * sigma[i]], i - 0.3, i + 0.3, colors="r", lw=1, linestyles="--")
        ax.set_xticks([0, 1, 2], ["x", "y", "z"])
        ax.set(ylabel=f"final error [{unit}]", title=f"{key}: runs vs filter 1 / 3 sigma")
    return _png(fig)


DOF = {"nees": 6, "nees_attitude": 3, "nis": 3}


def _verdict(e: Ensemble, verdict: str) -> str:
    """The banner: the verdict, then what it judged by (the runs, and the one NEES interval)."""
    clean = sum(1 for r in e.runs if r["passed"])
    lines = [f"{clean} of {len(e.runs)} runs passed every criterion"]
    nees = e.consistency.get("nees", {})
    if nees.get("samples"):
        inside = "inside" if nees["mean_in_run_bounds"] else "OUTSIDE"
        lines.append(f"ensemble NEES mean {nees['mean']:.3g} {inside} its 95 % interval "
                     f"[{nees['run_bound_low']:.3g}, {nees['run_bound_high']:.3g}] with the {nees['runs']} runs "
                     "as the independent samples (the interval the verdict uses)")
    return (f'<div class="banner {"pass" if e.passed else "fail"}">Monte Carlo {escape(e.profile)}: {verdict}'
            "</div><ul>" + "".join(f"<li>{escape(line)}</li>" for line in lines) + "</ul>")


def _diagnostics(name: str, block: dict) -> str:
    """One consistency test's three intervals, labelled: only the runs' interval judges."""
    rows = [("mean", block["mean"], f"{DOF[name]} if consistent"),
            ("95 % interval, runs independent (verdict)", f"[{block['run_bound_low']:.4g}, {block['run_bound_high']:.4g}]",
             "inside" if block["mean_in_run_bounds"] else "OUTSIDE"),
            (f"diagnostic: {block['samples']} samples taken as independent",
             f"[{block['bound_low']:.4g}, {block['bound_high']:.4g}]",
             "far too narrow: samples within a run are correlated"),
            (f"diagnostic: {block['effective_samples']:.4g} effective samples",
             f"[{block['effective_bound_low']:.4g}, {block['effective_bound_high']:.4g}]",
             "still narrow: a bias error outlasts the scored window"),
            ("seconds whose mean over runs is inside its interval", block["per_second_fraction_in_bounds"],
             "about 0.95 if consistent")]
    return (f"<h3>{escape(name)}</h3><table><tr><th>test</th><th>value</th><th>reading</th></tr>"
            + _rows(rows) + "</table>")


def render_html(e: Ensemble, outcomes: list[RunOutcome], out: Path) -> str:
    verdict = "PASS" if e.passed else ("BROKEN" if e.exit_code == 3 else "FAIL")
    crit = [(c["name"], f"{c['passed_runs']}/{c['runs']}", c["value_mean"], c["value_min"], c["value_max"])
            for c in e.criteria]
    runs = "".join(f"<tr><td>{r['seed']}</td><td>{r['exit_code']}</td><td>{escape(_fmt(r['broken_reason']))}</td>"
                   f"<td>{escape(', '.join(r['failed_criteria']))}</td>"
                   f"<td><a href=\"{escape(Path(r['out_dir']).name)}/report.html\">report</a></td></tr>" for r in e.runs)
    parts = [_verdict(e, verdict), f"<p>FSW {escape(e.fsw)}, link {escape(e.link)}, {len(e.seeds)} seeds {e.seeds[0]}..{e.seeds[-1]}.</p>",
             "<h2>Criteria pass rates</h2><table><tr><th>criterion</th><th>passed</th><th>mean</th><th>min</th>"
             "<th>max</th></tr>" + _rows(crit) + "</table>",
             "<h2>Runs</h2><table><tr><th>seed</th><th>exit</th><th>broken</th><th>failed criteria</th><th></th></tr>"
             + runs + "</table>"]
    if e.consistency.get("nees", {}).get("samples"):
        parts.append("<h2>Filter consistency</h2>")
        parts += [_diagnostics(name, block) for name, block in e.consistency.items() if block.get("samples")]
        parts += [fig_nees_runs(e), "<h2>Final error spread vs filter sigma</h2>", fig_spread(e)]
        for key, sp in e.final_error_spread.items():
            parts.append(f"<h3>{escape(key)}</h3><table>" + _rows([(k, v) for k, v in sp.items() if k != "errors"])
                         + "</table>")
    return (f"<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>Monte Carlo {escape(e.profile)}</title>"
            f"<style>{CSS}</style></head><body>" + "".join(parts) + "</body></html>")


def write_ensemble(e: Ensemble, outcomes: list[RunOutcome], out: Path) -> dict[str, Path]:
    out = Path(out)
    paths = {"ensemble": out / "ensemble.json", "junit": out / "junit.xml", "report": out / "ensemble.html"}
    paths["ensemble"].write_text(e.to_json())
    paths["junit"].write_bytes(junit_xml(e))
    paths["report"].write_text(render_html(e, outcomes, out))
    return paths
