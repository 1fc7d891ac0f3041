"""Current / flow saturation (MODEL.md §7.3): the valve's flow stops growing beyond some current."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.jit import kernel
from lab.sim.effects.base import CompiledEffect, Diagnosis, check_joints, joint_mask, per_joint, register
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


# --- the diagnosis's candidate: the command clipped, the limit searched per joint
SATURATION_GRID_MA = (1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5, 8.5, 9.5)
SMALLEST_MA = 7.0  #: the weakest plausible saturation (the draws' top)


def saturated(i_ma: np.ndarray, i_sat_ma) -> np.ndarray:
    """(n, 3) the command clipped at +-``i_sat_ma`` per joint: the flow stops growing there."""
    top = np.broadcast_to(np.asarray(i_sat_ma, dtype=float), (i_ma.shape[1],))
    return np.clip(i_ma, -top, top)


def _fit(tools, bundle):
    peak = np.max([np.max(np.abs(c.i), axis=0) for c in bundle.chambers], axis=0)
    # a limit the current never reached is no effect
    return tools.searched(bundle, "flow_saturation", "i_sat_ma", SATURATION_GRID_MA, log=False, keep=lambda th: th < peak)


def _unseen(ex: dict, joints) -> str:
    held = max(ex["held_out_peak_current_ma"][j] for j in (joints or range(3)))
    where = "those joints" if joints else "any joint"
    if held < SMALLEST_MA:
        return f"|i| never above {held:.2f} mA on the held-out data of {where} (peaks {ex['peaks_text']} mA over whole runs)"
    return f"|i| beyond {SMALLEST_MA:g} mA on the held-out data of {where} only where little air flows (peak {held:.2f} mA)"


DIAGNOSIS = Diagnosis(
    level="chamber",
    stage="current",
    fit=_fit,
    apply=lambda i, params, c: saturated(i, np.where(np.isnan(params["i_sat_ma"]), np.inf, params["i_sat_ma"])),
    known=lambda eff, spec: {j - 1: {"i_sat_ma": eff.i_sat_ma[j - 1]} for j in eff.joints},
    unseen=_unseen,
    combine={"i_sat_ma": "min"},
    regressor=lambda c, cols: np.abs(np.hstack([c.i, c.i])[:, cols]),
    regressor_label="|i| [mA]",
)


@register
@dataclass(frozen=True)
class FlowSaturation(CompiledEffect):
    """The flow stops growing beyond ``i_sat_ma`` [mA] (below the driver's 10 mA)."""

    joints: tuple[int, ...] = (1, 2, 3)
    i_sat_ma: float | tuple[float, ...] = 6.0

    name = "flow_saturation"
    description = "the valve's flow stops growing beyond some current magnitude below the driver's range"
    smallest = f"flow_saturation:i_sat_ma={SMALLEST_MA:g}"
    order = 30
    hooks = ("current",)
    compiled_hook = staticmethod(saturation_hook)
    diagnosis = DIAGNOSIS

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
