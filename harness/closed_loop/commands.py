"""The profile's ground-command timeline as GROUND_CMD messages, each sent in the first control
cycle that ends at or after its MET. The timeline is read by harness.scoring.commands (the
scoring's view of the same commands); here it only becomes messages."""
from __future__ import annotations

from harness.profile import Profile
from harness.scoring.commands import CommandTimeline
from icd.messages import CMD_BIAS_ESTIMATION, CMD_MODE, CMD_TCM, MODE_EA, MODE_INERTIAL, GroundCommand

MODES = {"ea": MODE_EA, "inertial": MODE_INERTIAL}


class GroundCommandQueue:
    """The GROUND_CMD messages still to send, in the order they fall due."""

    def __init__(self, commands: list[tuple[float, GroundCommand]]) -> None:
        self.pending = sorted(commands, key=lambda c: c[0])

    def due(self, met: float) -> list[tuple[float, GroundCommand]]:
        """The commands due by met, removed from the queue."""
        n = 0
        while n < len(self.pending) and self.pending[n][0] <= met + 1e-9:
            n += 1
        out, self.pending = self.pending[:n], self.pending[n:]
        return out


def command_queue(profile: Profile) -> GroundCommandQueue:
    """The profile's timeline as GROUND_CMD messages, numbered in the order they fall due; a
    non-EA [closed_loop] initial_mode is a mode command at the start MET, ahead of the rest."""
    timeline = CommandTimeline(profile.run.start_met, profile.closed_loop, profile.commands)
    out = []
    if timeline.initial_mode != "ea":
        out.append((timeline.start, (CMD_MODE, (float(MODES[timeline.initial_mode]), 0.0, 0.0))))
    for met, c in timeline.commands:
        if c.bias_estimation is not None:
            out.append((met, (CMD_BIAS_ESTIMATION, (float(c.bias_estimation), 0.0, 0.0))))
        elif c.mode is not None:
            out.append((met, (CMD_MODE, (float(MODES[c.mode]), 0.0, 0.0))))
        else:
            out.append((met, (CMD_TCM, (float(c.tcm_dv_m_s), float(c.tcm_max_burn_s), 0.0))))
    return GroundCommandQueue([(met, GroundCommand(seq, op, met, args)) for seq, (met, (op, args)) in enumerate(out)])
