"""Wheel tachometers as their electronics report them: pulse counters and the speed they imply.

The wheel's angle relative to its housing (truth) crosses a pulse every 2 pi / N rad (N pulses
per revolution, direction sensed as with a quadrature pick-up). A reading gives the wrapping
16-bit count floor(phi N / 2 pi) mod 65536 and the speed from the pulses counted since the last
reading: dcount * 2 pi / (N dt). So the speed is the interval's mean speed quantised to
2 pi / (N dt) (0.15 rad/s = 1.5 rpm for N = 2048 read at 50 Hz), and the quantisation error does
not accumulate: the counts over many readings give the mean speed to one pulse.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

COUNTER_MODULUS = 65536


@dataclass(slots=True)
class TachReading:
    met: float
    count: tuple[int, ...]        # wrapping pulse counters
    speed_rad_s: tuple[float, ...]


class Tachometers:
    def __init__(self, pulses_per_rev: Sequence[int], met: float, phi: Sequence[float]) -> None:
        self.per_rad = tuple(n / (2.0 * math.pi) for n in pulses_per_rev)
        self.last = (met, self._pulses(phi))

    def _pulses(self, phi: Sequence[float]) -> tuple[int, ...]:
        return tuple(math.floor(a * k) for a, k in zip(phi, self.per_rad))

    def read(self, met: float, phi: Sequence[float]) -> TachReading:
        """The reading at met, the wheels at angles phi (relative to the body, rad)."""
        pulses = self._pulses(phi)
        t_last, last = self.last
        dt = met - t_last
        speed = tuple((p - q) / (k * dt) if dt > 0 else 0.0 for p, q, k in zip(pulses, last, self.per_rad))
        self.last = (met, pulses)
        return TachReading(met, tuple(p % COUNTER_MODULUS for p in pulses), speed)
