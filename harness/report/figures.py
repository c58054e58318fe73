"""Report figures as PNG bytes (matplotlib, Agg). Big series are decimated (min/max per bin,
so spikes survive) to keep a 1000 s run well under a few seconds of plotting.

Figures: dt between consecutive pulls from the IMU time tags (the paper's Figs 4 and 7), the
tail of the last burst (Fig 8), messages per second over time and as a histogram, time-tag
error and rate error over time. Times are seconds since the run's start MET.
"""
from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from harness import score_counts, score_timing  # noqa: E402
from harness.run_data import RunData  # noqa: E402
from icd.messages import IMU_COUNTS_PER_S, TIME_TAG_MODULUS  # noqa: E402

MAX_POINTS = 20_000
BURST_TAIL_MARGIN_S = 30.0    # a burst ending closer than this to the run's end may be cut short
DPI = 80


def decimate(x: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most ~max_points points: the min and the max of y in each of max_points/2 bins."""
    n = len(x)
    if n <= max_points:
        return x, y
    per = int(np.ceil(n / (max_points // 2)))
    bins = n // per
    block = y[:bins * per].reshape(bins, per)
    base = np.arange(bins) * per
    keep = np.concatenate([base + np.argmin(block, axis=1), base + np.argmax(block, axis=1),
                           np.arange(bins * per, n)])
    keep = np.unique(keep)
    return x[keep], y[keep]


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def pull_dt(run: RunData) -> tuple[np.ndarray, np.ndarray]:
    """(pull MET, ms between the time tags of the messages read by consecutive pulls)."""
    pulls = run.table("/truth/pull")
    if len(pulls) < 2:
        return np.zeros(0), np.zeros(0)
    order = np.argsort(pulls["pull_seq"])
    tags, met = pulls["time_tag"][order], pulls["met"][order]
    ok = (tags[1:] >= 0) & (tags[:-1] >= 0)
    dt = ((tags[1:] - tags[:-1]) % TIME_TAG_MODULUS) * 1e3 / IMU_COUNTS_PER_S
    return met[1:][ok], dt[ok]


def _empty(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)


def fig_pull_dt(run: RunData, start: float) -> bytes:
    met, dt = pull_dt(run)
    fig, ax = plt.subplots(figsize=(10, 3))
    if len(met):
        x, y = decimate(met - start, dt)
        ax.plot(x, y, ".", ms=2)
        ax.set_yticks([0, 10, 20, 30])
    else:
        _empty(ax, "no truth pulls recorded")
    ax.set(xlabel="s since start", ylabel="dt [ms]", title="Time-tag dt between consecutive pulls (cf. Figs 4, 7)")
    return _png(fig)


def fig_burst_tail(run: RunData, start: float) -> bytes:
    fig, ax = plt.subplots(figsize=(10, 3))
    _, ends = score_counts.burst_starts(run, start)
    met, dt = pull_dt(run)
    if len(ends) > 1 and len(met) and ends[-1] > met[-1] - BURST_TAIL_MARGIN_S:
        ends = ends[:-1]            # the last burst may still be going on at the end of the run
    if len(ends) and len(met):
        sel = (met >= ends[-1] - 3.5) & (met <= ends[-1] + 0.5)
        ax.step(met[sel] - start, dt[sel], where="post", marker=".", ms=3)
        ax.set_yticks([0, 10, 20])
        title = f"Tail of the last complete burst, ending at {ends[-1] - start:.2f} s (cf. Fig 8)"
    else:
        _empty(ax, "no stale or skipped pull: no burst")
        title = "Tail of the last burst (cf. Fig 8)"
    ax.set(xlabel="s since start", ylabel="dt [ms]", title=title)
    return _png(fig)


def fig_messages(run: RunData, start: float) -> bytes:
    truth, fsw = run.table("/truth/second"), run.table("/fsw/second")
    fig, (ax, hx) = plt.subplots(1, 2, figsize=(10, 3), gridspec_kw={"width_ratios": [3, 1]})
    for table, label, style in ((truth, "truth", "-"), (fsw, "FSW", ".")):
        if len(table):
            ax.plot(table["second"] - start, table["messages"], style, ms=3, label=label)
            values, counts = np.unique(table["messages"], return_counts=True)
            offset = -0.2 if label == "truth" else 0.2
            hx.bar(values + offset, counts, width=0.4, label=label)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    hx.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set(xlabel="s since start", ylabel="messages", title="IMU messages per second")
    hx.set(xlabel="messages in a second", ylabel="seconds", yscale="log", title="histogram")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right")
    else:
        _empty(ax, "no seconds recorded")
    return _png(fig)


def _shade_warmup(ax, start: float, t0: float) -> None:
    if t0 > start:
        ax.axvspan(0, t0 - start, color="0.9", label="warm-up")


def fig_time_tag_error(run: RunData, start: float, t0: float) -> bytes:
    met, err = score_timing.time_tag_errors(run, start)
    fig, ax = plt.subplots(figsize=(10, 3))
    _shade_warmup(ax, start, t0)
    if len(met):
        x, y = decimate(met - start, err * 1e3)
        ax.plot(x, y, ".", ms=2)
    else:
        _empty(ax, "no scored time tags")
    ax.set(xlabel="s since start", ylabel="error [ms]", title="FSW time tag - true sampling MET")
    return _png(fig)


def fig_rate_error(run: RunData, start: float, t0: float) -> bytes:
    met, err = score_timing.rate_errors(run, start)
    fig, ax = plt.subplots(figsize=(10, 3))
    _shade_warmup(ax, start, t0)
    if len(met):
        norm = np.linalg.norm(err, axis=1)
        x, y = decimate(met - start, norm)
        ax.semilogy(x, np.maximum(y, 1e-9), ".", ms=2)
        floor = score_timing.rate_noise_floor(norm[met >= t0]) if (met >= t0).any() else None
        if floor:
            ax.axhline(score_timing.SPIKE_FACTOR * floor, color="r", lw=0.8, label="spike threshold")
            ax.legend(loc="upper right")
    else:
        _empty(ax, "no scored rates")
    ax.set(xlabel="s since start", ylabel="|error| [deg/s]", title="FSW body rate - true mean rate")
    return _png(fig)


def all_figures(run: RunData, start: float, t0: float) -> dict[str, bytes]:
    return {"Pull-to-pull dt from IMU time tags": fig_pull_dt(run, start),
            "Burst tail": fig_burst_tail(run, start),
            "Messages per second": fig_messages(run, start),
            "Time-tag error": fig_time_tag_error(run, start, t0),
            "Rate error": fig_rate_error(run, start, t0)}
