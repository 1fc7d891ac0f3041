"""Friction of piston seals, cables and joints (MODEL.md §7.1), seen at the joints."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.jit import kernel
from lab.model.friction import stribeck_friction
from lab.params import RobotParams
from lab.sim.effects.base import CompiledEffect, check_joints, joint_mask, per_joint, register
from lab.sim.signals import S_QD, S_TAIR, S_TEXT, TORQUES

__all__ = ["Friction", "stribeck_friction"]


@kernel
def friction_hook(hook, x, off, EP, po, P, S, dx):
    """Parameters: joints, coulomb, static, stribeck, viscous (3 each), smoothing, load(3)."""
    if hook != TORQUES:
        return
    for j in range(3):
        if EP[po + j]:
            S[S_TEXT + j] -= stribeck_friction(
                S[S_QD + j], EP[po + 3 + j], EP[po + 6 + j], EP[po + 9 + j], EP[po + 12 + j], EP[po + 15],
                EP[po + 16 + j], S[S_TAIR + j],
            )  # fmt: skip


def _draw_coulomb(coulomb_nm: float, joint: int) -> str:
    """Seal friction with MODEL.md §7.1's breakaway about 1.7 x Coulomb."""
    return f"friction:joints={joint},coulomb_nm={coulomb_nm:.3f},static_nm={1.7 * coulomb_nm:.3f}"


@register
@dataclass(frozen=True)
class Friction(CompiledEffect):
    """Stribeck + Coulomb + viscous joint friction, MODEL.md §7.1, written at the joint:

    tau_f = [tau_C + mu_L |tau_air| + (tau_S - tau_C) exp(-(qd/qd_s)^2)] tanh(qd/qd_eps) + b qd,

    subtracted from the joint torque as in (27). Per-joint tuples (or one value for all);
    ``joints`` lists the joints (1..3) it acts on.
    """

    joints: tuple[int, ...] = (1, 2, 3)
    coulomb_nm: float | tuple[float, ...] = 1.6
    static_nm: float | tuple[float, ...] = 2.7
    stribeck_rad_s: float | tuple[float, ...] = 0.22
    viscous_nm_s: float | tuple[float, ...] = 0.2
    smoothing_rad_s: float = 0.03
    load_coeff: float | tuple[float, ...] = 0.0  #: mu_L of the load-dependent part, on |r A (P_a - P_b)|

    name = "friction"
    description = "Coulomb / viscous / Stribeck friction of piston seals, cables and joints"
    smallest = "friction:coulomb_nm=1.3+1.3+0.6,static_nm=1.3+1.3+0.6,viscous_nm_s=0"
    hooks = ("torques",)
    compiled_hook = staticmethod(friction_hook)

    @staticmethod
    def draw(rng, joint: int) -> str:
        return _draw_coulomb(rng.uniform(1.3, 1.9) if joint < 3 else rng.uniform(0.6, 0.85), joint)

    def __post_init__(self) -> None:
        for f in ("coulomb_nm", "static_nm", "stribeck_rad_s", "viscous_nm_s", "load_coeff"):
            object.__setattr__(self, f, per_joint(getattr(self, f), f"friction {f}"))
        object.__setattr__(self, "joints", check_joints(self.joints, "friction"))
        if self.smoothing_rad_s <= 0 or min(self.stribeck_rad_s) <= 0:  # type: ignore[arg-type]
            raise ValueError("friction: smoothing_rad_s and stribeck_rad_s must be positive")

    @classmethod
    def from_piston(
        cls,
        params: RobotParams,
        joints: tuple[int, ...] = (1, 2, 3),
        coulomb_n: float = 50.0,
        static_n: float = 85.0,
        stribeck_m_s: float = 7e-3,
        viscous_n_s_m: float = 200.0,
        smoothing_m_s: float = 1e-3,
        load_coeff: float = 0.0,
    ) -> Friction:
        """MODEL.md §7.1's piston-seal law F(v), v = r qd, seen at each joint: tau = r F.

        Defaults are the middle of §7.1's ranges (F_C 40-60 N, F_S 70-100 N, v_s 5-10 mm/s,
        b_v 100-300 N s/m, tanh smoothing 1 mm/s as §8.2).
        """
        r = [c.pulley_radius_m for c in params.cylinders]
        return cls(
            joints=joints,
            coulomb_nm=tuple(x * coulomb_n for x in r),
            static_nm=tuple(x * static_n for x in r),
            stribeck_rad_s=tuple(stribeck_m_s / x for x in r),
            viscous_nm_s=tuple(x * x * viscous_n_s_m for x in r),
            smoothing_rad_s=smoothing_m_s / max(r),
            load_coeff=load_coeff,
        )

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        slope = max(self.static_nm) / self.smoothing_rad_s + max(self.viscous_nm_s)  # type: ignore[arg-type]
        return slope / min_inertia_kgm2

    def joint_torque_nm(self, j: int, qd: float, tau_air_nm: float = 0.0) -> float:
        """Friction torque of joint index ``j`` (0-based) at velocity ``qd`` [N m], opposing motion."""
        return stribeck_friction(
            float(qd),
            self.coulomb_nm[j],  # type: ignore[index]
            self.static_nm[j],  # type: ignore[index]
            self.stribeck_rad_s[j],  # type: ignore[index]
            self.viscous_nm_s[j],  # type: ignore[index]
            self.smoothing_rad_s,
            self.load_coeff[j],  # type: ignore[index]
            float(tau_air_nm),
        )

    def pack(self) -> np.ndarray:
        return np.array(
            [*joint_mask(self.joints), *self.coulomb_nm, *self.static_nm, *self.stribeck_rad_s, *self.viscous_nm_s]  # type: ignore[misc]
            + [self.smoothing_rad_s, *self.load_coeff]  # type: ignore[misc]
        )
