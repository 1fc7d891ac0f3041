"""The nominal valve law (15)-(16) with the port logic of MODEL.md §4.3, on arrays.

:func:`lab.model.valve.chamber_flows_w` is the scalar form the plant integrates; the
diagnosis evaluates the same law on whole runs at once (every sample, every window, every
candidate's current), so here it is written with numpy. The tests check that both agree
to rounding on random states.
"""

from __future__ import annotations

import numpy as np

from lab.model.valve import PLANT_EXTENSION
from lab.params import ValveParams


def _poly(c: tuple[float, float, float], p: np.ndarray) -> np.ndarray:
    return c[0] + (c[1] + c[2] * p) * p


def chamber_flows_w(
    valve: ValveParams, i_ma: np.ndarray, pa_pa: np.ndarray, pb_pa: np.ndarray, ps_pa, p_lo_pa, p_hi_pa
) -> tuple[np.ndarray, np.ndarray]:
    """Enthalpy flows (u_a, u_b) into chambers A and B [W], Eqs. (15)-(16), elementwise.

    ``i > 0``: supply -> A, B -> exhaust; ``i < 0``: A -> exhaust, supply -> B; ``i = 0``: no
    flow. ``s = |i| / i_max`` saturates at 1; pressures are clamped to ``[p_lo, p_hi]``
    (which may be arrays, as may ``ps_pa``); fill paths scale with the supply as
    ``ps/ps0 * poly(p ps0/ps)``.
    """
    i = np.asarray(i_ma, dtype=float)
    pa = np.clip(pa_pa, p_lo_pa, p_hi_pa)
    pb = np.clip(pb_pa, p_lo_pa, p_hi_pa)
    r = np.asarray(ps_pa, dtype=float) / valve.p_supply_nominal_pa
    s = np.minimum(np.abs(i) / valve.i_max_ma, 1.0)
    h = ((1.0 + valve.gamma) - valve.gamma * s) * s
    pos = i > 0.0
    neg = i < 0.0
    ua = np.where(pos, h * r * _poly(valve.fill_a_w, pa / r), np.where(neg, -h * _poly(valve.exhaust_a_w, pa), 0.0))
    ub = np.where(pos, -h * _poly(valve.exhaust_b_w, pb), np.where(neg, h * r * _poly(valve.fill_b_w, pb / r), 0.0))
    return ua, ub


def fill_flow_w(valve: ValveParams, i_ma: np.ndarray, pa_pa, pb_pa, ps_pa, p_lo_pa, p_hi_pa) -> np.ndarray:
    """The enthalpy flow drawn from the supply by one valve [W] (the path the current's sign
    opens from the supply; zero when the fill path runs backwards)."""
    ua, ub = chamber_flows_w(valve, i_ma, pa_pa, pb_pa, ps_pa, p_lo_pa, p_hi_pa)
    i = np.asarray(i_ma, dtype=float)
    return np.where(i > 0.0, np.maximum(ua, 0.0), np.where(i < 0.0, np.maximum(ub, 0.0), 0.0))


class ValveSet:
    """The three joints' valves as coefficient arrays: :meth:`flows` works on ``(..., 3)`` arrays."""

    def __init__(self, valves) -> None:
        self.valves = tuple(valves)
        arr = np.asarray
        self.fill_a = arr([v.fill_a_w for v in valves]).T  # (3 coeffs, 3 joints)
        self.exh_a = arr([v.exhaust_a_w for v in valves]).T
        self.fill_b = arr([v.fill_b_w for v in valves]).T
        self.exh_b = arr([v.exhaust_b_w for v in valves]).T
        self.gamma = arr([v.gamma for v in valves])
        self.i_max = arr([v.i_max_ma for v in valves])
        self.ps0 = arr([v.p_supply_nominal_pa for v in valves])

    @staticmethod
    def _poly(c: np.ndarray, p: np.ndarray) -> np.ndarray:
        return c[0] + (c[1] + c[2] * p) * p

    def flows(self, i_ma, pa_pa, pb_pa, ps_pa, p_lo_pa, p_hi_pa) -> tuple[np.ndarray, np.ndarray]:
        """(u_a, u_b) [W] of the three valves; the last axis is the joint. ``ps_pa``, ``p_lo_pa``
        and ``p_hi_pa`` broadcast against it (pass ``ps[..., None]`` for one supply per row)."""
        return self.combine(i_ma, self.ports(pa_pa, pb_pa, ps_pa, p_lo_pa, p_hi_pa))

    def ports(self, pa_pa, pb_pa, ps_pa, p_lo_pa, p_hi_pa) -> tuple:
        """What :meth:`flows` takes from the pressures alone: (ps / ps0, and the fill and exhaust
        surfaces of A and of B at the clamped pressures), for :meth:`combine` with any current."""
        pa = np.clip(pa_pa, p_lo_pa, p_hi_pa)
        pb = np.clip(pb_pa, p_lo_pa, p_hi_pa)
        r = np.asarray(ps_pa, dtype=float) / self.ps0
        return (
            r,
            self._poly(self.fill_a, pa / r),
            self._poly(self.exh_a, pa),
            self._poly(self.exh_b, pb),
            self._poly(self.fill_b, pb / r),
        )

    def combine(self, i_ma, ports: tuple) -> tuple[np.ndarray, np.ndarray]:
        """(u_a, u_b) [W] of the currents ``i_ma`` on the :meth:`ports` of some pressures."""
        r, fill_a, exh_a, exh_b, fill_b = ports
        s = np.minimum(np.abs(i_ma) / self.i_max, 1.0)
        h = ((1.0 + self.gamma) - self.gamma * s) * s
        pos = i_ma > 0.0
        neg = i_ma < 0.0
        hr = h * r
        ua = np.where(pos, hr * fill_a, np.where(neg, -h * exh_a, 0.0))
        ub = np.where(pos, -h * exh_b, np.where(neg, hr * fill_b, 0.0))
        return ua, ub

    def fill_w(self, i_ma, pa_pa, pb_pa, ps_pa, p_lo_pa, p_hi_pa) -> np.ndarray:
        """Enthalpy flow each valve draws from the supply [W] (the plant's supply effect's sum)."""
        ua, ub = self.flows(i_ma, pa_pa, pb_pa, ps_pa, p_lo_pa, p_hi_pa)
        return np.where(i_ma > 0.0, np.maximum(ua, 0.0), np.where(i_ma < 0.0, np.maximum(ub, 0.0), 0.0))


def plant_band(p_atm_pa: float, ps_pa):
    """[P_atm, P_s] widened by 10 % of (P_s - P_atm): where the plant evaluates the surfaces (§8.3)."""
    ext = PLANT_EXTENSION * (np.asarray(ps_pa, dtype=float) - p_atm_pa)
    return p_atm_pa - ext, ps_pa + ext
