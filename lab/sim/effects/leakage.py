"""Leakage (MODEL.md §7.6): across the piston seal (A <-> B) and through the cable seals to
the atmosphere, with one of three laws for the mass flow between two pressures:

- ``linear``:  mdot = C (p_hi - p_lo)             C in kg/(s Pa)   (MODEL.md's, viscous seal)
- ``laminar``: mdot = C (p_hi^2 - p_lo^2)         C in kg/(s Pa^2) (isothermal laminar slot)
- ``orifice``: mdot = (14) with area C             C in m^2

The same function serves the plant, the diagnosis and the fits to measured chambers.
"""

from __future__ import annotations

from dataclasses import dataclass

from lab.model.valve import orifice_mass_flow_kg_s
from lab.params import AirParams, RobotParams
from lab.sim.effects.base import Effect, Signals, check_joints, per_joint

LEAK_LAWS = ("linear", "laminar", "orifice")


def leak_mass_flow_kg_s(law: str, coeff: float, p_from_pa, p_to_pa, air: AirParams):
    """Mass flow from ``p_from`` to ``p_to`` [kg/s] (negative when it runs the other way)."""
    if law == "linear":
        return coeff * (p_from_pa - p_to_pa)
    if law == "laminar":
        return coeff * (p_from_pa * p_from_pa - p_to_pa * p_to_pa)
    if law == "orifice":
        return orifice_mass_flow_kg_s(coeff, p_from_pa, p_to_pa, air.t_supply_k, air)
    raise ValueError(f"leak law must be one of {', '.join(LEAK_LAWS)}, got {law!r}")


@dataclass(frozen=True)
class Leakage(Effect):
    joints: tuple[int, ...] = (1, 2, 3)
    cross_coeff: float | tuple[float, ...] = 5e-12  #: A -> B across the piston (C_LP)
    atm_coeff: float | tuple[float, ...] = 0.0  #: each chamber -> atmosphere (C_LC)
    law: str = "linear"

    name = "leakage"
    order = 60

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", check_joints(self.joints, "leakage"))
        object.__setattr__(self, "cross_coeff", per_joint(self.cross_coeff, "leakage cross_coeff"))
        object.__setattr__(self, "atm_coeff", per_joint(self.atm_coeff, "leakage atm_coeff"))
        if self.law not in LEAK_LAWS:
            raise ValueError(f"leakage: law must be one of {', '.join(LEAK_LAWS)}, got {self.law!r}")

    def bind(self, params: RobotParams) -> Leakage:
        object.__setattr__(self, "_air", params.air)
        return self

    def flows(self, sig: Signals, e: list[float], de: list[float]) -> None:
        air = self._air
        cpt = air.cp_j_per_kg_k * air.t_supply_k
        for jn in self.joints:
            j = jn - 1
            pa, pb = sig.pa[j], sig.pb[j]
            cross = leak_mass_flow_kg_s(self.law, self.cross_coeff[j], pa, pb, air)  # type: ignore[index]
            sig.u_a[j] -= cpt * cross
            sig.u_b[j] += cpt * cross
            c_atm = self.atm_coeff[j]  # type: ignore[index]
            if c_atm:
                sig.u_a[j] -= cpt * leak_mass_flow_kg_s(self.law, c_atm, pa, air.p_atm_pa, air)
                sig.u_b[j] -= cpt * leak_mass_flow_kg_s(self.law, c_atm, pb, air.p_atm_pa, air)
