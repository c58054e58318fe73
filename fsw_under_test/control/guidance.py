"""TCM guidance: burn until the accelerometer dV along the thrust axis reaches the target.

Each cycle adds the control task's own dV (rates50: Build 4.7 loses the dV of its rejected
samples, so it measures short and burns long). The cut-off is predicted: the next cycle's on-time
is what the remaining dV needs at the acceleration measured over the last half second, less the
valve's closing delay.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from fsw_under_test.control import params as sc

CYCLE_S = 0.02
ACCEL_CYCLES = 25         # the acceleration is the mean of the last 0.5 s of measured dV (the nominal before)


@dataclass
class Burn:
    target_m_s: float
    max_burn_s: float
    nominal_accel: float
    valve_close_s: float
    dv: float = 0.0
    elapsed_s: float = 0.0
    cutoff_met: float = math.nan
    recent: deque = field(default_factory=lambda: deque(maxlen=ACCEL_CYCLES))

    @property
    def cut_off(self) -> bool:
        return not math.isnan(self.cutoff_met)

    def cycle(self, met: float, dv_body: tuple[float, float, float]) -> float:
        """Account the cycle's dV (ending at met) and return the next cycle's on-time per thruster."""
        if self.cut_off:
            return 0.0
        if self.elapsed_s > 0.0:                  # the first cycle only commands the valves open
            step = sum(a * b for a, b in zip(dv_body, sc.THRUST_AXIS))
            self.dv += step
            if self.elapsed_s > 2 * CYCLE_S:      # from the first cycle with the valves open all through
                self.recent.append(step)
        self.elapsed_s += CYCLE_S
        full = len(self.recent) == ACCEL_CYCLES and sum(self.recent) > 0
        accel = sum(self.recent) / (ACCEL_CYCLES * CYCLE_S) if full else self.nominal_accel
        on_time = (self.target_m_s - self.dv) / accel - self.valve_close_s
        if on_time >= CYCLE_S and self.elapsed_s < self.max_burn_s:
            return CYCLE_S                        # a full cycle keeps the valves open
        self.cutoff_met = met
        return min(max(on_time, 0.0), CYCLE_S)
