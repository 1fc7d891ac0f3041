"""Servovalve flow: the orifice law (14), the fitted surfaces (15)-(16), the port logic and
the back-solve of the current (MODEL.md §4.2-4.4).

Flows are enthalpy flows ``u = cp T_s mdot`` in watts (the paper's "internal energy flow"),
positive into the chamber. Currents are in mA, pressures absolute in Pa. Scalar functions
on plain floats: they run inside the plant's derivative.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from lab.jit import kernel
from lab.params import AirParams, Poly, ValveParams

#: The plant extends the surfaces this fraction of (P_s - P_atm) beyond the band, then clamps (§8.3).
PLANT_EXTENSION = 0.10


def current_shape(s: float, gamma: float) -> float:
    """h(s) = (1+gamma) s - gamma s^2, with s = |i|/i_max (ROBOT_SPEC.md)."""
    return ((1.0 + gamma) - gamma * s) * s


def _poly(c: Poly, p: float) -> float:
    return c[0] + (c[1] + c[2] * p) * p


def fill_factor_w(c: Poly, p_pa: float, ps_pa: float, ps0_pa: float) -> float:
    """Full-current fill flow of (15) at supply ``ps_pa``: ps/ps0 * poly(p ps0/ps) [W]."""
    r = ps_pa / ps0_pa
    return r * _poly(c, p_pa / r)


def exhaust_factor_w(c: Poly, p_pa: float) -> float:
    """Full-current exhaust flow of (16) [W] (positive out of the chamber)."""
    return _poly(c, p_pa)


#: Layout of a valve's coefficient array (the compiled core's form of :class:`ValveParams`).
V_FILL_A, V_FILL_B, V_EXHAUST_A, V_EXHAUST_B, V_I_MAX, V_GAMMA, V_PS0 = 0, 3, 6, 9, 12, 13, 14
V_SIZE = 15


@lru_cache(maxsize=64)
def _valve_array(valve: ValveParams) -> np.ndarray:
    v = np.zeros(V_SIZE)
    v[V_FILL_A : V_FILL_A + 3] = valve.fill_a_w
    v[V_FILL_B : V_FILL_B + 3] = valve.fill_b_w
    v[V_EXHAUST_A : V_EXHAUST_A + 3] = valve.exhaust_a_w
    v[V_EXHAUST_B : V_EXHAUST_B + 3] = valve.exhaust_b_w
    v[V_I_MAX], v[V_GAMMA], v[V_PS0] = valve.i_max_ma, valve.gamma, valve.p_supply_nominal_pa
    v.flags.writeable = False
    return v


def valve_coefficients(valve: ValveParams) -> np.ndarray:
    """The valve's surfaces, gamma, i_max and nominal supply as one array (read-only)."""
    return _valve_array(valve)


@kernel
def flows_w(v, i_ma, pa_pa, pb_pa, ps_pa, p_lo_pa, p_hi_pa):
    """(u_a, u_b) of :func:`chamber_flows_w` from the coefficient array ``v`` (compiled)."""
    if i_ma == 0.0:
        return 0.0, 0.0
    pa = p_lo_pa if pa_pa < p_lo_pa else (p_hi_pa if pa_pa > p_hi_pa else pa_pa)
    pb = p_lo_pa if pb_pa < p_lo_pa else (p_hi_pa if pb_pa > p_hi_pa else pb_pa)
    r = ps_pa / v[V_PS0]
    g = v[V_GAMMA]
    if i_ma > 0.0:
        s = min(i_ma / v[V_I_MAX], 1.0)
        h = ((1.0 + g) - g * s) * s
        x = pa / r
        fa = r * (v[V_FILL_A] + (v[V_FILL_A + 1] + v[V_FILL_A + 2] * x) * x)
        return h * fa, -h * (v[V_EXHAUST_B] + (v[V_EXHAUST_B + 1] + v[V_EXHAUST_B + 2] * pb) * pb)
    s = min(-i_ma / v[V_I_MAX], 1.0)
    h = ((1.0 + g) - g * s) * s
    x = pb / r
    fb = r * (v[V_FILL_B] + (v[V_FILL_B + 1] + v[V_FILL_B + 2] * x) * x)
    return -h * (v[V_EXHAUST_A] + (v[V_EXHAUST_A + 1] + v[V_EXHAUST_A + 2] * pa) * pa), h * fb


@kernel
def port_factors(v, opens_a, pa_pa, pb_pa, ps_pa, p_lo_pa, p_hi_pa):
    """:func:`port_factors_w` on the coefficient array ``v`` (compiled)."""
    pa = p_lo_pa if pa_pa < p_lo_pa else (p_hi_pa if pa_pa > p_hi_pa else pa_pa)
    pb = p_lo_pa if pb_pa < p_lo_pa else (p_hi_pa if pb_pa > p_hi_pa else pb_pa)
    r = ps_pa / v[V_PS0]  # fill paths: ps/ps0 * poly(p ps0/ps), as fill_factor_w
    if opens_a:
        x = pa / r
        fa = r * (v[V_FILL_A] + (v[V_FILL_A + 1] + v[V_FILL_A + 2] * x) * x)
        return fa, v[V_EXHAUST_B] + (v[V_EXHAUST_B + 1] + v[V_EXHAUST_B + 2] * pb) * pb
    x = pb / r
    fb = r * (v[V_FILL_B] + (v[V_FILL_B + 1] + v[V_FILL_B + 2] * x) * x)
    return v[V_EXHAUST_A] + (v[V_EXHAUST_A + 1] + v[V_EXHAUST_A + 2] * pa) * pa, fb


def port_factors_w(
    valve: ValveParams, opens_a: bool, pa_pa: float, pb_pa: float, ps_pa: float, p_lo_pa: float, p_hi_pa: float
) -> tuple[float, float]:
    """Full-current flows (W, h = 1) of the two paths a current of one sign opens: the port logic.

    ``opens_a`` (i > 0): supply -> A, B -> exhaust; else A -> exhaust, supply -> B.
    Pressures are clamped to ``[p_lo_pa, p_hi_pa]`` before evaluating the polynomials.
    Returns (into A, out of B) for ``opens_a``, else (out of A, into B), both signed so that
    a positive value is the path's nominal direction.
    """
    v = valve_coefficients(valve)
    return port_factors(v, bool(opens_a), float(pa_pa), float(pb_pa), float(ps_pa), float(p_lo_pa), float(p_hi_pa))


def chamber_flows_w(
    valve: ValveParams, i_ma: float, pa_pa: float, pb_pa: float, ps_pa: float, p_lo_pa: float, p_hi_pa: float
) -> tuple[float, float]:
    """Enthalpy flows (u_a, u_b) into chambers A and B [W], Eqs. (15)-(16) with the port logic.

    i > 0: A fills, B exhausts; i < 0: A exhausts, B fills; i = 0: no flow. ``s = |i|/i_max``
    saturates at 1: the jet cannot deflect beyond full opening (the driver's own current
    limit is the plant's option). Pressures are clamped to ``[p_lo_pa, p_hi_pa]``. The plant's
    compiled :func:`flows_w`; equal to :func:`port_factors_w` times h(s), which the tests check.
    """
    v = valve_coefficients(valve)
    return flows_w(v, float(i_ma), float(pa_pa), float(pb_pa), float(ps_pa), float(p_lo_pa), float(p_hi_pa))


def plant_band_pa(air: AirParams, ps_pa: float) -> tuple[float, float]:
    """Pressure band over which the plant evaluates the surfaces: [P_atm, P_s] widened 10 % (§8.3)."""
    ext = PLANT_EXTENSION * (ps_pa - air.p_atm_pa)
    return air.p_atm_pa - ext, ps_pa + ext


@kernel
def back_solve(v, g_desired, kappa_m3, va_m3, vb_m3, pa_pa, pb_pa, ps_pa, p_atm_pa, s_max):
    """:func:`back_solve_current_ma` on the coefficient array ``v`` (compiled)."""
    opens_a = g_desired >= 0.0
    fa, fb = port_factors(v, opens_a, pa_pa, pb_pa, ps_pa, p_atm_pa, ps_pa)
    authority = fa / va_m3 + fb / vb_m3  # W/m^3 at h = 1
    c = abs(g_desired) / kappa_m3
    beta = (1.0 + v[V_GAMMA]) * authority
    alpha = -v[V_GAMMA] * authority
    if beta <= 1e-12:
        s = s_max
    else:
        disc = beta * beta + 4.0 * alpha * c
        s = s_max if disc < 0.0 else 2.0 * c / (beta + math.sqrt(disc))
    s = min(s, s_max)
    return s * v[V_I_MAX] if opens_a else -s * v[V_I_MAX]


def back_solve_current_ma(
    valve: ValveParams,
    g_desired: float,
    kappa_m3: float,
    va_m3: float,
    vb_m3: float,
    pa_pa: float,
    pb_pa: float,
    ps_pa: float,
    s_max: float = 1.0,
) -> float:
    """The current that makes the valve term g of (11) equal ``g_desired`` [N m/s] (MODEL.md §4.4).

    ``kappa_m3 = (k-1) r A``. Pressures are clipped to [P_atm, P_s]; the smallest positive root
    of ``alpha s^2 + beta s - c = 0`` is taken cancellation-free; ``s`` saturates at ``s_max``.
    Not D/A-quantised (see :func:`dac_quantise_ma`).
    """
    args = (float(g_desired), float(kappa_m3), float(va_m3), float(vb_m3), float(pa_pa), float(pb_pa), float(ps_pa))
    return back_solve(valve_coefficients(valve), *args, valve.p_atm_pa, float(s_max))


@kernel
def dac_quantise(step_ma, top_code, i_ma):
    """The nearest code of ``step_ma`` to ``i_ma`` (ties to even), clipped to +-``top_code``, in mA (compiled)."""
    u = i_ma / step_ma
    u = top_code + 1.0 if u > top_code + 1.0 else (-top_code - 1.0 if u < -top_code - 1.0 else u)
    code = round(u)
    code = top_code if code > top_code else (-top_code if code < -top_code else code)
    return code * step_ma


def dac_quantise_ma(valve: ValveParams, i_ma: float) -> float:
    """The current the 12-bit mid-tread D/A sends: the nearest code of 20/4095 mA, clipped to +-2047."""
    if not math.isfinite(i_ma):
        raise ValueError(f"D/A input {i_ma!r} mA is not finite")
    return dac_quantise(valve.dac_step_ma, float(valve.dac_max_code), float(i_ma))


# --- The theoretical orifice law (14), the paper's comparison model ----------------------


def critical_pressure_ratio(k: float) -> float:
    """P_cr = (2/(k+1))^(k/(k-1)) = 0.5283 for k = 1.4."""
    return (2.0 / (k + 1.0)) ** (k / (k - 1.0))


@kernel
def orifice_flow(area_m2, p_up_pa, p_down_pa, t_up_k, k, r, regularise):
    """Eq. (14) on plain floats (compiled): see :func:`orifice_mass_flow_kg_s`."""
    sign = 1.0
    if p_up_pa < p_down_pa:
        p_up_pa, p_down_pa, sign = p_down_pa, p_up_pa, -1.0
    scale = area_m2 * p_up_pa / math.sqrt(t_up_k)
    ratio = p_down_pa / p_up_pa
    if ratio <= (2.0 / (k + 1.0)) ** (k / (k - 1.0)):
        return sign * scale * math.sqrt(k / r) * (2.0 / (k + 1.0)) ** ((k + 1.0) / (2.0 * (k - 1.0)))
    c = math.sqrt(2.0 * k / (r * (k - 1.0)))
    if 1.0 - ratio < regularise:
        x = 1.0 - regularise
        return sign * scale * c * math.sqrt(max(x ** (2.0 / k) - x ** ((k + 1.0) / k), 0.0)) * (1.0 - ratio) / regularise
    return sign * scale * c * math.sqrt(max(ratio ** (2.0 / k) - ratio ** ((k + 1.0) / k), 0.0))


def orifice_mass_flow_kg_s(
    area_m2: float, p_up_pa: float, p_down_pa: float, t_up_k: float, air: AirParams, regularise: float = 1e-3
) -> float:
    """Isentropic nozzle mass flow, Eq. (14) [kg/s], bidirectional by the sign of p_up - p_down.

    Choked for ``p_down/p_up <= P_cr``. For ``1 - p_down/p_up < regularise`` the unchoked branch
    is replaced by its secant to zero flow at equal pressures (its slope is unbounded there).
    """
    return orifice_flow(
        float(area_m2), float(p_up_pa), float(p_down_pa), float(t_up_k), air.k, air.r_gas_j_per_kg_k, float(regularise)
    )


def orifice_flows_w(
    area_m2_per_ma: float, i_ma: float, pa_pa: float, pb_pa: float, ps_pa: float, air: AirParams
) -> tuple[float, float]:
    """The comparison model: (14) with ``A_e = area_m2_per_ma |i|`` through the same port logic [W]."""
    ae = area_m2_per_ma * abs(i_ma)
    cpt = air.cp_j_per_kg_k * air.t_supply_k
    ts, patm = air.t_supply_k, air.p_atm_pa
    if i_ma > 0.0:
        return (cpt * orifice_mass_flow_kg_s(ae, ps_pa, pa_pa, ts, air), -cpt * orifice_mass_flow_kg_s(ae, pb_pa, patm, ts, air))
    if i_ma < 0.0:
        return (-cpt * orifice_mass_flow_kg_s(ae, pa_pa, patm, ts, air), cpt * orifice_mass_flow_kg_s(ae, ps_pa, pb_pa, ts, air))
    return 0.0, 0.0
