"""How well can any tag corrector coast between bursts? An idealised bound, not the FSW.

Between bursts the bus says nothing about the IMU clock, so a corrector must extrapolate its
offset over a drift period (10 ms / rate: 1,000 s at 10 ppm). This gives the extrapolation an
advantage no FSW has: every burst is one exact-time offset measurement with white noise
(`--noise`, us), no delay jitter, no lock-in. The clock wanders as the emulator's default
(0.5 ppm, 3 h period). At each second of the scored span a ridge polynomial (the priors of
fsw_under_test.clock_fit) is fitted causally to the bursts of the window and extrapolated; the
RMS and max of its error are averaged over three burst phases. Prints figures, asserts nothing.
Usage: python bench/coast_limit.py [--rates 10 13 16 22 34] [--noise 1 2] [--span 3000 6000]
"""
from __future__ import annotations

import argparse
import math

import numpy as np

WANDER_PPM, WANDER_PERIOD_S = 0.5, 10_800.0
SCALE_S, DRIFT_PPM_H, BEND_PPM_H2, TIMESCALE_S = 100.0, 1.5, 2.0, 1719.0   # clock_fit's priors


def wander(t: np.ndarray) -> np.ndarray:
    """The clock's offset from its mean rate, s (the rate wander integrated)."""
    w = 2 * math.pi / WANDER_PERIOD_S
    return WANDER_PPM * 1e-6 / w * (1 - np.cos(w * t))


def prior_information(degree: int) -> np.ndarray:
    sig = [1.0, 300e-6 * SCALE_S, DRIFT_PPM_H * 1e-6 / 3600 / 2 * SCALE_S ** 2]
    d3 = BEND_PPM_H2 * 1e-6 / 3600 ** 2
    sig += [d3 / TIMESCALE_S ** (k - 3) / math.factorial(k) * SCALE_S ** k for k in range(3, degree + 1)]
    return np.array(sig[:degree + 1]) ** -2.0


def coast_errors(rate_ppm: float, degree: int, window_max_s: float, noise_s: float, span: tuple[float, float],
                 phase: float, seed: int) -> np.ndarray:
    period = 0.01 / (abs(rate_ppm) * 1e-6)
    bursts = np.arange(phase * period, span[1] + 1, period)
    offsets = wander(bursts) + noise_s * np.random.default_rng(seed).standard_normal(len(bursts))
    window = min(max(2400.0, 5 * period), window_max_s)      # clock_fit.window_s()
    info = np.diag(prior_information(degree))
    errors = []
    for t in np.arange(*span, 5.0):
        m = (bursts <= t) & (bursts > t - window)
        x = ((bursts[m] - bursts[m].max()) / SCALE_S)[:, None] ** np.arange(degree + 1)
        beta = np.linalg.solve(x.T @ x / noise_s ** 2 + info, x.T @ offsets[m] / noise_s ** 2)
        v = (t - bursts[m].max()) / SCALE_S
        errors.append(np.polynomial.polynomial.polyval(v, beta) - wander(np.array(t)))
    return np.asarray(errors)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[10, 12, 13.6, 16, 22.6, 34])
    parser.add_argument("--noise", type=float, nargs="+", default=[1.0, 2.0], help="burst offset 1-sigma, us")
    parser.add_argument("--span", type=float, nargs=2, default=[3000.0, 6000.0], help="scored MET span, s")
    args = parser.parse_args()
    print(f"scored {args.span[0]:.0f}-{args.span[1]:.0f} s; RMS / max of the extrapolated offset error, us")
    print(f"{'rate ppm':>8s} {'noise us':>8s} {'cubic <=3000 s':>16s} {'quintic <=6000 s':>18s}")
    for rate in args.rates:
        for noise in args.noise:
            cells = []
            for degree, window in ((3, 3000.0), (5, 6000.0)):
                runs = [coast_errors(rate, degree, window, noise * 1e-6, tuple(args.span), ph, k)
                        for k, ph in enumerate((0.0, 0.3, 0.6))]
                rms = np.mean([np.sqrt(np.mean(e ** 2)) for e in runs]) * 1e6
                cells.append(f"{rms:7.2f} / {max(np.abs(e).max() for e in runs) * 1e6:6.1f}")
            print(f"{rate:8.1f} {noise:8.1f} {cells[0]:>16s} {cells[1]:>18s}")


if __name__ == "__main__":
    main()
