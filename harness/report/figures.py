"""Report figures of the IMU interface as PNG bytes (matplotlib, Agg), from FigureData.

Figures: dt between consecutive pulls from the IMU time tags (the paper's Figs 4 and 7), the
tail of the last burst (Fig 8), messages per second over time and as a histogram, time-tag
error and rate error over time. Times are seconds since the run's start MET. Long runs are drawn
from per-bin envelopes: the min and max of each bin as points (a single spike stays visible).
"""
from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from harness.report.collect import FigureData  # noqa: E402
from harness.report.envelope import Envelope  # noqa: E402
from harness.scoring.timing import SPIKE_FACTOR  # noqa: E402

DPI = 80


def png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def outside_legend(ax) -> None:
    """The legend beside the axes, never over the data (savefig's tight box keeps it in the PNG)."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8)


def empty(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)


def envelope_points(ax, env: Envelope, start: float, column: int = 0, transform=None, **style) -> bool:
    """Min and max of every bin as points (exactly the data when each bin holds one value)."""
    x, lo, hi, _ = env.series(column)
    if not len(x):
        return False
    f = transform or (lambda v: v)
    if env.exact:
        ax.plot(x - start, f(lo), ".", ms=2, **style)
    else:
        ax.plot(np.concatenate([x, x]) - start, f(np.concatenate([lo, hi])), ".", ms=2, **style)
    return True


def shade_warmup(ax, start: float, t0: float) -> None:
    if t0 > start:
        ax.axvspan(0, t0 - start, color="0.9", label="warm-up")


def fig_pull_dt(d: FigureData) -> bytes:
    fig, ax = plt.subplots(figsize=(10, 3))
    if envelope_points(ax, d.pull_dt, d.start):
        ax.set_yticks([0, 10, 20, 30])
    else:
        empty(ax, "no truth pulls recorded")
    ax.set(xlabel="s since start", ylabel="dt [ms]", title="Time-tag dt between consecutive pulls (cf. Figs 4, 7)")
    return png(fig)


def fig_burst_tail(d: FigureData) -> bytes:
    fig, ax = plt.subplots(figsize=(10, 3))
    tail = d.burst_tail()
    if tail is not None and len(tail.met):
        ax.step(tail.met - d.start, tail.dt, where="post", marker=".", ms=3)
        ax.set_yticks([0, 10, 20])
        title = f"Tail of the last complete burst, ending at {tail.end - d.start:.2f} s (cf. Fig 8)"
    else:
        empty(ax, "no stale or skipped pull: no burst")
        title = "Tail of the last burst (cf. Fig 8)"
    ax.set(xlabel="s since start", ylabel="dt [ms]", title=title)
    return png(fig)


def fig_messages(d: FigureData) -> bytes:
    fig, (ax, hx) = plt.subplots(1, 2, figsize=(10, 3), gridspec_kw={"width_ratios": [3, 1]})
    for col, (label, style) in enumerate((("truth", "-"), ("FSW", "."))):
        x, lo, hi, mean = d.messages.series(col)
        if len(x):
            if d.messages.exact:
                ax.plot(x - d.start, mean, style, ms=3, label=label)
            else:
                ax.plot(np.concatenate([x, x]) - d.start, np.concatenate([lo, hi]), ".", ms=2, label=f"{label} min/max")
        counts = d.histogram[label]
        if counts:
            values = np.array(sorted(counts))
            hx.bar(values + (-0.2 if label == "truth" else 0.2), [counts[v] for v in values], width=0.4, label=label)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    hx.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set(xlabel="s since start", ylabel="messages", title="IMU messages per second")
    hx.set(xlabel="messages in a second", ylabel="seconds", yscale="log", title="histogram")
    if ax.get_legend_handles_labels()[0]:
        outside_legend(ax)
    else:
        empty(ax, "no seconds recorded")
    return png(fig)


def fig_time_tag_error(d: FigureData) -> bytes:
    fig, ax = plt.subplots(figsize=(10, 3))
    shade_warmup(ax, d.start, d.t0)
    if not envelope_points(ax, d.tag_error_ms, d.start):
        empty(ax, "no scored time tags")
    ax.set(xlabel="s since start", ylabel="error [ms]", title="FSW time tag - true sampling MET")
    return png(fig)


def fig_rate_error(d: FigureData) -> bytes:
    fig, ax = plt.subplots(figsize=(10, 3))
    shade_warmup(ax, d.start, d.t0)
    if envelope_points(ax, d.rate_error, d.start, transform=lambda v: np.maximum(v, 1e-9)):
        ax.set_yscale("log")
        if d.rate_floor:
            ax.axhline(SPIKE_FACTOR * d.rate_floor, color="r", lw=0.8, label="spike threshold")
            outside_legend(ax)
    else:
        empty(ax, "no scored rates")
    ax.set(xlabel="s since start", ylabel="|error| [deg/s]", title="FSW body rate - true mean rate")
    return png(fig)


def all_figures(d: FigureData) -> dict[str, bytes]:
    return {"Pull-to-pull dt from IMU time tags": fig_pull_dt(d),
            "Burst tail": fig_burst_tail(d),
            "Messages per second": fig_messages(d),
            "Time-tag error": fig_time_tag_error(d),
            "Rate error": fig_rate_error(d)}
