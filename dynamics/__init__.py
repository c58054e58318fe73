"""Truth models of the spacecraft's physics for the closed loop (docs/DYNAMICS.md).

Rigid body with four reaction wheels (friction, torque and speed limits, tachometers) and valve-
driven thrusters, integrated by fixed-step RK4 once per 50 Hz control cycle. It knows nothing of
any FSW and nothing of the bus: it imports only numpy and scipy. The device emulators read its
truth (dynamics.simulator.Dynamics.sample) as they read devices.motion's today.
"""
from dynamics.history import SampledTruth
from dynamics.messenger import messenger_like
from dynamics.params import BodyParams, DynamicsParams, ThrusterParams, WheelParams
from dynamics.simulator import CycleCommand, CycleTruth, Dynamics, DynamicsState, InitialState
from dynamics.tachometer import TachReading

__all__ = ["BodyParams", "CycleCommand", "CycleTruth", "Dynamics", "DynamicsParams", "DynamicsState",
           "InitialState", "SampledTruth", "TachReading", "ThrusterParams", "WheelParams", "messenger_like"]
