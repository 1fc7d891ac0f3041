"""Supply-pressure droop (MODEL.md §7.4): a supply volume fed through a regulator.

dP_s/dt = R T_s / V_s (mdot_reg - sum of the fill flows), with
mdot_reg = clip(G_reg (P_set - P_s), 0, mdot_max). State: P_s [Pa].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.params import RobotParams
from lab.sim import kernel
from lab.sim.effects.base import CompiledEffect


@dataclass(frozen=True)
class SupplyPressureDrop(CompiledEffect):
    volume_m3: float = 1.0e-3  #: supply volume between regulator and valves V_s
    conductance_kg_s_pa: float = 3.0e-7  #: regulator gain G_reg
    max_flow_kg_s: float = 0.02  #: regulator's largest flow
    p_set_pa: float | None = None  #: regulator setting; None: the plant's supply

    name = "supply_pressure_drop"
    n_states = 1
    order = 0
    kind = kernel.SUPPLY_DROP
    hooks = ("supply", "flows")

    def __post_init__(self) -> None:
        if not (self.volume_m3 > 0 and self.conductance_kg_s_pa > 0 and self.max_flow_kg_s > 0):
            raise ValueError(f"supply_pressure_drop: volume, conductance and max flow must be positive, got {self}")

    def initial_states(self, params: RobotParams, x_base: list[float]) -> list[float]:
        return [self.p_set_pa or params.air.p_supply_pa]

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        air = params.air
        return air.r_gas_j_per_kg_k * air.t_supply_k / self.volume_m3 * self.conductance_kg_s_pa

    def pack(self) -> np.ndarray:
        p_set = self.p_set_pa or self._params.air.p_supply_pa
        return np.array([self.volume_m3, self.conductance_kg_s_pa, self.max_flow_kg_s, p_set])
