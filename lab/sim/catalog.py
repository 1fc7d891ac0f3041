"""Every experiment ``python -m lab simulate`` knows: its settings dataclass and its runner.

A runner takes (settings, plant settings, seed) and returns the result and the sidecar.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from functools import partial

from lab.sim import experiments as ex
from lab.sim import motion_experiments as mx


@dataclass(frozen=True)
class Experiment:
    settings: type
    run: Callable


EXPERIMENTS: dict[str, Experiment] = {
    "valve_fill": Experiment(ex.ValveTestSettings, partial(ex.run_valve_test, "valve_fill")),
    "valve_exhaust": Experiment(ex.ValveTestSettings, partial(ex.run_valve_test, "valve_exhaust")),
    "torque_sine": Experiment(ex.TorqueSineSettings, ex.run_torque_sine),
    "trajectory": Experiment(mx.TrajectorySettings, mx.run_trajectory),
    "hybrid_force": Experiment(mx.HybridSettings, mx.run_hybrid_force),
}


def settings_fields(cls) -> dict[str, type]:
    """Field name -> type name of a settings dataclass (for the command line's --set)."""
    return {f.name: f.type for f in fields(cls)}
