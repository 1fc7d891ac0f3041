"""Heat transfer between the chamber air and the walls (MODEL.md §2.2(b), §7.5).

The paper takes dQ/dt = 0. Here each chamber also carries its air mass m, so that its
temperature T = P V / (m R) is known; the exhaust then carries the chamber's own enthalpy
(cp T mdot instead of cp T_s mdot) and the walls exchange dQ/dt = h_c A_w (T_w - T), with the
wetted area A_w = 2A + pi D V / A. Both enter the pressure equation exactly as u does in (1).
States per joint: (m_a, m_b) [kg].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lab.jit import kernel
from lab.model.actuator import JOINT
from lab.model.chamber import C_A, C_BORE
from lab.params import N_JOINTS, RobotParams
from lab.sim.effects.base import CompiledEffect, Diagnosis, check_joints, joint_mask, per_joint, register
from lab.sim.signals import FLOWS, S_PA, S_PB, S_UA, S_UB, S_VA, S_VB


@kernel
def heat_hook(hook, x, off, EP, po, P, S, dx):
    """Parameters: joints(3), film(3), T_wall, cp T_s, T_s, R; states (m_a, m_b) per joint."""
    if hook != FLOWS:
        return
    tw, cpt, ts, r_gas = EP[po + 6], EP[po + 7], EP[po + 8], EP[po + 9]
    for j in range(3):
        b = j * JOINT
        for c in range(2):
            su, sp, sv = (S_UA, S_PA, S_VA) if c == 0 else (S_UB, S_PB, S_VB)
            u = S[su + j]
            dx[off + 2 * j + c] = u / cpt  # the valve law's u is cp T_s mdot
            if EP[po + j]:
                v = S[sv + j]
                temp = S[sp + j] * v / (x[off + 2 * j + c] * r_gas)
                wetted = 2.0 * P[b + C_A] + math.pi * P[b + C_BORE] * v / P[b + C_A]
                scale = temp / ts if u < 0.0 else 1.0
                S[su + j] = u * scale + EP[po + 3 + j] * wetted * (tw - temp)


# --- the diagnosis's candidate: a film coefficient per joint, the air temperature integrated
# along the run from the measured pressures (MODEL.md §2.2(b)), searched on a grid
FILM_GRID = (2.0, 4.0, 8.0, 15.0, 30.0, 60.0, 120.0, 250.0)


def _fit(tools, bundle):
    # the grid's temperatures in one pass per run (every film at once), into the bundle's cache
    for n, c in enumerate(bundle.chambers):
        u = bundle.valve_flows(n)
        temps = c.temperatures(np.asarray(FILM_GRID), u)
        for k, h in enumerate(FILM_GRID):
            key = (n, (float(h),) * 3)
            if key not in bundle._heat:
                bundle._heat[key] = tools.heat_extra(c, u, np.full(6, h), temps[:, :, k])
    return tools.searched(bundle, "heat_transfer", "film_w_m2_k", FILM_GRID)


def _flows(bundle, n: int, params: dict):
    film = np.nan_to_num(params["film_w_m2_k"])
    return bundle.heat_flows(n, film) if np.any(film > 0) else None


def _known(eff: HeatTransfer, spec: str) -> dict:
    if eff.wall_temperature_k is not None:
        raise ValueError(f"--known {spec}: a known heat transfer takes walls at the supply temperature")
    return {j - 1: {"film_w_m2_k": float(eff.film_w_m2_k[j - 1])} for j in eff.joints}  # type: ignore[index]


DIAGNOSIS = Diagnosis(
    level="chamber",
    stage="flows",
    fit=_fit,
    apply=_flows,
    known=_known,
    unseen=lambda ex, joints: f"pressure swings too small or slow for wall heat exchange ({ex['dp_text']})",
    regressor=lambda c, cols: (c.p_est - c.p_est.mean(axis=0))[:, cols],
    regressor_label="P - mean P [Pa]",
)


@register
@dataclass(frozen=True)
class HeatTransfer(CompiledEffect):
    joints: tuple[int, ...] = (1, 2, 3)
    film_w_m2_k: float | tuple[float, ...] = 30.0  #: h_c, MODEL.md §2.2(b): 10-50 W/(m^2 K)
    wall_temperature_k: float | None = None  #: T_w; None: the supply temperature

    name = "heat_transfer"
    description = "chambers exchange heat with the walls, so the process is not adiabatic"
    smallest = "heat_transfer:film_w_m2_k=10"
    n_states = 2 * N_JOINTS
    order = 90  # last among the flows: it turns the total flow into mass flows
    hooks = ("flows",)
    compiled_hook = staticmethod(heat_hook)
    diagnosis = DIAGNOSIS

    @staticmethod
    def draw(rng, joint: int) -> str:
        return f"heat_transfer:joints={joint},film_w_m2_k={rng.uniform(10.0, 50.0):.1f}"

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
        air = self._params.air
        tw = self.wall_temperature_k or air.t_supply_k
        return np.array(
            [*joint_mask(self.joints), *self.film_w_m2_k, tw]  # type: ignore[misc]
            + [air.cp_j_per_kg_k * air.t_supply_k, air.t_supply_k, air.r_gas_j_per_kg_k]
        )
