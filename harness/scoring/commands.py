"""The profile's ground-command timeline as closed-loop scoring and the control figures read it.
It is read here only: the harness's sender of GROUND_CMD messages
(harness.closed_loop.commands.GroundCommandQueue) is built from the same CommandTimeline.

EA windows: the spacecraft is taken to be in EA (spinning at ea_spin_deg_s about +Y, Sun on -Y)
from the start if [closed_loop] initial_mode is "ea", and again EA_SETTLE_S after each mode "ea"
command; a mode "inertial" or a TCM command ends the window (a cycle ending at the command's MET
is still EA: a command acts from the cycle it is due in). The first bias_estimation = false
command splits the trend window ([t0, it)) from the recovery window ([it + RECOVERY_S, end)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from harness.profile import EA_SPIN_DEG_S, ClosedLoopSection, Command

EA_SETTLE_S = 600.0      # back in EA: the spin and the Sun re-acquired (a transient, not the Fig 3 dip)
RECOVERY_S = 600.0       # after bias estimation off: the rate recovered (Fig 3's return to the command)
BURN_MARGIN_S = 60.0     # valve activity later than max burn + this is not the burn's


@dataclass(frozen=True)
class Burn:
    met: float             # MET the TCM command is due
    target_m_s: float
    until: float           # valves open after this belong to no burn of this command


def _label(c: Command) -> str:
    if c.bias_estimation is not None:
        return f"bias estimation {'on' if c.bias_estimation else 'off'}"
    if c.mode is not None:
        return f"mode {c.mode}"
    return f"TCM {c.tcm_dv_m_s:g} m/s"


class CommandTimeline:
    def __init__(self, start_met: float, closed_loop: ClosedLoopSection | None = None,
                 commands: Sequence[Command] = ()) -> None:
        self.start = float(start_met)
        self.ea_spin_deg_s = closed_loop.ea_spin_deg_s if closed_loop is not None else EA_SPIN_DEG_S
        self.initial_mode = closed_loop.initial_mode if closed_loop is not None else "ea"
        # (MET due, command) in the order they fall due (a stable sort: ties keep the profile's order)
        self.commands: list[tuple[float, Command]] = [(self.start + c.at_s, c)
                                                      for c in sorted(commands, key=lambda c: c.at_s)]
        self.marks = [(t, _label(c)) for t, c in self.commands]
        self.ea: list[tuple[float, float]] = []
        since = self.start if self.initial_mode == "ea" else None
        for t, c in self.commands:
            if c.mode == "ea" and since is None:
                since = t + EA_SETTLE_S
            elif (c.mode == "inertial" or c.tcm_dv_m_s is not None) and since is not None:
                if t > since:
                    self.ea.append((since, t))
                since = None
        if since is not None:
            self.ea.append((since, math.inf))
        off = [t for t, c in self.commands if c.bias_estimation is False]
        self.bias_off_met: float | None = off[0] if off else None
        tcm = [(t, c) for t, c in self.commands if c.tcm_dv_m_s is not None]
        self.burns = [Burn(t, float(c.tcm_dv_m_s),
                           min(t + c.tcm_max_burn_s + BURN_MARGIN_S, tcm[k + 1][0] if k + 1 < len(tcm) else math.inf))
                      for k, (t, c) in enumerate(tcm)]

    def in_ea(self, met: np.ndarray) -> np.ndarray:
        out = np.zeros(len(met), bool)
        for a, b in self.ea:
            out |= (met >= a) & (met <= b)
        return out

    def trend_until(self) -> float:
        return self.bias_off_met if self.bias_off_met is not None else math.inf

    def recovery_from(self) -> float | None:
        return None if self.bias_off_met is None else self.bias_off_met + RECOVERY_S

    def first_burn(self, t0: float) -> Burn | None:
        """The burn scored: the first TCM command due after the warm-up."""
        return next((b for b in self.burns if b.met >= t0), None)

    @property
    def has_burn_command(self) -> bool:
        return bool(self.burns)
