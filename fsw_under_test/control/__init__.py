"""The 50 Hz control task of every bench build (AAS 06-086: "the 50-Hz control task contains
independent processing of the high-rate IMU data"): its own IMU processing of the two messages of
each cycle (rates50, the only part that differs between builds), the attitude controller (law),
the TCM guidance (guidance) and the task that ties them to the ground commands (task)."""
from fsw_under_test.control.task import ControlTask

__all__ = ["ControlTask"]
