"""What happens between the commanded current and the current the flow surfaces act on:
spool dynamics (MODEL.md §4.5, §7.2), a transport delay (§7.9) and flow saturation (§7.3)."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from lab.params import N_JOINTS, RobotParams
from lab.sim import kernel
from lab.sim.effects.base import CompiledEffect, Effect, Signals, check_joints, joint_mask, per_joint


@dataclass(frozen=True)
class ValveDynamics(CompiledEffect):
    """Second-order spool lag, MODEL.md §4.5: i_v'' + 2 zeta w i_v' + w^2 i_v = w^2 i_cmd.

    The spool position is clipped to +-``i_max`` before it reaches the flow surfaces.
    States per joint: (i_v [mA], di_v/dt [mA/s]). Joints not in ``joints`` follow the
    command instantly.
    """

    natural_hz: float = 40.0
    damping: float = 0.707
    i_max_ma: float = 10.0
    joints: tuple[int, ...] = (1, 2, 3)

    name = "valve_dynamics"
    n_states = 2 * N_JOINTS
    order = 20
    kind = kernel.VALVE_DYNAMICS
    hooks = ("current",)

    def __post_init__(self) -> None:
        if not (self.natural_hz > 0 and self.damping > 0 and self.i_max_ma > 0):
            raise ValueError(f"valve_dynamics: natural_hz, damping and i_max_ma must be positive, got {self}")
        object.__setattr__(self, "joints", check_joints(self.joints, "valve_dynamics"))
        w = 2.0 * math.pi * self.natural_hz
        object.__setattr__(self, "_coef", (w * w, 2.0 * self.damping * w))

    def initial_states(self, params: RobotParams, x_base: list[float]) -> list[float]:
        return [0.0] * self.n_states

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        return 2.0 * math.pi * self.natural_hz

    def pack(self) -> np.ndarray:
        return np.array([*self._coef, self.i_max_ma, *joint_mask(self.joints)])


@dataclass(frozen=True)
class FlowSaturation(CompiledEffect):
    """The flow stops growing beyond ``i_sat_ma`` [mA] (below the driver's 10 mA)."""

    joints: tuple[int, ...] = (1, 2, 3)
    i_sat_ma: float | tuple[float, ...] = 6.0

    name = "flow_saturation"
    order = 30
    kind = kernel.FLOW_SATURATION
    hooks = ("current",)

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", check_joints(self.joints, "flow_saturation"))
        object.__setattr__(self, "i_sat_ma", per_joint(self.i_sat_ma, "flow_saturation i_sat_ma"))
        if min(self.i_sat_ma) <= 0:  # type: ignore[arg-type]
            raise ValueError(f"flow_saturation: i_sat_ma must be positive, got {self.i_sat_ma!r}")

    def pack(self) -> np.ndarray:
        return np.array([*joint_mask(self.joints), *self.i_sat_ma])  # type: ignore[misc]


@dataclass
class Delay(Effect):
    """A transport delay ``delay_s`` [s] between the commanded current and the valve.

    The command is piecewise constant (held per tick), so its history is kept as the times at
    which it changed; the valve sees the command of ``t - delay_s`` (zero before the start).
    The history is the effect's only memory: a plant with a delay must be integrated forward
    in time, as the simulator does; :meth:`reset` clears it for a new run.
    """

    joints: tuple[int, ...] = (1, 2, 3)
    delay_s: float = 0.003
    _times: list[float] = field(default_factory=list, repr=False)
    _values: list[list[float]] = field(default_factory=list, repr=False)

    name = "delay"
    order = 10

    def __post_init__(self) -> None:
        self.joints = check_joints(self.joints, "delay")
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 1.0):
            raise ValueError(f"delay: delay_s must be in 0..1 s, got {self.delay_s!r}")

    def reset(self) -> None:
        self._times.clear()
        self._values.clear()

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        """A step of 0.5 ms at most, so the delayed command's switch is not smeared over a whole tick."""
        return 0.6 / 5e-4 if self.delay_s > 0 else 0.0

    def initial_states(self, params: RobotParams, x_base: list[float]) -> list[float]:
        self.reset()
        return []

    def current(self, sig: Signals, e: list[float], de: list[float]) -> None:
        t, cmd = sig.t, sig.i_cmd
        times, values = self._times, self._values
        if not values or (cmd != values[-1] and t > times[-1]):
            times.append(t)
            values.append(list(cmd))
            if len(times) > 4096:  # keep what a delay up to a few seconds needs
                cut = bisect.bisect_right(times, t - self.delay_s - 0.5) - 1
                if cut > 0:
                    del times[:cut], values[:cut]
        k = bisect.bisect_right(times, t - self.delay_s + 1e-12) - 1
        past = values[k] if k >= 0 else [0.0] * N_JOINTS
        iv = sig.i_valve
        for jn in self.joints:
            iv[jn - 1] = past[jn - 1]
