"""Chi-square consistency tests of a filter: the mean of NEES / NIS samples against its 95 % interval.

For N independent chi2(d) samples, N * mean ~ chi2(d N), so the interval of the mean is
chi2.ppf([0.025, 0.975], d N) / N (Bar-Shalom, Li, Kirubarajan, ch. 5.4). That holds for NIS
(a consistent filter's innovations are white) and for an ensemble at one instant (independent
runs), but NEES samples of ONE run are correlated in time (a bias error lasts hours), which makes
that interval far too narrow. The "effective" interval uses N_eff = N / tau instead, tau being the
integrated autocorrelation time of the series (Geyer's initial positive sequence estimator): an
approximation that holds only when the errors decorrelate well inside the window (attitude, not a
bias error that lasts hours: tests/test_montecarlo.py measures 50 % coverage then). An ensemble
of independent runs needs no such estimate (harness.ensemble).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.stats import chi2

LEVEL = 0.95


def chi2_mean_interval(dof: int, n: float, level: float = LEVEL) -> tuple[float, float]:
    """Interval of the mean of n independent chi2(dof) values."""
    tail = (1.0 - level) / 2.0
    low, high = chi2.ppf([tail, 1.0 - tail], dof * n) / n
    return float(low), float(high)


def autocorrelation_time(x: np.ndarray) -> float:
    """tau = 1 + 2 sum rho_k, summed over Geyer's initial positive sequence of pair sums; >= 1."""
    x = np.asarray(x, float) - np.mean(x)
    n = len(x)
    if n < 4 or not np.any(x):
        return 1.0
    f = np.fft.rfft(x, 2 * n)
    acov = np.fft.irfft(f * np.conj(f))[:n]
    rho = acov / acov[0]
    pairs = rho[:n - n % 2].reshape(-1, 2).sum(axis=1)      # rho_0 + rho_1, rho_2 + rho_3, ...
    positive = np.flatnonzero(pairs <= 0)
    stop = positive[0] if len(positive) else len(pairs)
    return float(max(1.0, 2.0 * pairs[:stop].sum() - 1.0))


@dataclass
class MeanTest:
    mean: float
    samples: int
    bound_low: float
    bound_high: float
    mean_in_bounds: int            # 1/0, so profile criteria can require it (min = 1)
    effective_samples: float
    effective_bound_low: float
    effective_bound_high: float
    mean_in_effective_bounds: int

    def metrics(self, prefix: str) -> dict:
        return {f"{prefix}_{k}": v for k, v in asdict(self).items()}


def mean_test(values: np.ndarray, dof: int, independent: bool = False) -> MeanTest | None:
    """Test the mean of chi2(dof) samples; independent=True skips the autocorrelation estimate."""
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return None
    mean = float(np.mean(x))
    low, high = chi2_mean_interval(dof, len(x))
    n_eff = float(len(x)) if independent else len(x) / autocorrelation_time(x)
    e_low, e_high = chi2_mean_interval(dof, n_eff)
    return MeanTest(mean, int(len(x)), low, high, int(low <= mean <= high), n_eff, e_low, e_high,
                    int(e_low <= mean <= e_high))


def empty_metrics(prefix: str) -> dict:
    return {f"{prefix}_{name}": None for name in MeanTest.__dataclass_fields__}
