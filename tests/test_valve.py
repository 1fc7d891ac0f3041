"""Tests of lab.model.valve: the orifice law (14), the fitted surfaces (15)-(16), the port logic,
the back-solve of §4.4 and the D/A quantiser, against MODEL.md §4 and ROBOT_SPEC.md."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lab.model.actuator import kappa_m3, valve_term_g
from lab.model.chamber import volumes_m3
from lab.model.valve import (
    PLANT_EXTENSION,
    back_solve_current_ma,
    chamber_flows_w,
    critical_pressure_ratio,
    current_shape,
    dac_quantise_ma,
    exhaust_factor_w,
    fill_factor_w,
    orifice_flows_w,
    orifice_mass_flow_kg_s,
    plant_band_pa,
    port_factors_w,
)
from lab.params import load_params

PARAMS = load_params()
AIR = PARAMS.air
VALVE = PARAMS.valves[0]
K = AIR.k
P_ATM = AIR.p_atm_pa
PS0 = AIR.p_supply_pa
CPT = AIR.cp_j_per_kg_k * AIR.t_supply_k

# ROBOT_SPEC.md / MODEL.md §4.3, typed in (not read from the parameter file)
H_A, H_B = 1650.0, 1570.0
BETA_F, BETA_E, GAMMA = 1.25, 0.40, 0.15
X_A = 101325.0 / 790825.0
N_F = (1.0 - X_A) * (1.0 + BETA_F * X_A)
I_MAX = 10.0
RHO0, Q_RATED_M3_S = 1.185, 283e-3 / 60.0  # ANR density, 10 cfm = 283 L/min
C1, C2 = 0.04042, 0.15617  # MODEL.md §4.2 [sqrt(K) s/m]

HYP = settings(max_examples=300, deadline=None)


def h_model(s: float) -> float:
    return (1.0 + GAMMA) * s - GAMMA * s * s


def u_fill_model(h_w: float, s: float, p: float, ps: float) -> float:
    """(15) as MODEL.md writes it."""
    return h_w * h_model(s) * (ps - p) * (1.0 + BETA_F * p / ps) / (PS0 * N_F)


def u_exh_model(h_w: float, s: float, p: float) -> float:
    """(16) as MODEL.md writes it (positive out of the chamber)."""
    z = (p - P_ATM) / (PS0 - P_ATM)
    return h_w * h_model(s) * z * (1.0 + BETA_E * (1.0 - z))


def flow_vs_ratio(ratio: float, p_up: float = 5e5, area: float = 1e-6) -> float:
    return orifice_mass_flow_kg_s(area, p_up, ratio * p_up, AIR.t_supply_k, AIR)


# ------------------------------------------------------------------ the orifice law (14)


def test_orifice_constants_match_model():
    assert critical_pressure_ratio(K) == pytest.approx(0.5283, abs=5e-5)
    # choked: mdot = A_e P_u / sqrt(T_u) * C1
    choked = orifice_mass_flow_kg_s(1.0, 1.0, 0.1, 1.0, AIR)
    assert choked == pytest.approx(C1, rel=2e-4)
    assert math.sqrt(2 * K / (AIR.r_gas_j_per_kg_k * (K - 1))) == pytest.approx(C2, rel=1e-4)


def test_orifice_value_and_slope_continuous_at_critical_ratio():
    pcr = critical_pressure_ratio(K)
    at = flow_vs_ratio(pcr)
    # value: both sides of P_cr agree to rounding
    assert flow_vs_ratio(pcr * (1 + 1e-12)) == pytest.approx(at, rel=1e-9)
    assert flow_vs_ratio(pcr * (1 - 1e-12)) == pytest.approx(at, rel=1e-9)
    # the choked value is what the unchoked formula gives at P_cr (it is that branch's maximum)
    psi = pcr ** (2 / K) - pcr ** ((K + 1) / K)
    unchoked_at_pcr = (
        1e-6 * 5e5 / math.sqrt(AIR.t_supply_k) * math.sqrt(2 * K / (AIR.r_gas_j_per_kg_k * (K - 1))) * math.sqrt(psi)
    )
    assert at == pytest.approx(unchoked_at_pcr, rel=1e-12)
    # slope: zero on the choked side; on the unchoked side the one-sided difference quotient
    # vanishes linearly with the step (f' = 0 at P_cr, f'' finite)
    assert flow_vs_ratio(pcr - 1e-3) == at
    typical = abs(flow_vs_ratio(0.9) - flow_vs_ratio(0.8)) / 0.1
    slopes = [(flow_vs_ratio(pcr + d) - at) / d for d in (1e-3, 1e-4)]
    assert all(s <= 0.0 for s in slopes)
    assert abs(slopes[0]) < 2e-3 * typical
    assert abs(slopes[1]) == pytest.approx(abs(slopes[0]) / 10.0, rel=0.05)
    # the unchoked branch never exceeds the choked value (P_cr is its maximum)
    ratios = np.linspace(pcr, 1.0, 2001)
    flows = np.array([flow_vs_ratio(r) for r in ratios])
    assert flows.max() <= at * (1 + 1e-12)
    assert np.all(np.diff(flows) <= 1e-15 * at)


def test_orifice_zero_at_equal_pressures_and_continuous_at_regularisation_join():
    assert orifice_mass_flow_kg_s(1e-6, 4e5, 4e5, AIR.t_supply_k, AIR) == 0.0
    join = 1.0 - 1e-3
    at = flow_vs_ratio(join)
    assert flow_vs_ratio(join + 1e-13) == pytest.approx(at, rel=1e-8)
    assert flow_vs_ratio(join - 1e-13) == pytest.approx(at, rel=1e-8)
    # linear (finite slope) inside the regularised band, down to zero at ratio 1
    inner = [flow_vs_ratio(1.0 - d) for d in (5e-4, 2.5e-4)]
    assert inner[0] == pytest.approx(0.5 * at, rel=1e-12)
    assert inner[1] == pytest.approx(0.25 * at, rel=1e-12)


@HYP
@given(
    st.floats(5e4, 1e6),
    st.floats(5e4, 1e6),
    st.floats(1e-7, 1e-5),
)
def test_orifice_antisymmetric(p1, p2, area):
    f12 = orifice_mass_flow_kg_s(area, p1, p2, AIR.t_supply_k, AIR)
    f21 = orifice_mass_flow_kg_s(area, p2, p1, AIR.t_supply_k, AIR)
    assert f12 == -f21
    assert (f12 > 0) == (p1 > p2) or p1 == p2


def test_fill_choked_below_417_8_kpa_and_exhaust_choked_above_191_8_kpa():
    pcr = critical_pressure_ratio(K)
    assert pcr * PS0 == pytest.approx(417.8e3, abs=100.0)
    assert P_ATM / pcr == pytest.approx(191.8e3, abs=100.0)
    ts = AIR.t_supply_k
    fill = [orifice_mass_flow_kg_s(3e-6, PS0, p, ts, AIR) for p in (P_ATM, 250e3, 417.0e3, 418.6e3)]
    assert fill[0] == fill[1] == fill[2]
    assert fill[3] < fill[0]
    exh = [orifice_mass_flow_kg_s(3e-6, p, P_ATM, ts, AIR) / p for p in (192.6e3, 400e3, PS0, 191.0e3)]
    assert exh[0] == pytest.approx(exh[1], rel=1e-14)
    assert exh[0] == pytest.approx(exh[2], rel=1e-14)
    assert exh[3] < exh[0]


def test_orifice_port_logic_signs():
    a = 3e-7
    ua, ub = orifice_flows_w(a, 5.0, 3e5, 4e5, PS0, AIR)
    assert ua > 0 > ub
    ua, ub = orifice_flows_w(a, -5.0, 3e5, 4e5, PS0, AIR)
    assert ua < 0 < ub
    assert orifice_flows_w(a, 0.0, 3e5, 4e5, PS0, AIR) == (0.0, 0.0)


# ------------------------------------------------------------------ §4.1 ratings (§8.4 check 11)


def test_fill_at_full_current_from_atmosphere_is_rated_flow_surfaces():
    lo, hi = plant_band_pa(AIR, PS0)
    ua, ub = chamber_flows_w(VALVE, I_MAX, P_ATM, P_ATM, PS0, lo, hi)
    mdot = ua / CPT
    assert mdot == pytest.approx(H_A / (1005.0 * 293.15), rel=1e-12)  # fill factor 1 at P_atm (N_f)
    assert mdot == pytest.approx(RHO0 * Q_RATED_M3_S, rel=5e-3)  # 5.59 g/s
    assert mdot == pytest.approx(5.59e-3, rel=5e-3)
    assert ub == pytest.approx(0.0, abs=1e-9)  # B at P_atm: nothing to exhaust


def test_fill_at_full_current_from_atmosphere_is_rated_flow_orifice():
    mdot_max = RHO0 * Q_RATED_M3_S
    ae_max = mdot_max * math.sqrt(AIR.t_supply_k) / (C1 * PS0)
    assert ae_max == pytest.approx(3.0e-6, rel=0.01)  # 3.0 mm^2
    assert 2 * math.sqrt(ae_max / math.pi) == pytest.approx(1.95e-3, rel=0.01)
    ua, _ = orifice_flows_w(ae_max / I_MAX, I_MAX, P_ATM, P_ATM, PS0, AIR)
    assert ua / CPT == pytest.approx(mdot_max, rel=2e-4)
    assert ua / CPT == pytest.approx(5.59e-3, rel=5e-3)
    assert ua == pytest.approx(1650.0, rel=5e-3)


# ------------------------------------------------------------------ §4.3 surfaces

TABLE_P_KPA = (101.325, 200, 300, 400, 500, 600, 700, 790)
TABLE_FILL_15 = (1.000, 0.972, 0.905, 0.797, 0.651, 0.465, 0.239, 0.002)
TABLE_FILL_14 = (1.000, 1.000, 1.000, 1.000, 0.976, 0.874, 0.655)
TABLE_EXH_16 = (0.0, 0.192, 0.370, 0.531, 0.676, 0.803, 0.914, 0.999)
TABLE_EXH_14 = (0.0, 0.25, 0.38, 0.51, 0.63, 0.76, 0.89, 1.0)


@pytest.mark.parametrize("side", ["a", "b"])
def test_surfaces_reproduce_normalised_table(side):
    valve = PARAMS.valves[1]
    h_w = H_A if side == "a" else H_B
    fill = valve.fill_a_w if side == "a" else valve.fill_b_w
    exh = valve.exhaust_a_w if side == "a" else valve.exhaust_b_w
    for p_kpa, f15, e16 in zip(TABLE_P_KPA, TABLE_FILL_15, TABLE_EXH_16):
        p = p_kpa * 1e3
        assert fill_factor_w(fill, p, PS0, PS0) / h_w == pytest.approx(f15, abs=5e-4 + 1e-9)
        assert exhaust_factor_w(exh, p) / h_w == pytest.approx(e16, abs=5e-4 + 1e-9)


def test_orifice_reproduces_normalised_table():
    ts = AIR.t_supply_k
    choked = orifice_mass_flow_kg_s(1e-6, PS0, P_ATM, ts, AIR)
    for p_kpa, f14 in zip(TABLE_P_KPA, TABLE_FILL_14):
        assert orifice_mass_flow_kg_s(1e-6, PS0, p_kpa * 1e3, ts, AIR) / choked == pytest.approx(f14, abs=5e-4 + 1e-9)
    assert orifice_mass_flow_kg_s(1e-6, PS0, 790e3, ts, AIR) / choked < 0.1  # "≈0"
    top = orifice_mass_flow_kg_s(1e-6, PS0, P_ATM, ts, AIR)
    for p_kpa, e14 in zip(TABLE_P_KPA, TABLE_EXH_14):
        ratio = orifice_mass_flow_kg_s(1e-6, p_kpa * 1e3, P_ATM, ts, AIR) / top
        assert ratio == pytest.approx(e14, abs=5e-3 + 1e-9)


def test_surface_coefficients_match_model():
    for valve in PARAMS.valves:
        for fill, exh, h_w in ((valve.fill_a_w, valve.exhaust_a_w, H_A), (valve.fill_b_w, valve.exhaust_b_w, H_B)):
            c = [v / h_w for v in fill]
            e = [v / h_w for v in exh]
            assert c[0] == pytest.approx(0.9886, rel=1e-4)
            assert c[1] == pytest.approx(3.125e-7, rel=5e-4)
            assert c[2] == pytest.approx(-1.976e-12, rel=5e-4)
            assert e[0] == pytest.approx(-0.2144, rel=5e-4)
            assert e[1] == pytest.approx(2.201e-6, rel=5e-4)
            assert e[2] == pytest.approx(-8.414e-13, rel=5e-4)
            # and the closed forms behind them
            assert c[0] == pytest.approx(1.0 / N_F, rel=1e-12)
            assert c[1] == pytest.approx((BETA_F - 1.0) / (PS0 * N_F), rel=1e-12)
            assert c[2] == pytest.approx(-BETA_F / (PS0 * N_F * PS0), rel=1e-12)
    assert N_F == pytest.approx(1.0115, abs=1e-4)


@HYP
@given(
    st.floats(-10.0, 10.0).filter(lambda i: abs(i) > 1e-6),
    st.floats(P_ATM, 8.5e5),
    st.floats(P_ATM, 8.5e5),
    st.floats(6.0e5, 8.5e5),
)
def test_chamber_flows_match_model_equations_in_band(i, pa, pb, ps):
    pa, pb = min(pa, ps), min(pb, ps)
    lo, hi = P_ATM, ps
    s = abs(i) / I_MAX
    ua, ub = chamber_flows_w(VALVE, i, pa, pb, ps, lo, hi)
    if i > 0:
        ea, eb = u_fill_model(H_A, s, pa, ps), -u_exh_model(H_B, s, pb)
    else:
        ea, eb = -u_exh_model(H_A, s, pa), u_fill_model(H_B, s, pb, ps)
    assert ua == pytest.approx(ea, rel=1e-9, abs=1e-9 * H_A)
    assert ub == pytest.approx(eb, rel=1e-9, abs=1e-9 * H_A)


@HYP
@given(
    st.floats(-12.0, 12.0),
    st.floats(0.3 * P_ATM, 1.3 * PS0),
    st.floats(0.3 * P_ATM, 1.3 * PS0),
    st.floats(6.0e5, 8.5e5),
)
def test_chamber_flows_equal_port_factors_times_h(i, pa, pb, ps):
    lo, hi = plant_band_pa(AIR, ps)
    ua, ub = chamber_flows_w(VALVE, i, pa, pb, ps, lo, hi)
    if i == 0.0:
        assert (ua, ub) == (0.0, 0.0)
        return
    h = current_shape(min(abs(i) / VALVE.i_max_ma, 1.0), VALVE.gamma)  # full jet deflection at 10 mA
    fa, fb = port_factors_w(VALVE, i > 0, pa, pb, ps, lo, hi)
    sa, sb = (1.0, -1.0) if i > 0 else (-1.0, 1.0)
    assert ua == pytest.approx(sa * h * fa, rel=1e-12, abs=1e-12 * H_A)
    assert ub == pytest.approx(sb * h * fb, rel=1e-12, abs=1e-12 * H_A)
    # the port factors themselves are the fill/exhaust surfaces at the clamped pressures
    ca, cb = min(max(pa, lo), hi), min(max(pb, lo), hi)
    if i > 0:
        assert fa == pytest.approx(fill_factor_w(VALVE.fill_a_w, ca, ps, PS0), rel=1e-12, abs=1e-12 * H_A)
        assert fb == pytest.approx(exhaust_factor_w(VALVE.exhaust_b_w, cb), rel=1e-12, abs=1e-12 * H_A)
    else:
        assert fa == pytest.approx(exhaust_factor_w(VALVE.exhaust_a_w, ca), rel=1e-12, abs=1e-12 * H_A)
        assert fb == pytest.approx(fill_factor_w(VALVE.fill_b_w, cb, ps, PS0), rel=1e-12, abs=1e-12 * H_A)


def test_flow_saturates_at_full_deflection():
    """Beyond the rated 10 mA the jet is fully deflected: no more flow, and never reversed."""
    for i in (10.0, 12.0, 50.0, 1e3):
        for sign in (1.0, -1.0):
            assert chamber_flows_w(VALVE, sign * i, 3e5, 5e5, PS0, P_ATM, PS0) == chamber_flows_w(
                VALVE, sign * 10.0, 3e5, 5e5, PS0, P_ATM, PS0
            )


def test_chamber_flows_zero_current_zero_flow():
    assert chamber_flows_w(VALVE, 0.0, 3e5, 5e5, PS0, P_ATM, PS0) == (0.0, 0.0)
    assert chamber_flows_w(VALVE, -0.0, 3e5, 5e5, PS0, P_ATM, PS0) == (0.0, 0.0)


@pytest.mark.parametrize("ps", [PS0, 7.0e5])
def test_flow_signs_at_and_beyond_band_edges(ps):
    lo, hi = plant_band_pa(AIR, ps)
    span = ps - P_ATM
    assert hi == pytest.approx(ps + PLANT_EXTENSION * span)
    assert lo == pytest.approx(P_ATM - PLANT_EXTENSION * span)
    assert PLANT_EXTENSION == pytest.approx(0.10)
    mid = 0.5 * (ps + P_ATM)
    tol = 1e-9 * H_A
    for i in (6.0, -6.0):
        fill_a = i > 0

        def fill(p, i=i, fill_a=fill_a):
            ua, ub = chamber_flows_w(VALVE, i, p, mid, ps, lo, hi) if fill_a else chamber_flows_w(VALVE, i, mid, p, ps, lo, hi)
            return ua if fill_a else ub

        def exhaust_into(p, i=i, fill_a=fill_a):  # the exhausting chamber's inflow (negative when venting)
            ua, ub = chamber_flows_w(VALVE, -i, p, mid, ps, lo, hi) if fill_a else chamber_flows_w(VALVE, -i, mid, p, ps, lo, hi)
            return ua if fill_a else ub

        # fill: positive inside, zero at P_s, reverse (negative) just above, clamped beyond +10 %
        assert fill(0.999 * ps) > 0
        assert fill(ps) == pytest.approx(0.0, abs=tol)
        for p in (ps + 1.0, ps + 0.05 * span, hi):
            assert fill(p) < 0
        assert fill(hi + 0.2 * span) == fill(hi)
        assert fill(hi + 1.0) == fill(hi)
        # monotone decreasing through P_s (smooth reversal)
        ps_grid = np.linspace(ps - 0.05 * span, hi, 200)
        assert np.all(np.diff([fill(p) for p in ps_grid]) < 0)
        # exhaust: venting (inflow < 0) inside, zero at P_atm, reverse (inflow > 0) just below
        assert exhaust_into(1.001 * P_ATM) < 0
        assert exhaust_into(P_ATM) == pytest.approx(0.0, abs=tol)
        for p in (P_ATM - 1.0, P_ATM - 0.05 * span, lo):
            assert exhaust_into(p) > 0
        assert exhaust_into(lo - 0.2 * span) == exhaust_into(lo)
        assert exhaust_into(lo - 1.0) == exhaust_into(lo)


def test_current_shape():
    g = VALVE.gamma
    assert g == pytest.approx(GAMMA)
    assert current_shape(0.0, g) == 0.0
    assert current_shape(1.0, g) == pytest.approx(1.0, rel=1e-15)
    s = np.linspace(0.0, 1.0, 1001)
    h = np.array([current_shape(v, g) for v in s])
    assert np.all(np.diff(h) > 0)
    assert np.max(np.abs(h - s)) == pytest.approx(g / 4, rel=1e-6)  # 3.75 % from linear


@HYP
@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 0.99))
def test_current_shape_monotone(s1, s2, g):
    lo_, hi_ = sorted((s1, s2))
    assert current_shape(lo_, g) <= current_shape(hi_, g)
    assert 0.0 <= current_shape(lo_, g) <= 1.0 + 1e-15


# ------------------------------------------------------------------ §4.4 back-solve (§8.4 check 6)


def test_back_solve_round_trip_random_states():
    rng = np.random.default_rng(6)
    n = 0
    worst = 0.0
    for _ in range(1200):
        j = int(rng.integers(0, 3))
        cyl, valve = PARAMS.cylinders[j], PARAMS.valves[j]
        q = cyl.q_a_end_rad + rng.uniform(0.0, 1.0) * cyl.theta_max_rad
        ps = rng.uniform(6.5e5, PS0)
        pa, pb = rng.uniform(P_ATM, ps, size=2)
        i = rng.uniform(1e-3, 10.0) * rng.choice((-1.0, 1.0))
        va, vb = volumes_m3(cyl, q)
        ua, ub = chamber_flows_w(valve, i, pa, pb, ps, P_ATM, ps)
        g = valve_term_g(cyl, K, va, vb, ua, ub)
        i_back = back_solve_current_ma(valve, g, kappa_m3(cyl, K), va, vb, pa, pb, ps)
        worst = max(worst, abs(i_back - i) / abs(i))
        n += 1
    assert n >= 1000
    assert worst <= 1e-12


@HYP
@given(
    st.integers(0, 2),
    st.floats(0.0, 1.0),
    st.floats(P_ATM, PS0),
    st.floats(P_ATM, PS0),
    st.floats(1e-4, 10.0),
    st.booleans(),
)
def test_back_solve_round_trip_hypothesis(j, frac, pa, pb, mag, positive):
    cyl, valve = PARAMS.cylinders[j], PARAMS.valves[j]
    i = mag if positive else -mag
    va, vb = volumes_m3(cyl, cyl.q_a_end_rad + frac * cyl.theta_max_rad)
    ua, ub = chamber_flows_w(valve, i, pa, pb, PS0, P_ATM, PS0)
    g = valve_term_g(cyl, K, va, vb, ua, ub)
    if g == 0.0:  # no authority: P_a = P_s and P_b = P_atm (or the reverse)
        return
    i_back = back_solve_current_ma(valve, g, kappa_m3(cyl, K), va, vb, pa, pb, PS0)
    assert i_back == pytest.approx(i, rel=1e-12)


@pytest.mark.parametrize("j", [0, 1, 2])
def test_back_solve_saturates_beyond_authority(j):
    cyl, valve = PARAMS.cylinders[j], PARAMS.valves[j]
    va, vb = volumes_m3(cyl, cyl.q_a_end_rad + 0.3 * cyl.theta_max_rad)
    pa, pb = 3.5e5, 5.0e5
    kap = kappa_m3(cyl, K)
    g_up = valve_term_g(cyl, K, va, vb, *chamber_flows_w(valve, I_MAX, pa, pb, PS0, P_ATM, PS0))
    g_dn = valve_term_g(cyl, K, va, vb, *chamber_flows_w(valve, -I_MAX, pa, pb, PS0, P_ATM, PS0))
    assert g_up > 0 > g_dn
    for factor in (1.0 + 1e-9, 1.5, 100.0):
        assert back_solve_current_ma(valve, factor * g_up, kap, va, vb, pa, pb, PS0) == I_MAX
        assert back_solve_current_ma(valve, factor * g_dn, kap, va, vb, pa, pb, PS0) == -I_MAX
    assert back_solve_current_ma(valve, g_up, kap, va, vb, pa, pb, PS0) == pytest.approx(I_MAX, rel=1e-12)
    assert back_solve_current_ma(valve, 0.999 * g_up, kap, va, vb, pa, pb, PS0) < I_MAX
    # no authority at all (A at P_s, B at P_atm): saturate in the requested direction
    assert back_solve_current_ma(valve, 1.0, kap, va, vb, PS0, P_ATM, PS0) == I_MAX
    assert back_solve_current_ma(valve, -1.0, kap, va, vb, P_ATM, PS0, PS0) == -I_MAX


def test_back_solve_clips_pressures_to_band():
    cyl = PARAMS.cylinders[0]
    va, vb = volumes_m3(cyl, 0.0)
    kap = kappa_m3(cyl, K)
    inside = back_solve_current_ma(VALVE, 50.0, kap, va, vb, P_ATM, PS0 - 1e5, PS0)
    outside = back_solve_current_ma(VALVE, 50.0, kap, va, vb, P_ATM - 2e4, PS0 - 1e5, PS0)
    assert inside == outside


# ------------------------------------------------------------------ D/A quantiser


def test_dac_codes():
    step = 20.0 / 4095.0
    assert VALVE.dac_step_ma == pytest.approx(step, rel=1e-15)
    assert VALVE.dac_max_code == 2047
    assert dac_quantise_ma(VALVE, 0.0) == 0.0
    assert dac_quantise_ma(VALVE, 0.49 * step) == 0.0
    assert dac_quantise_ma(VALVE, -0.49 * step) == 0.0
    assert dac_quantise_ma(VALVE, 0.51 * step) == pytest.approx(step)
    top = 2047 * step
    assert top == pytest.approx(9.9976, abs=5e-5)
    for i in (top, 9.999, 10.0, 12.0, 1e4):
        assert dac_quantise_ma(VALVE, i) == pytest.approx(top, rel=1e-15)
        assert dac_quantise_ma(VALVE, -i) == pytest.approx(-top, rel=1e-15)
    assert dac_quantise_ma(VALVE, 2046.4 * step) == pytest.approx(2046 * step)


@HYP
@given(st.floats(-9.997, 9.997))
def test_dac_nearest_code(i):
    step = 20.0 / 4095.0
    out = dac_quantise_ma(VALVE, i)
    code = out / step
    assert abs(code - round(code)) < 1e-9
    assert abs(round(code)) <= 2047
    assert abs(out - i) <= 0.5 * step * (1 + 1e-9)
