"""Window-bracket fit: the IMU clock -> MET mapping from every bus window constraint.

What the bus tells us. A pull at MET B that reads a new message m, after a pull at MET A that read
an older one, proves put_m in (A, B] (a skipped message shares the window of the one read after
it; a stale pull moves A forward: nothing was put in its window). The put is the sampling instant
plus the ICD latency L plus a delay d >= 0, so with t(tau) the MET of IMU time tau:
    A - L - d < t(tau_m) <= B - L - d.
The upper edge is hard; the lower one is soft by d. Far from the pull grid both edges are slack and
say nothing; they bind only in a burst and its MET.0108 tail, every ~200 s.

Estimator. Maximum likelihood over a sliding window (the last `window_s` of MET) of the exact
interval-censored likelihood P(A < put <= B) with an exponential put delay of unknown mean mu:
    log P = log(1 - exp(-(B - e)/mu))            if e >= A   (e = t(tau) + L: a log barrier at B)
          = -(A - e)/mu + log(1 - exp(-(B - A)/mu)) if e < A (the put was delayed past A)
It is concave in the clock model, so Newton with a feasibility-keeping line search finds the
optimum; mu is re-estimated between Newton solves (1-D concave problem, weak prior), which makes
the fit valid from zero jitter (mu -> floor: the brackets become hard) to heavy jitter. The
clock model is t(tau) = M_a + (tau - tau_a) + c0 + c1 v + ... + c5 v^5 (v: IMU time from the
newest data, in units of SCALE_S): offset, rate, rate drift and higher bends, with zero-centred
priors on all but the offset and rate that follow a thermal wander of the rate (~0.5 ppm over
hours: the paper's drift period is constant to +/-2 s of 200 s over hours), so the estimate
coasts between bursts on the rate and its trend. The window holds WINDOW_BURSTS drift periods
(at least window_s): a burst fixes the offset, several the rate and its trend. Between bursts
the clock is unobserved: the coast error, not the burst, sets the accuracy of slow clocks
(10-15 ppm: 700-1,000 s coasts). Why not the alternatives: a hard
interval (set-membership) filter is wrong with delay jitter (its lower bounds are soft); a
Gaussian filter with moment matching needs mu known; a particle filter costs too much per message.

Cost and memory. Only constraints within a margin of the current prediction are stored (they
are the only ones with a non-negligible likelihood gradient), plus the tightest upper and lower
one of each second whatever the margin (so a wrong start-up estimate cannot throw away the burst
that corrects it), in a fixed-capacity ring buffer; the fit runs at Sync, and only when new
near-binding constraints arrived. Per message: one polynomial evaluation and a few comparisons.
Once locked, a second's redundant constraints are merged into weighted rows (_reduce), so a slow
clock's long bursts fit in the ring. Limits: the first burst alone fixes the offset but hardly
the rate (within a burst the rate is confounded with mu), so tags are good from the second
burst on, and flagged so (tag_valid: SAMPLE_TAG_VALID only with the tag's 1-sigma below 10 us and
two bursts in); the rate-drift prior (drift_sigma_ppm_per_h) trades noise against tracking a
wander much faster than the thermal one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fsw_under_test.bracket_likelihood import DelayTerms, bracket_terms, bracket_values
from fsw_under_test.constraint_buffer import ConstraintBuffer
from icd.messages import IMU_COUNTS_PER_MESSAGE, IMU_COUNTS_PER_S, IMU_NOMINAL_LATENCY_S

MESSAGE_PERIOD_S = IMU_COUNTS_PER_MESSAGE / IMU_COUNTS_PER_S   # IMU seconds between messages
SCALE_S = 100.0          # time unit of the polynomial (conditioning)
MINOR_FRAME_S = 0.01     # nominal window width (drift period = one window lost or gained)
# Fixed design constants (not flight parameters: icd.flight_params registers FitConfig's fields)
WINDOW_BURSTS = 5.0                  # the fit's window holds this many drift periods (>= window_s) ...
WINDOW_MAX_S = 6000.0                # ... up to this (the quintic follows a 3 h wander over it)
MERGE_STEP = 0.1                     # a second's slack constraints merged within this relative slack
DRIFT_RATE_SIGMA_PPM_PER_H2 = 2.0    # prior on the rate drift's rate (a 0.5 ppm wander over 3 h: 2.2)
DEGREE = 5                           # of the clock polynomial delta(v)
WANDER_TIMESCALE_S = 1719.0          # priors beyond the cubic: each derivative the one before / this (3 h / 2 pi)
TAG_VALID_SIGMA_S = 10.0e-6          # SAMPLE_TAG_VALID: tag 1-sigma a second ahead below this ...
VALID_SPAN_PERIODS = 1.0             # ... and binding constraints spanning this many drift periods


@dataclass(frozen=True)
class FitConfig:
    latency_s: float = IMU_NOMINAL_LATENCY_S
    met_resolution_s: float = 1.0e-6      # pull MET quantisation: brackets widened by half of it
    window_s: float = 2400.0              # constraints older than this (MET) leave the fit (or WINDOW_BURSTS)
    capacity: int = 40_000                # ring buffer of binding constraints
    margin_s: float = 5.0e-5              # keep a constraint this close (plus 5 mu and 4 sigma)
    margin_cap_s: float = 1.0e-3          # ... unless 4 sigma exceeds this
    rate_sigma_ppm: float = 300.0         # prior on the rate error (centred on 0)
    drift_sigma_ppm_per_h: float = 1.5    # prior on the rate drift (centred on 0)
    delay_prior_mean_s: float = 1.0e-4    # prior on mu: pseudo-observations of the put delay
    delay_prior_count: float = 0.3
    delay_min_s: float = 2.0e-7
    delay_max_s: float = 4.0e-3
    newton_iterations: int = 15
    delay_iterations: int = 8


def _weighted(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """x * w[:, None], one column at a time (broadcasting over 3 columns is ~4x slower)."""
    out = np.empty_like(x)
    for j in range(x.shape[1]):
        np.multiply(x[:, j], w, out=out[:, j])
    return out


class WindowBracketFit:
    """Causal, bounded-memory estimate of the MET of each IMU message's sampling instant."""

    def __init__(self, config: FitConfig = FitConfig()) -> None:
        self.cfg = config
        self.buffer = ConstraintBuffer(config.capacity)
        self.beta = np.zeros(DEGREE + 1)   # c0..cn of delta(v), v = (u - u_ref) / SCALE_S
        self.cov = np.full((DEGREE + 1, DEGREE + 1), np.nan)
        self.u_ref = 0.0
        self.delay_mean_s = config.delay_prior_mean_s
        self.anchor: tuple[float, float] | None = None   # (tau_a, M_a)
        self._lower_met: float | None = None             # last pull that read an older message
        self._last_tau: float | None = None
        self._margin = config.margin_s
        self.tag_sigma_s = math.inf                      # Laplace 1-sigma of the tag a second ahead
        self._fresh = 0
        self._locked = False                             # calibrated once: rows merged from then on
        self._binding_span = 0.0                         # IMU time spanned by the binding constraints
        self._last_met = 0.0
        self._tightest: list = [math.inf, None, -math.inf, None]   # slack_hi, row, slack_lo, row

    # --- per pull ----------------------------------------------------------------------
    def observe(self, pull_met: np.ndarray, tau: np.ndarray, is_new: np.ndarray, n_skipped: np.ndarray) -> None:
        """Pulls in order (a second's): their MET, the IMU time of the message each read, new or
        stale, skips. Each message newer than any before is bracketed by its pull and the one
        before; the messages it skipped share that window."""
        if not len(pull_met):
            return
        if self.anchor is None:
            self.anchor = (float(tau[0]), float(pull_met[0]) - self.cfg.latency_s - MINOR_FRAME_S / 2)
            self.u_ref = 0.0
        last = -math.inf if self._last_tau is None else self._last_tau
        newest = np.maximum.accumulate(np.concatenate([[last], np.where(is_new, tau, -math.inf)]))
        before = newest[:-1]                                  # newest message before each pull
        rows = np.flatnonzero(is_new & (tau > before))
        first = np.where(np.isinf(before[rows]), n_skipped[rows], np.round((tau[rows] - before[rows]) / MESSAGE_PERIOD_S) - 1)
        spans = np.maximum(first, 0).astype(np.int64) + 1     # messages bracketed by each pull
        lower = np.concatenate([[math.nan if self._lower_met is None else self._lower_met], pull_met[:-1]])
        if np.maximum.reduce(spans, initial=1) == 1:          # no skipped message: one per pull
            self._bracket(tau[rows], lower[rows], pull_met[rows])
        else:
            at = np.repeat(rows, spans)
            j = np.repeat(np.cumsum(spans), spans) - np.arange(len(at)) - 1   # spans-1 down to 0 per pull
            self._bracket(tau[at] - j * MESSAGE_PERIOD_S, lower[at], pull_met[at])
        if np.isfinite(newest[-1]):
            self._last_tau = float(newest[-1])
        self._lower_met = self._last_met = float(pull_met[-1])

    def _bracket(self, tau: np.ndarray, lower_met: np.ndarray, upper_met: np.ndarray) -> None:
        tau_a, met_a = self.anchor
        u = tau - tau_a
        base = met_a + u + self.cfg.latency_s
        half = self.cfg.met_resolution_s / 2
        hi = upper_met - base + half
        lo = np.where(np.isnan(lower_met), hi - 1.0, lower_met - base - half)
        pred = self._delta(u)
        near = (hi - pred < self._margin + 5 * self.delay_mean_s) | (lo - pred > -self._margin)
        self.buffer.add(u[near], lo[near], hi[near], upper_met[near])
        self._fresh += int(np.count_nonzero(near))
        # Far from binding under the current estimate; the tightest of each second is kept
        # anyway, so a wrong estimate (start-up) cannot discard the constraints that correct it.
        far = np.flatnonzero(~near)
        if not len(far):
            return
        slack_hi, slack_lo = (hi - pred)[far], (lo - pred)[far]
        i, k = int(np.argmin(slack_hi)), int(np.argmax(slack_lo))   # the first of equals, as in order
        row = lambda n: (float(u[far[n]]), float(lo[far[n]]), float(hi[far[n]]), float(upper_met[far[n]]))
        if slack_hi[i] < self._tightest[0]:
            self._tightest[0], self._tightest[1] = float(slack_hi[i]), row(i)
        if slack_lo[k] > self._tightest[2]:
            self._tightest[2], self._tightest[3] = float(slack_lo[k]), row(k)

    def _reduce(self, u, lo, hi, met, w):
        """Constraints (u, lo, hi, met, w) to store: fewer rows, weighted w, same likelihood.
        Why: a burst sweeps the put phase past a pull edge by |rate| x 10 ms per message (0.1 us
        at 10 ppm), so a slow clock's burst left ~15,000 near constraints; the 12,000 ring then
        held under one burst and the rate was unknown between bursts (100-800 us errors at 10-20
        ppm). A second's rows are merged (weighted means of u, lo, hi; w their count) where that
        keeps their summed log-likelihood: puts delayed well past the lower edge (lo - delta >
        band: linear in delta, so exactly), and rows with both edges beyond the band whose slack
        x = min(hi - delta, delta - lo) agrees to a factor 1 + MERGE_STEP (smooth on that scale).
        Each row is still one observed outcome: nothing is dropped (dropping one in k read in
        time would forget which puts were late, and cost accuracy). Before the first lock-in
        (no reliable delta) every row is kept; after it, the band kept whole is the margin plus
        4 sigma of the prediction however large."""
        if not self._locked or not len(u) or not math.isfinite(self.tag_sigma_s):
            return u, lo, hi, met, w
        pred = self._delta(u)
        band = self.cfg.margin_s + 4.0 * self.tag_sigma_s
        s_hi, s_lo = hi - pred, pred - lo
        pushed = -s_lo > band
        x = np.minimum(s_hi, s_lo)
        merge = pushed | (x > band)
        if np.count_nonzero(merge) < 2:
            return u, lo, hi, met, w
        edge = np.where(pushed, 0, np.where(s_hi < s_lo, 1, 2))
        scale = np.floor(np.log(np.maximum(x, band) / band) / math.log1p(MERGE_STEP))
        key = (np.floor(met) * 4 + edge) * 4096 + np.where(pushed, 0, np.minimum(scale, 4095))
        _, group = np.unique(key[merge], return_inverse=True)
        wm = w[merge]
        total = np.bincount(group, wm)
        mean = lambda a: np.bincount(group, a[merge] * wm) / total
        last = np.full(len(total), -np.inf)
        np.maximum.at(last, group, met[merge])
        merged = (mean(u), mean(lo), mean(hi), last, total)
        rows = [np.concatenate([a[~merge], b]) for a, b in zip((u, lo, hi, met, w), merged)]
        order = np.argsort(rows[3], kind="stable")
        return tuple(r[order] for r in rows)

    # --- per second ----------------------------------------------------------------------
    def update(self) -> None:
        """Refit (at Sync) when new binding constraints arrived: a warm-started Newton solve
        for the clock model, then one re-estimate of the delay mean (it converges over seconds).
        The second's new rows are merged first (_reduce; here, not per pull, so that arrays of
        pulls cut anywhere store what pull-by-pull observation does)."""
        if self._locked:
            self.buffer.reduce_newest(self._fresh, self._reduce)
        for row in ({self._tightest[1], self._tightest[3]} - {None}) if not self.calibrated else ():
            self.buffer.add(*row)     # once locked the margin's 4 sigma keeps what can correct it
        self._tightest = [math.inf, None, -math.inf, None]
        if self._fresh == 0 or self.anchor is None:
            if self.anchor is not None and np.isfinite(self.cov[0, 0]):
                self._set_margin()       # coasting: the tag's sigma grows with the horizon
            return
        self._fresh = 0
        if self.calibrated and not self._locked:
            # the constraints stored before lock-in were kept whole (no reliable delta): merge them now
            self._locked = True
            self.buffer.compact(self._reduce)
        u, lo, hi, w = self.buffer.recent(self._last_met - self.window_s())
        self._recentre(float(u.max()))
        x = self._design(u)
        delta = self._newton(x, lo, hi, w)
        self._fit_delay(delta, lo, hi, w)
        self._set_margin()
        band = self.cfg.margin_s + 4.0 * self.tag_sigma_s
        binding = u[(hi - delta < band) | (delta - lo < band)]
        self._binding_span = float(binding.max() - binding.min()) if len(binding) else 0.0

    def window_s(self) -> float:
        """MET span of the fit: window_s, or WINDOW_BURSTS drift periods (up to WINDOW_MAX_S).
        Why: a burst fixes the offset, the rate comes from several; at 20 ppm a burst comes every
        500 s, so a fixed 900 s held one or two and the coasting error grew to tens of us."""
        if not self.calibrated:
            return self.cfg.window_s
        return min(max(self.cfg.window_s, WINDOW_BURSTS * self.drift_period_s), max(WINDOW_MAX_S, self.cfg.window_s))

    def _design(self, u: np.ndarray) -> np.ndarray:
        v = (u - self.u_ref) / SCALE_S
        x = np.empty((len(v), len(self.beta)))   # np.vander(v, increasing=True) a column at a time (5x faster)
        x[:, 0] = 1.0
        for k in range(1, x.shape[1]):
            np.multiply(x[:, k - 1], v, out=x[:, k])
        return x

    def _recentre(self, u_ref: float) -> None:
        d = (u_ref - self.u_ref) / SCALE_S
        n = len(self.beta)
        # Taylor shift: c'_j = sum_k c_k C(k, j) d^(k - j)
        self.beta = np.array([sum(self.beta[k] * math.comb(k, j) * d ** (k - j) for k in range(j, n)) for j in range(n)])
        self.u_ref = u_ref

    def _prior(self) -> np.ndarray:
        """Information (diagonal) of the zero-centred priors on the coefficients: the offset's (1 s)
        only keeps the Hessian invertible before the first burst; the rate's is wide; the k-th
        derivative of delta (k >= 2) has the sigma of a wander's: drift_sigma_ppm_per_h, then
        DRIFT_RATE_SIGMA_PPM_PER_H2, then each the one before / WANDER_TIMESCALE_S (a sinusoid
        A sin(t / T) has derivatives A / T^k). Why past the cubic: a slow clock needs a window of
        several 700-1,000 s drift periods, over which a 3 h wander's fourth derivative leaves a
        cubic 10-20 us off at the newest burst, and the coast extrapolates that; the priors keep
        the higher terms from fitting noise and put their uncertainty into tag_sigma_s.
        Measured (clock_sweep seeds 300-319, every tag after lock-in): cubic over <= 3,000 s
        worst 10.3 us RMS, quintic over <= 6,000 s worst 8.8 us."""
        s_rate = self.cfg.rate_sigma_ppm * 1e-6 * SCALE_S
        s_drift = self.cfg.drift_sigma_ppm_per_h * 1e-6 / 3600.0 / 2 * SCALE_S ** 2
        d3 = DRIFT_RATE_SIGMA_PPM_PER_H2 * 1e-6 / 3600.0 ** 2        # third derivative of delta, 1/s^2
        sigmas = [1.0, s_rate, s_drift] + [d3 / WANDER_TIMESCALE_S ** (k - 3) / math.factorial(k) * SCALE_S ** k
                                            for k in range(3, len(self.beta))]
        return np.array(sigmas[:len(self.beta)]) ** -2.0

    @staticmethod
    def _value(beta, x, lo, hi, w, lam, info) -> float:
        """The objective alone (the line search needs no derivatives)."""
        return float(bracket_values(x @ beta, lo, hi, lam) @ w) - 0.5 * float(info @ beta ** 2)

    @staticmethod
    def _objective(beta, x, lo, hi, w, lam, info) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """Value, gradient and Hessian (constraints weighted by w), and delta = x beta."""
        delta = x @ beta
        value, d1, d2 = bracket_terms(delta, lo, hi, lam)
        d1 *= w
        d2 *= w
        f = float(value @ w) - 0.5 * float(info @ beta ** 2)
        g = x.T @ d1 - info * beta
        h = _weighted(x, d2).T @ x - np.diag(info)
        return f, g, h, delta

    def _newton(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Fit beta; returns x beta."""
        lam = 1.0 / self.delay_mean_s
        info = self._prior()
        beta = self._feasible(self.beta, x, hi)
        f, g, h, delta = self._objective(beta, x, lo, hi, w, lam, info)
        for _ in range(self.cfg.newton_iterations):
            step = -np.linalg.solve(h, g)
            dx = x @ step
            room = np.where(dx > 0, (hi - delta) / np.where(dx > 0, dx, 1.0), np.inf)
            alpha, slope = min(1.0, 0.99 * float(room.min())), float(g @ step)
            while alpha > 1e-12:
                if self._value(beta + alpha * step, x, lo, hi, w, lam, info) >= f + 1e-4 * alpha * slope:
                    break
                alpha *= 0.5
            else:
                break
            beta = beta + alpha * step
            f, g, h, delta = self._objective(beta, x, lo, hi, w, lam, info)
            if float(np.abs(alpha * dx).max()) < 1e-9:
                break
        self.beta = beta
        self.cov = np.linalg.inv(-h)
        return delta

    @staticmethod
    def _feasible(beta: np.ndarray, x: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Shift the offset down until every upper edge is strictly respected."""
        excess = float((x @ beta - hi).max())
        if excess < -1e-9:
            return beta
        shift = np.zeros_like(beta)
        shift[0] = excess + 1e-7
        return beta - shift

    def _fit_delay(self, delta: np.ndarray, lo: np.ndarray, hi: np.ndarray, w: np.ndarray) -> None:
        cfg = self.cfg
        k, s = cfg.delay_prior_count, cfg.delay_prior_count * cfg.delay_prior_mean_s
        lam_min, lam_max = 1.0 / cfg.delay_max_s, 1.0 / cfg.delay_min_s
        lam = 1.0 / self.delay_mean_s
        terms = DelayTerms(delta, lo, hi, w)
        for _ in range(cfg.delay_iterations):
            g, h = terms.score(lam, k, s)
            new = min(max(lam - g / h, lam / 4), lam * 4, lam_max)
            new = max(new, lam_min)
            if abs(new - lam) < 1e-4 * lam:
                lam = new
                break
            lam = new
        self.delay_mean_s = 1.0 / lam

    def _set_margin(self) -> None:
        """Margin for storing constraints: base + 4 sigma of the prediction a second ahead."""
        v = (self._last_u() + 1.0 - self.u_ref) / SCALE_S
        xv = v ** np.arange(len(self.beta))
        self.tag_sigma_s = math.sqrt(max(float(xv @ self.cov @ xv), 0.0))
        spread = 4.0 * self.tag_sigma_s
        # an estimate uncertain by more than a millisecond cannot tell binding from slack
        self._margin = self.cfg.margin_s + (spread if spread < self.cfg.margin_cap_s else 0.0)

    def _last_u(self) -> float:
        """IMU time of the newest message, from the anchor."""
        return 0.0 if self.anchor is None else (self._last_tau or 0.0) - self.anchor[0]

    # --- outputs -------------------------------------------------------------------------
    def _delta(self, u: float | np.ndarray):
        return np.polynomial.polynomial.polyval((u - self.u_ref) / SCALE_S, self.beta)

    def met_of(self, tau: float | np.ndarray):
        """MET of the sampling instant of the message(s) with unwrapped IMU time tau."""
        tau_a, met_a = self.anchor
        u = np.asarray(tau, float) - tau_a
        return met_a + u + self._delta(u)

    @property
    def calibrated(self) -> bool:
        """The fit has locked on the clock: its tag uncertainty is well below a window."""
        return 4.0 * self.tag_sigma_s < self.cfg.margin_cap_s

    @property
    def tag_valid(self) -> bool:
        """Tags trusted (SAMPLE_TAG_VALID): their 1-sigma a second ahead is below TAG_VALID_SIGMA_S
        and the binding constraints span most of a drift period (two bursts). Why both: within
        the first burst the rate is confounded with the delay mean and the Laplace sigma is
        over-confident (valid tags 50-90 us off at -20 and -80 ppm on sigma alone). Why not a
        looser bound: the sigma is conservative in some long coasts (13.6 ppm: tags with 8.8 us
        RMS flagged untrusted) but over-confident in others (-20 ppm, 0.3 ms jitter: 24-33 us
        errors at 10-20 us sigma; -80 ppm, 0.3 ms: 10-25 us at 8-15 us in the first 1,000 s)."""
        return self.tag_sigma_s < TAG_VALID_SIGMA_S and self._binding_span >= VALID_SPAN_PERIODS * self.drift_period_s

    @property
    def rate_error_ppm(self) -> float:
        """IMU clock rate error dtau/dt - 1 at the newest message, ppm (negative: IMU slow)."""
        v = (self._last_u() - self.u_ref) / SCALE_S
        slope = float(np.polynomial.polynomial.polyval(v, np.polynomial.polynomial.polyder(self.beta))) / SCALE_S
        return (1.0 / (1.0 + slope) - 1.0) * 1e6

    @property
    def drift_period_s(self) -> float:
        """MET for the IMU clock to lose or gain one 10 ms window (the burst spacing)."""
        ppm = abs(self.rate_error_ppm)
        return MINOR_FRAME_S / (ppm * 1e-6) if ppm > 0 else math.inf

    def state_size(self) -> int:
        """Numbers held: constant whatever the run length (the ring buffer is preallocated)."""
        return 5 * len(self.buffer.u) + self.beta.size + self.cov.size + 8
