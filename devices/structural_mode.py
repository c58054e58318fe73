"""A lightly damped structural mode excited by the turns, seen by every sensor on the bus.

In flight the calibration turns excited structural vibrations that the gyros and the trackers
both saw (AAS 06-086, Fig 16); their fast attitude changes are what made the tracker-to-IMU
latency visible. Model: one mode per body axis, the modal angle eta (rad, body components, added
to the rigid attitude) driven by the rigid body's angular acceleration alpha,
    eta'' + 2 zeta w eta' + w^2 eta = -gain alpha(t).
Scripted motion changes its acceleration in steps (turns with limited acceleration) or its rate
in steps (alpha an impulse), so eta is a closed-form sum of step responses, no integrator:
    per unit acceleration step  S(tau)  = -gain (1 - exp(-zeta w tau) (cos w_d tau + zeta w / w_d sin w_d tau)) / w^2
                                S'(tau) = -gain exp(-zeta w tau) sin(w_d tau) / w_d
    per unit rate step          S'(tau), S''(tau) = -gain exp(-zeta w tau) (cos w_d tau - zeta w / w_d sin w_d tau).
After RING_OUT e-foldings (< 1e-9 of the start) a step's response is its settled value.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RING_OUT = 21.0      # e-foldings after which a step's response has settled (exp(-21) ~ 8e-10)


@dataclass(frozen=True)
class StructuralMode:
    frequency_hz: float                # undamped natural frequency
    damping_ratio: float               # zeta, 0 < zeta < 1
    gain: tuple[float, float, float]   # per body axis: at a rate step the mode's rate jumps by -gain d_omega

    @property
    def ring_out_s(self) -> float:
        return RING_OUT / (self.damping_ratio * 2.0 * math.pi * self.frequency_hz)

    def _shapes(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """S / gain, S' / gain, S'' / gain at tau > 0 (S per unit acceleration step)."""
        w = 2.0 * math.pi * self.frequency_hz
        decay, wd = self.damping_ratio * w, w * math.sqrt(1.0 - self.damping_ratio ** 2)
        envelope, c, s = np.exp(-decay * tau), np.cos(wd * tau), np.sin(wd * tau)
        return (-(1.0 - envelope * (c + decay / wd * s)) / w ** 2, -envelope * s / wd,
                -envelope * (c - decay / wd * s))

    def response(self, t: np.ndarray, times: np.ndarray, steps: np.ndarray, of_rate: bool,
                 derivative: bool = False) -> np.ndarray:
        """(n, 3): eta (or eta') at instants t from steps (k, 3) at `times` (sorted): rate steps
        (of_rate) or acceleration steps."""
        t = np.atleast_1d(np.asarray(t, float))
        out = np.zeros((len(t), 3))
        gain, ring = np.asarray(self.gain, float), self.ring_out_s
        lo, hi = np.searchsorted(times, [t.min() - ring, t.max()])
        for t_k, step in zip(times[lo:hi].tolist(), steps[lo:hi]):
            tau = t - t_k
            live = (tau > 0.0) & (tau < ring)
            if live.any():
                s, ds, dds = self._shapes(tau[live])
                shape = (dds if derivative else ds) if of_rate else (ds if derivative else s)
                out[live] += shape[:, None] * (gain * step)
        if not of_rate and not derivative:            # settled acceleration steps keep S(inf)
            settled = np.searchsorted(times, t - ring, side="right")
            total = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])[settled]
            out -= total * gain / (2.0 * math.pi * self.frequency_hz) ** 2
        return out
