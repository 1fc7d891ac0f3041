"""Servovalve spool dynamics (MODEL.md §4.5, §7.2): the flow follows the current through a low-pass."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lab.jit import kernel
from lab.params import N_JOINTS, RobotParams
from lab.sim.effects.base import CompiledEffect, check_joints, joint_mask, register
from lab.sim.signals import CURRENT, S_IV


@kernel
def spool_hook(hook, x, off, EP, po, P, S, dx):
    """Parameters: w^2, 2 zeta w, i_max, joints(3); states (i_v, di_v/dt) per joint. The spool
    follows the current the earlier current-stage effects left (a delay before it delays it)."""
    if hook != CURRENT:
        return
    w2, two_zw, top = EP[po], EP[po + 1], EP[po + 2]
    for j in range(3):
        if EP[po + 3 + j]:
            iv = x[off + 2 * j]
            div = x[off + 2 * j + 1]
            dx[off + 2 * j] = div
            dx[off + 2 * j + 1] = w2 * (S[S_IV + j] - iv) - two_zw * div
            S[S_IV + j] = top if iv > top else (-top if iv < -top else iv)


@register
@dataclass(frozen=True)
class ValveDynamics(CompiledEffect):
    """Second-order spool lag, MODEL.md §4.5: i_v'' + 2 zeta w i_v' + w^2 i_v = w^2 i_in, with
    i_in the current the earlier current-stage effects leave (the held command, or a delayed
    one; a second spool lag follows the first).

    The spool position is clipped to +-``i_max`` before it reaches the flow surfaces.
    States per joint: (i_v [mA], di_v/dt [mA/s]). Joints not in ``joints`` follow the
    command instantly.
    """

    natural_hz: float = 40.0
    damping: float = 0.707
    i_max_ma: float = 10.0
    joints: tuple[int, ...] = (1, 2, 3)

    name = "valve_dynamics"
    description = "servovalve spool lag: flow follows the current through a low-pass (-3 dB and 90 degrees at about 40 Hz)"
    smallest = "valve_dynamics:natural_hz=40"
    n_states = 2 * N_JOINTS
    order = 20
    hooks = ("current",)
    compiled_hook = staticmethod(spool_hook)

    @staticmethod
    def draw(rng, joint: int) -> str:
        return f"valve_dynamics:joints={joint},natural_hz={rng.uniform(15.0, 40.0):.1f}"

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
