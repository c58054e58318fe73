"""Chi-square consistency tests of a filter: the mean of NEES / NIS samples against its 95 % interval.

For N independent chi2(d) samples, N * mean ~ chi2(d N), so the interval of the mean is
chi2_ppf([0.025, 0.975], d N) / N (Bar-Shalom, Li, Kirubarajan, ch. 5.4). That holds for NIS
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

from harness.scoring.stats import AutoCovariance, chi2_ppf

LEVEL = 0.95


def chi2_mean_interval(dof: int, n: float, level: float = LEVEL) -> tuple[float, float]:
    """Interval of the mean of n independent chi2(dof) values."""
    tail = (1.0 - level) / 2.0
    low, high = chi2_ppf([tail, 1.0 - tail], dof * n) / n
    return float(low), float(high)


def geyer_tau(rho: np.ndarray) -> float:
    """tau = 1 + 2 sum rho_k, summed over Geyer's initial positive sequence of pair sums; >= 1."""
    n = len(rho)
    if n < 4 or not np.isfinite(rho).all() or rho[0] <= 0:
        return 1.0
    pairs = rho[:n - n % 2].reshape(-1, 2).sum(axis=1)      # rho_0 + rho_1, rho_2 + rho_3, ...
    positive = np.flatnonzero(pairs <= 0)
    stop = positive[0] if len(positive) else len(pairs)
    return float(max(1.0, 2.0 * pairs[:stop].sum() - 1.0))


def autocorrelation_time(x: np.ndarray) -> float:
    """geyer_tau of a whole series (FFT autocorrelation): the reference the streaming one matches."""
    x = np.asarray(x, float) - np.mean(x)
    n = len(x)
    if n < 4 or not np.any(x):
        return 1.0
    f = np.fft.rfft(x, 2 * n)
    acov = np.fft.irfft(f * np.conj(f))[:n]
    return geyer_tau(acov / acov[0])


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


def empty_metrics(prefix: str) -> dict:
    return {f"{prefix}_{name}": None for name in MeanTest.__dataclass_fields__}


class StreamingMeanTest:
    """The mean test of a chi2(dof) series fed one value at a time (non-finite values skipped);
    independent=True (NIS) skips the autocorrelation estimate."""

    def __init__(self, dof: int, independent: bool = False) -> None:
        self.dof, self.independent = dof, independent
        self.n, self.total = 0, 0.0
        self._acov = None if independent else AutoCovariance()

    def add(self, values: np.ndarray) -> None:
        x = np.asarray(values, float)
        x = x[np.isfinite(x)]
        self.n, self.total = self.n + len(x), self.total + float(x.sum())
        if self._acov is not None:
            self._acov.add(x)

    def result(self) -> MeanTest | None:
        if not self.n:
            return None
        mean = self.total / self.n
        low, high = chi2_mean_interval(self.dof, self.n)
        tau = 1.0 if self._acov is None or self.n < 4 else geyer_tau(self._acov.rho())
        n_eff = float(self.n) / tau
        e_low, e_high = chi2_mean_interval(self.dof, n_eff)
        return MeanTest(mean, self.n, low, high, int(low <= mean <= high), n_eff, e_low, e_high,
                        int(e_low <= mean <= e_high))

    def metrics(self, prefix: str) -> dict:
        test = self.result()
        return test.metrics(prefix) if test else empty_metrics(prefix)


def mean_test(values: np.ndarray, dof: int, independent: bool = False) -> MeanTest | None:
    """The test of a whole series at once (the streaming one, fed in one go)."""
    test = StreamingMeanTest(dof, independent)
    test.add(values)
    return test.result()
