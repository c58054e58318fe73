"""Closed-loop report figures (PNG bytes), only for runs whose truth carries control rows.

The FSW's bias estimate with the bias-estimation-off command (the paper's Figs 2 and 12), true and
FSW-held spin rate against the command (Fig 3), the true spin rate at 50 Hz about the first
complete burst after the warm-up (Figs 9 and 13), and the TCM's true and FSW dV (with a TCM
command). Long series are per-bin envelopes: the min and max of each bin (a single dip stays
visible at 80 hours), or the data themselves where each bin holds one value.
"""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from harness.report.collect import FigureData  # noqa: E402
from harness.report.envelope import Envelope  # noqa: E402
from harness.report.figures import empty, outside_legend, png  # noqa: E402

AXES = ("x", "y", "z")


def _commands(ax, d: FigureData, shift: float = 0.0) -> None:
    """Each ground command as a dotted vertical line, named at the top of the axes."""
    for k, (met, label) in enumerate(d.control.timeline.marks):
        ax.axvline(met - shift, color="k", ls=":", lw=0.9, label="ground command" if k == 0 else None)
        ax.annotate(label, (met - shift, 1.0), xycoords=("data", "axes fraction"), rotation=90, fontsize=7,
                    va="top", ha="right")


def _envelope(ax, env: Envelope, style: str, label: str, column: int = 0, shift: float = 0.0, ms: float = 2) -> bool:
    x, lo, hi, mean = env.series(column)
    if not len(x):
        return False
    if env.exact or np.array_equal(lo, hi):            # one value per bin (in this column): the data
        ax.plot(x - shift, mean, style, ms=ms, lw=1, label=label, zorder=3)
    else:
        ax.plot(np.concatenate([x, x]) - shift, np.concatenate([lo, hi]), ".", ms=ms, color=style[:2],
                label=f"{label} (min/max per {env.width:.3g} s)")
    return True


def _warmup(ax, d: FigureData) -> None:
    if d.t0 > d.start:
        ax.axvspan(d.start, d.t0, color="0.9", label="warm-up")


def fig_bias_command(d: FigureData) -> bytes:
    fig, axs = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for ax, axes in ((axs[0], ("y",)), (axs[1], ("x", "z"))):
        _warmup(ax, d)
        for a in axes:
            x, lo, hi, mean = d.column(f"bias_{a}")
            if len(x):
                ax.fill_between(x, lo, hi, alpha=0.25, lw=0, color=f"C{AXES.index(a)}")
                ax.plot(x, mean, f"C{AXES.index(a)}", lw=1, label=f"estimate {a}")
        _commands(ax, d)
        ax.set_ylabel("bias [deg/h]")
        if not d.has_attitude:
            empty(ax, "the FSW published no FSW_ATTITUDE")
        outside_legend(ax)
    axs[0].set_title("FSW gyro bias estimate, body Y (top) and X, Z, with the ground commands (cf. Figs 2, 12)")
    axs[-1].set_xlabel("MET [s]")
    return png(fig)


def _command_line(ax, d: FigureData, lo: float, hi: float) -> None:
    """The EA spin command, dashed, over the EA windows within [lo, hi]."""
    for k, (a, b) in enumerate(d.control.timeline.ea):
        a, b = max(a, lo), min(b, hi)
        if a < b:
            ax.hlines(d.control.timeline.ea_spin_deg_s, a, b, colors="k", linestyles="--", lw=1,
                      label="command (EA)" if k == 0 else None)


def fig_spin_rate(d: FigureData) -> bytes:
    c = d.control
    fig, ax = plt.subplots(figsize=(10, 4))
    _warmup(ax, d)
    _envelope(ax, c.spin, "C3-", "true")
    _envelope(ax, c.fsw_rate, "C0.", "FSW held rate (FSW_CONTROL)")
    x = c.spin.series()[0]
    if len(x):
        _command_line(ax, d, float(x[0]), float(x[-1]))
    _commands(ax, d)
    ax.set(xlabel="MET [s]", ylabel="rate about +Y [deg/s]",
           title="Spin rate: true, the FSW's estimate and the command (cf. Fig 3)")
    outside_legend(ax)
    return png(fig)


def fig_burst_rate(d: FigureData) -> bytes:
    w = d.control.burst
    fig, ax = plt.subplots(figsize=(10, 4))
    if w.start is not None and len(w.met):          # before a burst, w holds only a rolling buffer
        for k, (s, e) in enumerate(w.shown_spans()):
            ax.axvspan(s, e, color="C1", alpha=0.2, lw=0, label="burst (stale/skipped pulls)" if k == 0 else None)
        ax.plot(w.met, w.rate, "C3-", lw=0.8, label="true (50 Hz)")
        _command_line(ax, d, float(w.met[0]), float(w.met[-1]))
        state = "" if w.complete else " (run ended within it)"
        title = f"True spin rate about the first burst after the warm-up, at {w.start:.0f}{state} (cf. Figs 9, 13)"
        outside_legend(ax)
    else:
        empty(ax, "no burst after the warm-up")
        title = "True spin rate about a burst (cf. Figs 9, 13)"
    ax.set(xlabel="MET [s]", ylabel="rate about +Y [deg/s]", title=title)
    ax.ticklabel_format(axis="y", useOffset=False)
    return png(fig)


def fig_burn(d: FigureData) -> bytes:
    s = d.control.burn
    fig, ax = plt.subplots(figsize=(10, 4))
    t = s.burn.met
    have = _envelope(ax, s.env, "C3-", "true |dV| since the command", 0, t)
    have |= _envelope(ax, s.env, "C0o", "FSW dv (FSW_CONTROL, per frame)", 1, t, ms=4)
    ax.axhline(s.burn.target_m_s, color="k", ls="--", lw=1, label="target")
    if np.isfinite(s.cutoff_met):
        ax.axvline(s.cutoff_met - t, color="C2", lw=1, label="FSW cut-off")
    if not have:
        empty(ax, "no control cycles after the TCM command")
    ax.set(xlabel=f"s since the TCM command (MET {t:.0f})", ylabel="dV [m/s]", title="TCM burn: dV against the target")
    outside_legend(ax)
    return png(fig)


def control_figures(d: FigureData) -> dict[str, bytes]:
    figs = {"Bias estimate and ground commands": fig_bias_command(d),
            "Spin rate against the command": fig_spin_rate(d),
            "Spin rate through a burst": fig_burst_rate(d)}
    if d.control.burn is not None:
        figs["TCM burn"] = fig_burn(d)
    return figs
