"""Attitude-filter report figures (PNG bytes), only for runs whose FSW published FSW_ATTITUDE.

Bias estimate and truth with the filter's 3-sigma (the paper's Figs 2 and 12), status flag
(Fig 15), tracker residuals (Fig 14), AST2 misalignment estimate (Fig 17), attitude error with
3-sigma, NEES with its chi-square bounds. Times are seconds since the run's start MET. Runs
longer than the envelope's bins show each bin's mean as the line and its min..max as a band.
"""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from harness.report.collect import FigureData  # noqa: E402
from harness.report.figures import outside_legend, png, shade_warmup  # noqa: E402
from harness.scoring.stats import chi2_ppf  # noqa: E402

AXES = ("x", "y", "z")
NEES_WINDOW_S = 100          # moving mean shown over the per-second NEES


def _line(ax, d: FigureData, name: str, style: str = "C0", label: str | None = None, lw: float = 1.0) -> None:
    """The column's bin means as a line; where bins hold several seconds, their min..max as a band."""
    x, lo, hi, mean = d.column(name)
    t = x - d.start
    if not d.attitude.exact:
        ax.fill_between(t, lo, hi, color=style if style.startswith("C") else "0.6", alpha=0.25, lw=0)
    ax.plot(t, mean, style, lw=lw, label=label)


def _bands(d: FigureData, est: str, truth: str | None, sigma: str, unit: str, title: str) -> bytes:
    fig, axs = plt.subplots(3, 1, figsize=(10, 6.5), sharex=True)
    for i, ax in enumerate(axs):
        a = AXES[i]
        shade_warmup(ax, d.start, d.attitude_t0)
        x, _, _, three = d.column(f"{sigma}_{a}")
        centre = d.column(f"{truth}_{a}")[3] if truth else np.zeros(len(x))
        if len(centre) == len(x):
            ax.fill_between(x - d.start, centre - 3 * three, centre + 3 * three, color="C0", alpha=0.2,
                            label="truth +- 3 sigma (filter)" if truth else "+- 3 sigma (filter)")
        _line(ax, d, f"{est}_{a}", label="estimate" if truth else "error")
        if truth:
            _line(ax, d, f"{truth}_{a}", "k--", label="truth")
        ax.set_ylabel(f"{a} [{unit}]")
    outside_legend(axs[0])
    axs[0].set_title(title)
    axs[-1].set_xlabel("s since start")
    return png(fig)


def fig_bias(d: FigureData) -> bytes:
    return _bands(d, "bias", "bias_truth", "bias_sigma", "deg/h",
                  "Gyro bias estimate (body axes) and truth, filter 3-sigma about truth (cf. Figs 2, 12)")


def fig_attitude_error(d: FigureData) -> bytes:
    return _bands(d, "err", None, "err_sigma", "arcsec",
                  "Attitude error (estimate vs truth, body axes) with the filter's 3-sigma")


def fig_status(d: FigureData) -> bytes:
    fig, (ax, cx) = plt.subplots(2, 1, figsize=(10, 4.5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    x, lo, hi, mean = d.column("status")
    if d.attitude.exact:
        ax.step(x - d.start, mean, where="post", lw=0.8)
    else:
        ax.vlines(x - d.start, lo, hi, lw=0.8)
    ax.set_yticks([0, 3, 4, 6, 7])
    ax.set(ylabel="status", title="Attitude status flag (7 IMU+tracker good, 6 tracker rejected; cf. Fig 15)")
    for name, label, y in (("reset", "reset", 7.4), ("tracker_only", "tracker-only", 7.7)):
        xs, _, hit, _ = d.column(name)
        if np.any(hit > 0):
            ax.plot(xs[hit > 0] - d.start, np.full(int(np.sum(hit > 0)), y), "|", ms=8, label=label)
    if ax.get_legend_handles_labels()[0]:
        outside_legend(ax)
    for name in ("accepted", "rejected"):
        xs, _, _, mean = d.column(name)
        cx.plot(xs - d.start, mean, ".", ms=2, label=name)
    cx.set(xlabel="s since start", ylabel="per second" + ("" if d.attitude.exact else " (bin mean)"))
    outside_legend(cx)
    return png(fig)


def fig_residuals(d: FigureData) -> bytes:
    fig, (ax, cx) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for a in AXES:
        x, lo, hi, mean = d.column(f"innov_{a}")
        ys = mean if d.attitude.exact else np.concatenate([lo, hi])
        ax.plot((x if d.attitude.exact else np.concatenate([x, x])) - d.start, ys, ".", ms=2, label=a)
    ax.set(ylabel="innovation [arcsec]", title="Tracker residuals, body axes (latest per second; cf. Fig 14)")
    outside_legend(ax)
    x, lo, hi, mean = d.column("chi2")
    ys, xs = (mean, x) if d.attitude.exact else (np.concatenate([lo, hi]), np.concatenate([x, x]))
    ok = np.isfinite(ys) & (ys > 0)
    cx.semilogy(xs[ok] - d.start, ys[ok], ".", ms=2)
    cx.axhline(chi2_ppf(0.975, 3), color="r", lw=0.8, label="chi2(3) 97.5 %")
    cx.set(xlabel="s since start", ylabel="NIS (chi-square)")
    outside_legend(cx)
    return png(fig)


def fig_misalignment(d: FigureData) -> bytes:
    fig, axs = plt.subplots(3, 1, figsize=(10, 6), sharex=True)
    for i, ax in enumerate(axs):
        _line(ax, d, f"mis_{AXES[i]}", label="estimate")
        _line(ax, d, f"mis_truth_{AXES[i]}", "k--", label="truth")
        ax.set_ylabel(f"{AXES[i]} [arcsec]")
    axs[0].set_title("AST2-vs-AST1 misalignment estimate, AST2 axes (cf. Fig 17, Table 6)")
    outside_legend(axs[0])
    axs[-1].set_xlabel("s since start")
    return png(fig)


def _moving_mean(x: np.ndarray, window: int) -> np.ndarray:
    if not len(x):                              # no NEES at all (FSW_ATTITUDE without FSW_ATT_COV)
        return x
    window = max(1, min(window, len(x)))        # "same" convolution keeps len(x) only if window <= len(x)
    ok = np.isfinite(x)
    num = np.convolve(np.where(ok, x, 0.0), np.ones(window), "same")
    den = np.convolve(ok.astype(float), np.ones(window), "same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


def fig_nees(d: FigureData) -> bytes:
    fig, axs = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    for ax, name, dof, label in ((axs[0], "nees", 6, "NEES (attitude + bias, 6 dof)"),
                                 (axs[1], "nees_attitude", 3, "NEES (attitude, 3 dof)")):
        shade_warmup(ax, d.start, d.attitude_t0)
        x, lo, hi, mean = d.column(name)
        ok = np.isfinite(mean) & (mean > 0)
        if d.attitude.exact:
            ax.semilogy(x[ok] - d.start, mean[ok], ".", ms=2, color="0.5", label="per second")
            ax.semilogy(x - d.start, _moving_mean(mean, NEES_WINDOW_S), "C0", lw=1, label=f"{NEES_WINDOW_S} s mean")
        else:
            ax.fill_between(x - d.start, np.maximum(lo, 1e-3), np.maximum(hi, 1e-3), color="0.7", lw=0,
                            label="min..max per bin")
            ax.semilogy(x[ok] - d.start, mean[ok], "C0", lw=1, label=f"mean per {d.attitude.width:.0f} s bin")
        low, high = chi2_ppf([0.025, 0.975], dof)
        ax.axhline(dof, color="k", lw=0.8)
        for y in (low, high):
            ax.axhline(y, color="r", lw=0.8, ls="--")
        ax.set(ylabel=label)
        outside_legend(ax)
    axs[0].set_title("NEES with its per-sample chi-square 95 % bounds (dashed) and expected value")
    axs[-1].set_xlabel("s since start")
    return png(fig)


def attitude_figures(d: FigureData) -> dict[str, bytes]:
    return {"Gyro bias estimate vs truth": fig_bias(d),
            "Attitude error": fig_attitude_error(d),
            "NEES": fig_nees(d),
            "Attitude status": fig_status(d),
            "Tracker residuals": fig_residuals(d),
            "Misalignment estimate": fig_misalignment(d)}
