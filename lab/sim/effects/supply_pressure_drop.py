"""Supply-pressure droop (MODEL.md §7.4): a supply volume fed through a regulator.

dP_s/dt = R T_s / V_s (mdot_reg - sum of the fill flows), with
mdot_reg = clip(G_reg (P_set - P_s), 0, mdot_max). State: P_s [Pa].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.jit import kernel
from lab.params import RobotParams
from lab.sim.effects.base import CompiledEffect, Diagnosis, register
from lab.sim.signals import FLOWS, S_IV, S_PS, S_UA, S_UB, SUPPLY


@kernel
def supply_hook(hook, x, off, EP, po, P, S, dx):
    """Parameters: volume, conductance, max flow, p_set, cp T_s, R T_s; state P_s."""
    if hook == SUPPLY:
        S[S_PS] = x[off]
    elif hook == FLOWS:
        drawn = 0.0
        for j in range(3):
            if S[S_IV + j] > 0.0 and S[S_UA + j] > 0.0:
                drawn += S[S_UA + j]
            elif S[S_IV + j] < 0.0 and S[S_UB + j] > 0.0:
                drawn += S[S_UB + j]
        reg = min(max(EP[po + 1] * (EP[po + 3] - x[off]), 0.0), EP[po + 2])
        dx[off] = EP[po + 5] / EP[po] * (reg - drawn / EP[po + 4])


# --- the diagnosis's candidate: the measured ``ps`` column in place of the sidecar's constant
# supply (no parameter), or, without the column, a 1 L supply volume fed by a regulator of
# searched conductance (MODEL.md §7.4), integrated along the run
CONDUCTANCE_GRID = (3e-8, 6e-8, 1.2e-7, 2.5e-7, 5e-7, 1e-6, 2e-6, 4e-6)
FIT_VOLUME_M3 = 1.0e-3


def _fit(tools, bundle):
    measured = [c.ps_meas for c in bundle.chambers]
    if all(m is not None for m in measured):
        drops = np.concatenate([c.ps_nom - m for c, m in zip(bundle.chambers, measured)])
        params = {"source": "measured ps", "mean_drop_pa": float(np.mean(drops)), "max_drop_pa": float(np.max(drops))}
        return tools.chamber_candidate(bundle, tools.Term("supply_pressure_drop", {tools.WHOLE_ARM: params}), per_joint=False)
    for n in range(len(bundle.runs)):  # every conductance in one pass per run, into the bundle's cache
        paths = bundle.supply_paths(n, CONDUCTANCE_GRID, FIT_VOLUME_M3)
        for k, g in enumerate(CONDUCTANCE_GRID):
            bundle._supply.setdefault((n, float(g), FIT_VOLUME_M3, 0.02), paths[:, k])

    def term(g: float):
        p = {"source": "fitted supply volume", "volume_m3": FIT_VOLUME_M3, "conductance_kg_s_pa": g}
        return tools.Term("supply_pressure_drop", {tools.WHOLE_ARM: p})

    def cost(g: float) -> float:
        return tools.fit_cost(bundle, bundle.chamber_sse(tools.inputs(bundle, bundle.model.plus(term(g))))).sum()

    costs = np.array([cost(g) for g in CONDUCTANCE_GRID])
    best = term(CONDUCTANCE_GRID[int(np.argmin(costs))])
    curve = {"param": "conductance_kg_s_pa", "grid": list(CONDUCTANCE_GRID), "cost": [costs.tolist()] * 3}
    return tools.chamber_candidate(bundle, best, per_joint=False, curve=curve)


def _known(eff: SupplyPressureDrop, spec: str) -> dict:
    if eff.p_set_pa is not None:
        raise ValueError(f"--known {spec}: a known supply drop regulates to the run's supply_pressure_pa")
    p = {
        "source": "known supply volume",
        "volume_m3": eff.volume_m3,
        "conductance_kg_s_pa": eff.conductance_kg_s_pa,
        "max_flow_kg_s": eff.max_flow_kg_s,
    }
    return {-1: p}


def _drop(c, cols):
    ps = c.ps_meas if c.ps_meas is not None else np.full(c.n, c.ps_nom)
    return np.repeat((c.ps_nom - ps)[:, None], int(cols.sum()), axis=1)


DIAGNOSIS = Diagnosis(
    level="chamber",
    stage="supply",
    fit=_fit,
    apply=lambda bundle, n, p: bundle.supply_path(n, p),
    known=_known,
    unseen=lambda ex, joints: f"the valves draw at most {ex['peak_supply_flow_g_s']:.2g} g/s from the supply",
    regressor=_drop,
    regressor_label="supply drop [Pa]",
)


@register
@dataclass(frozen=True)
class SupplyPressureDrop(CompiledEffect):
    volume_m3: float = 1.0e-3  #: supply volume between regulator and valves V_s
    conductance_kg_s_pa: float = 3.0e-7  #: regulator gain G_reg
    max_flow_kg_s: float = 0.02  #: regulator's largest flow
    p_set_pa: float | None = None  #: regulator setting; None: the plant's supply

    name = "supply_pressure_drop"
    description = "the supply pressure sags below the regulator setting while the valves draw high flow"
    smallest = "supply_pressure_drop:volume_m3=1.5e-3"
    n_states = 1
    order = 0
    hooks = ("supply", "flows")
    compiled_hook = staticmethod(supply_hook)
    diagnosis = DIAGNOSIS

    @staticmethod
    def draw(rng, joint: int) -> str:
        return f"supply_pressure_drop:volume_m3={rng.uniform(0.5e-3, 1.5e-3):.2e}"

    def __post_init__(self) -> None:
        if not (self.volume_m3 > 0 and self.conductance_kg_s_pa > 0 and self.max_flow_kg_s > 0):
            raise ValueError(f"supply_pressure_drop: volume, conductance and max flow must be positive, got {self}")

    def initial_states(self, params: RobotParams, x_base: list[float]) -> list[float]:
        return [self.p_set_pa or params.air.p_supply_pa]

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        air = params.air
        return air.r_gas_j_per_kg_k * air.t_supply_k / self.volume_m3 * self.conductance_kg_s_pa

    def pack(self) -> np.ndarray:
        air = self._params.air
        p_set = self.p_set_pa or air.p_supply_pa
        cpt, rt = air.cp_j_per_kg_k * air.t_supply_k, air.r_gas_j_per_kg_k * air.t_supply_k
        return np.array([self.volume_m3, self.conductance_kg_s_pa, self.max_flow_kg_s, p_set, cpt, rt])
