"""Attitude-filter report figures (PNG bytes), only for runs whose FSW published FSW_ATTITUDE.

Bias estimate and truth with the filter's 3-sigma (the paper's Figs 2 and 12), status flag
(Fig 15), tracker residuals (Fig 14), AST2 misalignment estimate (Fig 17), attitude error with
3-sigma, NEES with its chi-square bounds. Times are seconds since the run's start MET.
"""
from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.stats import chi2  # noqa: E402

from harness.attitude_series import ARCSEC, AttitudeSeries  # noqa: E402

DPI = 80
AXES = ("x", "y", "z")
NEES_WINDOW_S = 100          # moving mean shown over the per-second NEES


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _warmup(ax, start: float, t0: float) -> None:
    if t0 > start:
        ax.axvspan(0, t0 - start, color="0.92", label="warm-up")


def _sigma(var: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.sqrt(np.where(var > 0, var, np.nan))


def _bands(s: AttitudeSeries, start: float, t0: float, est, truth, var, unit: str, title: str) -> bytes:
    """Three stacked axes: estimate (or error) with +-3 sigma, and the truth if given."""
    fig, axs = plt.subplots(3, 1, figsize=(10, 6.5), sharex=True)
    t = s.epoch - start
    for i, ax in enumerate(axs):
        _warmup(ax, start, t0)
        three = 3 * _sigma(var[:, i])
        centre = truth[:, i] if truth is not None else np.zeros(len(t))
        ax.fill_between(t, centre - three, centre + three, color="C0", alpha=0.2, label="truth +- 3 sigma (filter)"
                        if truth is not None else "+- 3 sigma (filter)")
        ax.plot(t, est[:, i], "C0", lw=1, label="estimate" if truth is not None else "error")
        if truth is not None:
            ax.plot(t, truth[:, i], "k--", lw=1, label="truth")
        ax.set_ylabel(f"{AXES[i]} [{unit}]")
    axs[0].legend(loc="upper right", fontsize=8)
    axs[0].set_title(title)
    axs[-1].set_xlabel("s since start")
    return _png(fig)


def fig_bias(s: AttitudeSeries, start: float, t0: float) -> bytes:
    return _bands(s, start, t0, s.bias, s.bias_truth, s.cov[:, 3:], "deg/h",
                  "Gyro bias estimate (body axes) and truth, filter 3-sigma about truth (cf. Figs 2, 12)")


def fig_attitude_error(s: AttitudeSeries, start: float, t0: float) -> bytes:
    return _bands(s, start, t0, s.att_error / ARCSEC, None, s.cov[:, :3] / ARCSEC ** 2, "arcsec",
                  "Attitude error (estimate vs truth, body axes) with the filter's 3-sigma")


def fig_status(s: AttitudeSeries, start: float) -> bytes:
    fig, (ax, cx) = plt.subplots(2, 1, figsize=(10, 4.5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    t = s.epoch - start
    ax.step(t, s.status, where="post", lw=0.8)
    ax.set_yticks([0, 3, 4, 6, 7])
    ax.set(ylabel="status", title="Attitude status flag (7 IMU+tracker good, 6 tracker rejected; cf. Fig 15)")
    for bit, label, y in ((0x01, "reset", 7.4), (0x02, "tracker-only", 7.7)):
        hit = (s.flags & bit) != 0
        if hit.any():
            ax.plot(t[hit], np.full(hit.sum(), y), "|", ms=8, label=label)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="lower right", fontsize=8)
    cx.plot(t, s.accepted, ".", ms=2, label="accepted")
    cx.plot(t, s.rejected, ".", ms=2, label="rejected")
    cx.set(xlabel="s since start", ylabel="per second")
    cx.legend(loc="upper right", fontsize=8)
    return _png(fig)


def fig_residuals(s: AttitudeSeries, start: float) -> bytes:
    fig, (ax, cx) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    t = s.epoch - start
    for i in range(3):
        ax.plot(t, s.innovation[:, i] / ARCSEC, ".", ms=2, label=AXES[i])
    ax.set(ylabel="innovation [arcsec]", title="Tracker residuals, body axes (latest per second; cf. Fig 14)")
    ax.legend(loc="upper right", fontsize=8)
    ok = np.isfinite(s.chi2) & (s.chi2 > 0)
    cx.semilogy(t[ok], s.chi2[ok], ".", ms=2)
    cx.axhline(chi2.ppf(0.975, 3), color="r", lw=0.8, label="chi2(3) 97.5 %")
    cx.set(xlabel="s since start", ylabel="NIS (chi-square)")
    cx.legend(loc="upper right", fontsize=8)
    return _png(fig)


def fig_misalignment(s: AttitudeSeries, start: float) -> bytes:
    fig, axs = plt.subplots(3, 1, figsize=(10, 6), sharex=True)
    t = s.epoch - start
    for i, ax in enumerate(axs):
        ax.plot(t, s.misalignment[:, i], lw=1, label="estimate")
        ax.plot(t, s.mis_truth[:, i], "k--", lw=1, label="truth")
        ax.set_ylabel(f"{AXES[i]} [arcsec]")
    axs[0].set_title("AST2-vs-AST1 misalignment estimate, AST2 axes (cf. Fig 17, Table 6)")
    axs[0].legend(loc="upper right", fontsize=8)
    axs[-1].set_xlabel("s since start")
    return _png(fig)


def _moving_mean(x: np.ndarray, window: int) -> np.ndarray:
    window = max(1, min(window, len(x)))        # "same" convolution keeps len(x) only if window <= len(x)
    ok = np.isfinite(x)
    num = np.convolve(np.where(ok, x, 0.0), np.ones(window), "same")
    den = np.convolve(ok.astype(float), np.ones(window), "same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


def fig_nees(s: AttitudeSeries, start: float, t0: float) -> bytes:
    fig, axs = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    t = s.epoch - start
    for ax, values, dof, name in ((axs[0], s.nees, 6, "NEES (attitude + bias, 6 dof)"),
                                  (axs[1], s.nees_attitude, 3, "NEES (attitude, 3 dof)")):
        _warmup(ax, start, t0)
        ok = np.isfinite(values) & (values > 0)
        ax.semilogy(t[ok], values[ok], ".", ms=2, color="0.5", label="per second")
        ax.semilogy(t, _moving_mean(values, NEES_WINDOW_S), "C0", lw=1, label=f"{NEES_WINDOW_S} s mean")
        low, high = chi2.ppf([0.025, 0.975], dof)
        ax.axhline(dof, color="k", lw=0.8)
        for y in (low, high):
            ax.axhline(y, color="r", lw=0.8, ls="--")
        ax.set(ylabel=name)
        ax.legend(loc="upper right", fontsize=8)
    axs[0].set_title("NEES with its per-sample chi-square 95 % bounds (dashed) and expected value")
    axs[-1].set_xlabel("s since start")
    return _png(fig)


def attitude_figures(s: AttitudeSeries, start: float, t0: float) -> dict[str, bytes]:
    return {"Gyro bias estimate vs truth": fig_bias(s, start, t0),
            "Attitude error": fig_attitude_error(s, start, t0),
            "NEES": fig_nees(s, start, t0),
            "Attitude status": fig_status(s, start),
            "Tracker residuals": fig_residuals(s, start),
            "Misalignment estimate": fig_misalignment(s, start)}
