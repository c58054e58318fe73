"""The profile's ground-command timeline as GROUND_CMD messages, each sent in the first control
cycle that ends at or after its MET."""
from __future__ import annotations

from harness.profile import Profile
from icd.messages import CMD_BIAS_ESTIMATION, CMD_MODE, CMD_TCM, MODE_EA, MODE_INERTIAL, GroundCommand

MODES = {"ea": MODE_EA, "inertial": MODE_INERTIAL}


class CommandTimeline:
    def __init__(self, commands: list[tuple[float, GroundCommand]]) -> None:
        self.pending = sorted(commands, key=lambda c: c[0])

    def due(self, met: float) -> list[tuple[float, GroundCommand]]:
        """The commands due by met, removed from the timeline."""
        n = 0
        while n < len(self.pending) and self.pending[n][0] <= met + 1e-9:
            n += 1
        out, self.pending = self.pending[:n], self.pending[n:]
        return out


def command_timeline(profile: Profile) -> CommandTimeline:
    start = float(profile.run.start_met)
    out = []
    if profile.closed_loop is not None and profile.closed_loop.initial_mode != "ea":
        out.append((start, (CMD_MODE, (float(MODES[profile.closed_loop.initial_mode]), 0.0, 0.0))))
    for c in profile.commands:
        if c.bias_estimation is not None:
            out.append((start + c.at_s, (CMD_BIAS_ESTIMATION, (float(c.bias_estimation), 0.0, 0.0))))
        elif c.mode is not None:
            out.append((start + c.at_s, (CMD_MODE, (float(MODES[c.mode]), 0.0, 0.0))))
        else:
            out.append((start + c.at_s, (CMD_TCM, (float(c.tcm_dv_m_s), float(c.tcm_max_burn_s), 0.0))))
    out.sort(key=lambda c: c[0])
    return CommandTimeline([(met, GroundCommand(seq, op, met, args)) for seq, (met, (op, args)) in enumerate(out)])
