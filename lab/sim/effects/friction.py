"""Friction of piston seals, cables and joints (MODEL.md §7.1), seen at the joints."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.model.friction import stribeck_friction
from lab.params import RobotParams
from lab.sim import kernel
from lab.sim.effects.base import CompiledEffect, check_joints, joint_mask, per_joint

__all__ = ["Friction", "stribeck_friction"]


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
    kind = kernel.FRICTION
    hooks = ("torques",)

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
