"""The S-SIRU's own clock: tau(t), IMU seconds as a smooth function of MET.

tau(t) = tau0 + (t - t0)(1 + r) + A P/(2 pi) (cos(phi) - cos(2 pi (t - t0)/P + phi)),
i.e. the rate dtau/dt = 1 + r + A sin(2 pi (t - t0)/P + phi) integrated in closed form
(r, A in ppm of the MET rate). The inverse is exact to rounding (Newton on a monotonic function).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

PPM = 1.0e-6


@dataclass(frozen=True)
class ImuClock:
    t0: float                    # MET at which tau == tau0
    tau0: float = 0.0            # IMU seconds at t0
    rate_error_ppm: float = 0.0  # mean rate error: < 0 means the IMU clock is slow
    wander_ppm: float = 0.0      # amplitude of the sinusoidal rate wander
    wander_period_s: float = 10_800.0
    wander_phase_deg: float = 0.0

    def __post_init__(self) -> None:        # constants of the closed form, once (tau is called per frame batch)
        object.__setattr__(self, "_omega", 2.0 * math.pi / self.wander_period_s)
        object.__setattr__(self, "_phase", math.radians(self.wander_phase_deg))
        object.__setattr__(self, "_cos_phase", math.cos(self._phase))

    def rate(self, t: np.ndarray | float) -> np.ndarray:
        """dtau/dt at MET t."""
        dt = np.asarray(t, float) - self.t0
        return 1.0 + PPM * (self.rate_error_ppm + self.wander_ppm * np.sin(self._omega * dt + self._phase))

    def elapsed(self, t: np.ndarray | float) -> np.ndarray:
        """tau(t) - tau0: IMU seconds since t0 (kept separate from tau0 for precision)."""
        dt = np.asarray(t, float) - self.t0
        wander = self.wander_ppm * PPM / self._omega * (self._cos_phase - np.cos(self._omega * dt + self._phase))
        return dt * (1.0 + self.rate_error_ppm * PPM) + wander

    def tau(self, t: np.ndarray | float) -> np.ndarray:
        return self.tau0 + self.elapsed(t)

    def t_of_elapsed(self, elapsed: np.ndarray | float) -> np.ndarray:
        """MET at which tau - tau0 == elapsed (vectorised Newton; quadratic convergence)."""
        target = np.asarray(elapsed, float)
        t = self.t0 + target / (1.0 + self.rate_error_ppm * PPM)
        for _ in range(4):   # the error shrinks by ~1e-6 per step from <= 1 ms: 3 steps reach rounding
            t = t - (self.elapsed(t) - target) / self.rate(t)
        return t

    def t_of_tau(self, tau: np.ndarray | float) -> np.ndarray:
        return self.t_of_elapsed(np.asarray(tau, float) - self.tau0)
