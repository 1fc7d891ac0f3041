"""A test servovalve whose true flow law lies outside the fitted family: ISO 6358 (MODEL.md §4.2).

The identification of the paper's Section IV fits quadratic surfaces (15)-(16) and the orifice
law (14); a plant whose valve follows either would flatter them. :class:`Iso6358Valve` is a
plant :class:`~lab.sim.effects.Effect` that *replaces* the enthalpy flows of every joint's valve
with the ISO 6358 law

    mdot = C rho0 Pu sqrt(T0/Tu) sqrt(1 - ((Pd/Pu - b)/(1 - b))^2)   for Pd/Pu > b,
    mdot = C rho0 Pu sqrt(T0/Tu)                                     (choked) otherwise,

with a sonic conductance linear in the current, ``C = C_max min(|i|/i_max, 1)``, through the
same port logic as (15)-(16) (i > 0: supply -> A and B -> exhaust; i < 0: A -> exhaust and
supply -> B) and ``u = cp T_s mdot`` [W]. As in the paper's model both paths carry the supply
temperature (the adiabatic plant has no chamber temperature state), so ``Tu = T_s``.

Its ``flows`` hook overwrites ``sig.u_a`` / ``sig.u_b``: put it *first* among the effects
that add to the flows (leakage, heat), after which they add on top of it. :func:`run_iso_valve_test`
runs the E1 valve test with it, exactly as :func:`lab.sim.experiments.run_valve_test` does
(:func:`lab.sim.experiments.run_valve_test` takes any other effects).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lab.params import N_JOINTS, RobotParams
from lab.sim.effects.base import Effect, Signals

#: 1 dm^3/(s bar) in SI [m^3/(s Pa)].
DM3_PER_S_BAR = 1e-3 / 1e5


def iso6358_ratio_factor(ratio: float, critical_ratio: float, regularise: float) -> float:
    """sqrt(1 - ((x - b)/(1 - b))^2) for x = Pd/Pu in (b, 1], 1 for x <= b (choked) [-].

    For ``1 - x < regularise`` the law is replaced by its secant to zero flow at x = 1, where
    its slope is unbounded (the same regularisation as (14), MODEL.md §4.2).
    """
    b = critical_ratio
    if ratio <= b:
        return 1.0
    if 1.0 - ratio < regularise:
        y = (1.0 - regularise - b) / (1.0 - b)
        return math.sqrt(1.0 - y * y) * (1.0 - ratio) / regularise
    y = (ratio - b) / (1.0 - b)
    return math.sqrt(max(1.0 - y * y, 0.0))


@dataclass(frozen=True)
class Iso6358Valve(Effect):
    """ISO 6358 servovalve replacing the fitted surfaces on every joint (no states).

    ``c_max_m3_per_s_pa`` is the sonic conductance at full current, 0.60 dm^3/(s bar) by
    default (MODEL.md §4.1); ``critical_ratio`` is b. ``rho0_kg_m3`` and ``t0_k`` are the ANR
    reference conditions of the rating (ISO 8778); ``t_supply_k``, ``cp_j_per_kg_k`` and
    ``p_atm_pa`` default to ROBOT_SPEC.md's air (use :meth:`for_params` for another set).
    """

    critical_ratio: float = 0.3  #: b [-]
    c_max_m3_per_s_pa: float = 0.60 * DM3_PER_S_BAR  #: sonic conductance at |i| >= i_max [m^3/(s Pa)]
    i_max_ma: float = 10.0  #: current of full conductance [mA]
    rho0_kg_m3: float = 1.185  #: ANR reference density [kg/m^3]
    t0_k: float = 293.15  #: ANR reference temperature [K]
    t_supply_k: float = 293.15  #: T_s, upstream temperature of both paths [K]
    cp_j_per_kg_k: float = 1005.0  #: [J/(kg K)]
    p_atm_pa: float = 101325.0  #: exhaust pressure [Pa]
    regularise: float = 1e-3  #: linearise the law for 1 - Pd/Pu below this [-]

    name = "iso6358_valve"
    order = -10  # before every other flow effect: it replaces the valve law

    def __post_init__(self) -> None:
        if not 0.0 <= self.critical_ratio < 1.0:
            raise ValueError(f"iso6358_valve: critical_ratio must be in [0, 1), got {self.critical_ratio!r}")
        for f in ("c_max_m3_per_s_pa", "i_max_ma", "rho0_kg_m3", "t0_k", "t_supply_k", "cp_j_per_kg_k", "p_atm_pa"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"iso6358_valve: {f} must be a finite positive number, got {v!r}")
        if not 0.0 < self.regularise < 1.0 - self.critical_ratio:
            raise ValueError(f"iso6358_valve: regularise must be in (0, 1 - critical_ratio), got {self.regularise!r}")
        # full-current enthalpy flow per Pa of upstream pressure [W/Pa]
        k_w = self.cp_j_per_kg_k * self.t_supply_k * self.c_max_m3_per_s_pa * self.rho0_kg_m3
        object.__setattr__(self, "_w_per_pa", k_w * math.sqrt(self.t0_k / self.t_supply_k))

    @classmethod
    def for_params(cls, params: RobotParams, **kw) -> Iso6358Valve:
        """The valve with ``params``' supply temperature, cp, exhaust pressure and i_max."""
        air = params.air
        base = dict(
            t_supply_k=air.t_supply_k, cp_j_per_kg_k=air.cp_j_per_kg_k, p_atm_pa=air.p_atm_pa, i_max_ma=params.valves[0].i_max_ma
        )
        return cls(**{**base, **kw})

    def full_current_flow_w(self, p_up_pa: float, p_down_pa: float) -> float:
        """u = cp T_s mdot at full conductance [W], positive from ``p_up`` to ``p_down`` (bidirectional)."""
        if p_up_pa < p_down_pa:
            return -self.full_current_flow_w(p_down_pa, p_up_pa)
        if p_up_pa <= 0.0:
            return 0.0
        return self._w_per_pa * p_up_pa * iso6358_ratio_factor(p_down_pa / p_up_pa, self.critical_ratio, self.regularise)

    def chamber_flows_w(self, i_ma: float, pa_pa: float, pb_pa: float, ps_pa: float) -> tuple[float, float]:
        """(u_a, u_b) into chambers A and B [W] with the port logic of (15)-(16)."""
        if i_ma == 0.0:
            return 0.0, 0.0
        s = min(abs(i_ma) / self.i_max_ma, 1.0)
        patm = self.p_atm_pa
        if i_ma > 0.0:
            return s * self.full_current_flow_w(ps_pa, pa_pa), -s * self.full_current_flow_w(pb_pa, patm)
        return -s * self.full_current_flow_w(pa_pa, patm), s * self.full_current_flow_w(ps_pa, pb_pa)

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        """(k-1)/V0 times the steepest d u/d p of the law (its regularised end) [1/s]."""
        b, r = self.critical_ratio, self.regularise
        slope = iso6358_ratio_factor(1.0 - r, b, r) / r  # d factor / d (Pd/Pu); d u/d Pd = w_per_pa * slope
        v0 = min(min(c.dead_volume_a_m3, c.dead_volume_b_m3) for c in params.cylinders)
        return (params.air.k - 1.0) / v0 * self._w_per_pa * slope

    def flows(self, sig: Signals, e: list[float], de: list[float]) -> None:
        ps = sig.ps
        for j in range(N_JOINTS):
            sig.u_a[j], sig.u_b[j] = self.chamber_flows_w(sig.i_valve[j], sig.pa[j], sig.pb[j], ps)


def run_iso_valve_test(
    experiment: str, s, ps, seed: int = 0, valve: Iso6358Valve | None = None, params: RobotParams | None = None
):
    """E1 (valve_fill / valve_exhaust) on a plant whose valves follow ``valve`` (ISO 6358).

    ``s`` is a :class:`~lab.sim.experiments.ValveTestSettings`, ``ps`` a
    :class:`~lab.sim.experiments.PlantSettings`. Same set-up, sensors and sidecar as
    :func:`~lab.sim.experiments.run_valve_test`; returns ``(SimResult, sidecar)``. The sidecar,
    like every run's, does not say which valve made it.
    """
    from lab.params import load_params
    from lab.sim.experiments import run_valve_test

    valve = valve or Iso6358Valve.for_params((params or load_params()).with_supply(ps.p_supply_pa))
    return run_valve_test(experiment, s, ps, seed, effects=(valve,))
