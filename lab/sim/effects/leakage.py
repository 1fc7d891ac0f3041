"""Leakage (MODEL.md §7.6): across the piston seal (A <-> B) and through the cable seals to
the atmosphere, with one of the three laws of :mod:`lab.model.leakage` for the mass flow between two pressures.
The same compiled law serves the plant, the diagnosis and the fits to measured chambers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from lab.jit import kernel
from lab.model.leakage import LEAK_LAWS, leak_flow
from lab.params import AirParams
from lab.sim.effects.base import CompiledEffect, Diagnosis, check_joints, joint_mask, per_joint, register
from lab.sim.signals import FLOWS, S_PA, S_PB, S_UA, S_UB


@kernel
def leak_hook(hook, x, off, EP, po, P, S, dx):
    """Parameters: joints(3), cross(3), atm(3), law, then cp T_s, T_s, k, R, P_atm."""
    if hook != FLOWS:
        return
    law = int(EP[po + 9])
    cpt, ts, k, r_gas, p_atm = EP[po + 10], EP[po + 11], EP[po + 12], EP[po + 13], EP[po + 14]
    for j in range(3):
        if EP[po + j]:
            pa, pb = S[S_PA + j], S[S_PB + j]
            cross = leak_flow(law, EP[po + 3 + j], pa, pb, ts, k, r_gas)
            S[S_UA + j] -= cpt * cross
            S[S_UB + j] += cpt * cross
            c_atm = EP[po + 6 + j]
            if c_atm != 0.0:
                S[S_UA + j] -= cpt * leak_flow(law, c_atm, pa, p_atm, ts, k, r_gas)
                S[S_UB + j] -= cpt * leak_flow(law, c_atm, pb, p_atm, ts, k, r_gas)


def leak_mass_flow_kg_s(law: str, coeff: float, p_from_pa, p_to_pa, air: AirParams):
    """Mass flow from ``p_from`` to ``p_to`` [kg/s] (negative when it runs the other way); pressures
    may be arrays (broadcast)."""
    if law not in LEAK_LAWS:
        raise ValueError(f"leak law must be one of {', '.join(LEAK_LAWS)}, got {law!r}")
    code, c = LEAK_LAWS.index(law), float(coeff)
    if np.ndim(p_from_pa) == 0 and np.ndim(p_to_pa) == 0:
        return leak_flow(code, c, float(p_from_pa), float(p_to_pa), air.t_supply_k, air.k, air.r_gas_j_per_kg_k)
    a, b = np.broadcast_arrays(np.asarray(p_from_pa, dtype=float), np.asarray(p_to_pa, dtype=float))
    flat = [leak_flow(code, c, u, d, air.t_supply_k, air.k, air.r_gas_j_per_kg_k) for u, d in zip(a.ravel(), b.ravel())]
    return np.array(flat).reshape(a.shape)


# --- the diagnosis's candidate: cross-piston C_LP (P_a - P_b) and seal C_LC (P - P_atm) linear
# leaks, their coefficients by non-negative least squares per joint on the chambers' errors
LEAK_REF = 5e-12  #: coefficient at which the leak regressors are simulated [kg/(s Pa)]
_KEYS = ("cross_coeff_kg_s_pa", "atm_coeff_kg_s_pa")


def leak_flows(c, cross, atm) -> np.ndarray:
    """(n, 6) linear leak enthalpy flows [W] along a run's chamber level ``c`` for per-joint
    coefficients (3,) [kg/(s Pa)] at its estimated pressures."""
    pa, pb = c.p_est[:, :3], c.p_est[:, 3:]
    m_cross = cross * (pa - pb)
    ua = -m_cross - atm * (pa - c.p_atm)
    ub = m_cross - atm * (pb - c.p_atm)
    return c.cp_ts * np.hstack([ua, ub])


def _fit(tools, bundle):
    ones, zeros = np.full(3, LEAK_REF), np.zeros(3)
    reg = []
    for cr, at in ((ones, zeros), (zeros, ones)):
        ref = tools.Term("leakage", {j: {_KEYS[0]: cr[j], _KEYS[1]: at[j]} for j in range(3)})
        errs = bundle.chamber_errors(tools.inputs(bundle, bundle.model.plus(ref)))
        reg.append([(e0 - e1) / LEAK_REF for e0, e1 in zip(bundle.base_errors, errs)])
    coef = np.zeros((3, 2))
    for j in range(3):
        cols = tools.CHAMBER_JOINT == j
        x_rows, y_rows = [], []
        for n, c in enumerate(bundle.chambers):
            y_rows.append(bundle.base_errors[n][c.fit][:, cols].ravel())
            x_rows.append(np.column_stack([reg[k][n][c.fit][:, cols].ravel() for k in range(2)]))
        x, y = np.vstack(x_rows), np.concatenate(y_rows)
        if len(y) and np.any(x):
            scale = np.maximum(np.sqrt(np.mean(x**2, axis=0)), 1e-30)
            sol, _ = nnls(x / scale, y)
            coef[j] = sol / scale
    params = {j: {_KEYS[0]: float(coef[j, 0]), _KEYS[1]: float(coef[j, 1])} for j in range(3) if coef[j].any()}
    return tools.chamber_candidate(bundle, tools.Term("leakage", params))


def _known(eff: Leakage, spec: str) -> dict:
    if eff.law != "linear":
        raise ValueError(f"--known {spec}: only the linear leak law can be a known effect, got law={eff.law}")
    return {j - 1: {_KEYS[0]: eff.cross_coeff[j - 1], _KEYS[1]: eff.atm_coeff[j - 1]} for j in eff.joints}  # type: ignore[index]


def _dp(c, cols):
    dp = c.p_est[:, :3] - c.p_est[:, 3:]
    return np.hstack([dp, dp])[:, cols]


DIAGNOSIS = Diagnosis(
    level="chamber",
    stage="flows",
    fit=_fit,
    apply=lambda bundle, n, p: leak_flows(bundle.chambers[n], *(np.nan_to_num(p.get(k, 0.0)) for k in _KEYS)),
    known=_known,
    unseen=lambda ex, joints: f"runs too short for a leak to show (longest {ex['longest_run_s']:.1f} s, {ex['dp_text']})",
    combine={_KEYS[0]: "add", _KEYS[1]: "add"},
    regressor=_dp,
    regressor_label="P_a - P_b [Pa]",
)


@register
@dataclass(frozen=True)
class Leakage(CompiledEffect):
    joints: tuple[int, ...] = (1, 2, 3)
    cross_coeff: float | tuple[float, ...] = 5e-12  #: A -> B across the piston (C_LP)
    atm_coeff: float | tuple[float, ...] = 0.0  #: each chamber -> atmosphere (C_LC)
    law: str = "linear"

    name = "leakage"
    description = "air leaks across a piston seal or through the valve at null current"
    smallest = "leakage:cross_coeff=2e-12"
    order = 60
    hooks = ("flows",)
    compiled_hook = staticmethod(leak_hook)
    diagnosis = DIAGNOSIS

    @staticmethod
    def draw(rng, joint: int) -> str:
        return f"leakage:joints={joint},cross_coeff={rng.uniform(2e-12, 1e-11):.2e}"

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", check_joints(self.joints, "leakage"))
        object.__setattr__(self, "cross_coeff", per_joint(self.cross_coeff, "leakage cross_coeff"))
        object.__setattr__(self, "atm_coeff", per_joint(self.atm_coeff, "leakage atm_coeff"))
        if self.law not in LEAK_LAWS:
            raise ValueError(f"leakage: law must be one of {', '.join(LEAK_LAWS)}, got {self.law!r}")

    def pack(self) -> np.ndarray:
        air = self._params.air
        return np.array(
            [*joint_mask(self.joints), *self.cross_coeff, *self.atm_coeff, LEAK_LAWS.index(self.law)]  # type: ignore[misc]
            + [air.cp_j_per_kg_k * air.t_supply_k, air.t_supply_k, air.k, air.r_gas_j_per_kg_k, air.p_atm_pa]
        )
