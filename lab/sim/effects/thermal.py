"""Heat transfer between the chamber air and the walls (MODEL.md §2.2(b), §7.5).

The paper takes dQ/dt = 0. Here each chamber also carries its air mass m, so that its
temperature T = P V / (m R) is known; the exhaust then carries the chamber's own enthalpy
(cp T mdot instead of cp T_s mdot) and the walls exchange dQ/dt = h_c A_w (T_w - T), with the
wetted area A_w = 2A + pi D V / A. Both enter the pressure equation exactly as u does in (1).
States per joint: (m_a, m_b) [kg].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.params import N_JOINTS, RobotParams
from lab.sim import kernel
from lab.sim.effects.base import CompiledEffect, check_joints, joint_mask, per_joint


@dataclass(frozen=True)
class HeatTransfer(CompiledEffect):
    joints: tuple[int, ...] = (1, 2, 3)
    film_w_m2_k: float | tuple[float, ...] = 30.0  #: h_c, MODEL.md §2.2(b): 10-50 W/(m^2 K)
    wall_temperature_k: float | None = None  #: T_w; None: the supply temperature

    name = "heat_transfer"
    n_states = 2 * N_JOINTS
    order = 90  # last among the flows: it turns the total flow into mass flows
    kind = kernel.HEAT_TRANSFER
    hooks = ("flows",)

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", check_joints(self.joints, "heat_transfer"))
        object.__setattr__(self, "film_w_m2_k", per_joint(self.film_w_m2_k, "heat_transfer film_w_m2_k"))

    def initial_states(self, params: RobotParams, x_base: list[float]) -> list[float]:
        """Air masses at the supply temperature: m = P V / (R T_s)."""
        from lab.model.chamber import volumes_m3

        rt = params.air.r_gas_j_per_kg_k * params.air.t_supply_k
        out = []
        for j in range(N_JOINTS):
            va, vb = volumes_m3(params.cylinders[j], x_base[j])
            out += [x_base[6 + j] * va / rt, x_base[9 + j] * vb / rt]
        return out

    def temperature_k(self, p_pa: float, v_m3: float, m_kg: float) -> float:
        return p_pa * v_m3 / (m_kg * self._params.air.r_gas_j_per_kg_k)

    def pack(self) -> np.ndarray:
        return np.array([*joint_mask(self.joints), *self.film_w_m2_k, self.wall_temperature_k or self._params.air.t_supply_k])  # type: ignore[misc]
