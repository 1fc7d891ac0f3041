"""What a controller sees of the arm at one tick (the sensors of ROBOT_SPEC.md, in SI)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class Measurement:
    """One tick's measured signals (SI; what a controller on the real arm has)."""

    t: float  #: [s]
    q: list[float]  #: encoder angles [rad]
    pa: list[float]  #: chamber A pressures, absolute [Pa]
    pb: list[float]  #: chamber B pressures, absolute [Pa]
    ps: float  #: supply pressure, absolute [Pa]
    f_tip: list[float]  #: F/T sensor, force on the environment [N]
