"""The closed loop: the dynamics as the truth every device reads, stepped one 50 Hz control cycle
at a time with the FSW's commands of the cycle before (docs/ARCHITECTURE.md, "Closed loop")."""
from harness.closed_loop.scenario import ClosedLoopScenario, CycleDownlink

__all__ = ["ClosedLoopScenario", "CycleDownlink"]
