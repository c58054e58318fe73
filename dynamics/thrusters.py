"""Thruster valves: commanded on-times per control cycle -> piecewise-constant force and torque.

A command gives each thruster an on-time within the cycle, from the cycle's start (Basilisk's
OnTimeRequest, thrusterDynamicEffector); a full-cycle on-time keeps the valve commanded open into
the next cycle. Each commanded edge reaches the valve after a pure delay: on_delay_s for opening,
off_delay_s for closing (Basilisk models thrust ramps instead; a delay is what the TCM cut-off
timing sees). A pulse shorter than on_delay - off_delay never opens the valve.
Force on the spacecraft F = thrust * scale * d', d' the direction rotated by the misalignment;
torque about the CoM r x F.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from dynamics.params import ThrusterParams

Segment = tuple[float, float, tuple[float, ...]]   # t0, t1, (torque_B 3, acceleration_B 3)


def thruster_wrench(t: ThrusterParams, mass_kg: float) -> tuple[float, ...]:
    """(torque about the CoM, acceleration of the CoM), body axes, of one open valve."""
    d = Rotation.from_rotvec(t.misalignment_rad).apply(np.array(t.direction, float))
    force = t.thrust_n * t.thrust_scale * d
    return (*np.cross(np.array(t.position_m, float), force).tolist(), *(force / mass_kg).tolist())


@dataclass
class ValveState:
    commanded: list[bool]                    # the command at the end of the last cycle
    open: list[bool]                         # the valves now
    pending: list[list[tuple[float, bool]]] = field(default_factory=list)   # per valve, time order

    def copy(self) -> "ValveState":
        return ValveState(list(self.commanded), list(self.open), [list(p) for p in self.pending])


class Valves:
    def __init__(self, thrusters: Sequence[ThrusterParams], mass_kg: float, cycle_s: float) -> None:
        self.params = tuple(thrusters)
        self.wrench = [thruster_wrench(t, mass_kg) for t in self.params]
        self.cycle_s = cycle_s
        n = len(self.params)
        self.state = ValveState([False] * n, [False] * n, [[] for _ in range(n)])
        self.current = self._wrench()        # of the valves open now

    def busy(self) -> bool:
        """A valve open, commanded open or about to change."""
        st = self.state
        return any(st.open) or any(st.commanded) or any(st.pending)

    def command(self, t0: float, on_time_s: Sequence[float]) -> None:
        """The commands of the cycle starting at t0: schedule the delayed valve transitions."""
        st = self.state
        for i, (p, on) in enumerate(zip(self.params, on_time_s)):
            on = min(max(float(on), 0.0), self.cycle_s)
            edges = []
            if (on > 0.0) != st.commanded[i]:
                edges.append((t0, on > 0.0))
            if 0.0 < on < self.cycle_s:
                edges.append((t0 + on, False))
            for te, opening in edges:
                self._schedule(i, te + (p.on_delay_s if opening else p.off_delay_s), opening)
            st.commanded[i] = on >= self.cycle_s

    def _schedule(self, i: int, t: float, opening: bool) -> None:
        pend = self.state.pending[i]
        if not opening and pend and pend[-1][1] and pend[-1][0] >= t:
            pend.pop()                       # the close overtakes the open: the pulse never opens
            return
        pend.append((t, opening))

    def segments(self, t0: float, t1: float) -> list[Segment]:
        """Constant-wrench pieces covering [t0, t1]; valve transitions at or before t1 are applied."""
        st, out = self.state, []
        events = sorted({t for pend in st.pending for t, _ in pend if t <= t1})
        start = t0
        for te in [*events, t1]:
            if te > start:
                out.append((start, te, self.current))
                start = te
            for i, pend in enumerate(st.pending):
                while pend and pend[0][0] <= te:
                    st.open[i] = pend.pop(0)[1]
            if events:
                self.current = self._wrench()
        return out

    def restore(self, state: ValveState) -> None:
        self.state = state.copy()
        self.current = self._wrench()

    def _wrench(self) -> tuple[float, ...]:
        total = [0.0] * 6
        for is_open, w in zip(self.state.open, self.wrench):
            if is_open:
                total = [a + b for a, b in zip(total, w)]
        return tuple(total)
