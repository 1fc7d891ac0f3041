"""Current / flow saturation (MODEL.md §7.3): the valve's flow stops growing beyond some current."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.jit import kernel
from lab.sim.effects.base import CompiledEffect, check_joints, joint_mask, per_joint, register
from lab.sim.signals import CURRENT, S_IV


@kernel
def saturation_hook(hook, x, off, EP, po, P, S, dx):
    """Parameters: joints(3), i_sat(3): the current left by the earlier effects clipped at +-i_sat."""
    if hook != CURRENT:
        return
    for j in range(3):
        if EP[po + j]:
            top, iv = EP[po + 3 + j], S[S_IV + j]
            S[S_IV + j] = top if iv > top else (-top if iv < -top else iv)


@register
@dataclass(frozen=True)
class FlowSaturation(CompiledEffect):
    """The flow stops growing beyond ``i_sat_ma`` [mA] (below the driver's 10 mA)."""

    joints: tuple[int, ...] = (1, 2, 3)
    i_sat_ma: float | tuple[float, ...] = 6.0

    name = "flow_saturation"
    description = "the valve's flow stops growing beyond some current magnitude below the driver's range"
    smallest = "flow_saturation:i_sat_ma=7"
    order = 30
    hooks = ("current",)
    compiled_hook = staticmethod(saturation_hook)

    @staticmethod
    def draw(rng, joint: int) -> str:
        return f"flow_saturation:joints={joint},i_sat_ma={rng.uniform(4.0, 7.0):.2f}"

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", check_joints(self.joints, "flow_saturation"))
        object.__setattr__(self, "i_sat_ma", per_joint(self.i_sat_ma, "flow_saturation i_sat_ma"))
        if min(self.i_sat_ma) <= 0:  # type: ignore[arg-type]
            raise ValueError(f"flow_saturation: i_sat_ma must be positive, got {self.i_sat_ma!r}")

    def pack(self) -> np.ndarray:
        return np.array([*joint_mask(self.joints), *self.i_sat_ma])  # type: ignore[misc]
