"""Leak mass flow between two pressures (MODEL.md §7.6), one of three laws (compiled):

- ``linear``:  mdot = C (p_hi - p_lo)             C in kg/(s Pa)   (MODEL.md's, viscous seal)
- ``laminar``: mdot = C (p_hi^2 - p_lo^2)         C in kg/(s Pa^2) (isothermal laminar slot)
- ``orifice``: mdot = (14) with area C             C in m^2
"""

from __future__ import annotations

from lab.jit import kernel
from lab.model.valve import orifice_flow

LEAK_LAWS = ("linear", "laminar", "orifice")
LEAK_LINEAR, LEAK_LAMINAR, LEAK_ORIFICE = range(3)


@kernel
def leak_flow(law, coeff, p_from, p_to, t_s, k, r):
    """Mass flow from ``p_from`` to ``p_to`` [kg/s] of law ``LEAK_LAWS[law]`` (t_s [K], k, R)."""
    if law == LEAK_LINEAR:
        return coeff * (p_from - p_to)
    if law == LEAK_LAMINAR:
        return coeff * (p_from * p_from - p_to * p_to)
    return orifice_flow(coeff, p_from, p_to, t_s, k, r, 1e-3)
