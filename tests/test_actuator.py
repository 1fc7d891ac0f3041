"""Tests of lab.model.actuator: torque (8), the power identity and the f/g split (9)-(12)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lab.model.actuator import air_stiffness_nm_per_rad, kappa_m3, motion_term_f, torque_nm, valve_term_g
from lab.model.chamber import pressure_rates_pa_s, volume_rate_a_m3_s, volumes_m3
from lab.params import load_params

PARAMS = load_params()
CYLS = PARAMS.cylinders
K = PARAMS.air.k
P_ATM, PS0 = PARAMS.air.p_atm_pa, PARAMS.air.p_supply_pa
AREA = math.pi * 0.0762**2 / 4.0

HYP = settings(max_examples=300, deadline=None)

state = st.tuples(
    st.integers(0, 2),
    st.floats(0.0, 1.0),  # stroke fraction
    st.floats(-5.0, 5.0).filter(lambda v: v == 0.0 or abs(v) > 1e-100),  # qd [rad/s]
    st.floats(0.8 * P_ATM, 1.1 * PS0),
    st.floats(0.8 * P_ATM, 1.1 * PS0),
)


def test_torque_sign_and_capacity():
    for j, cap in enumerate((101.2, 101.2, 44.7)):
        c = CYLS[j]
        assert torque_nm(c, PS0, P_ATM) == pytest.approx(cap, rel=2e-3)  # MODEL.md §1.3 torque capacity
        assert torque_nm(c, P_ATM, PS0) == pytest.approx(-cap, rel=2e-3)
        assert torque_nm(c, 4e5, 4e5) == 0.0
    # A * 689.5 kPa = 3144 N (MODEL.md §1.2)
    assert AREA * 689.5e3 == pytest.approx(3144.0, rel=1e-3)


@HYP
@given(state)
def test_power_identity(s):
    """tau qd = P_a dV_a/dt + P_b dV_b/dt (MODEL.md §3, §8.4 check 3)."""
    j, frac, qd, pa, pb = s
    c = CYLS[j]
    dva = volume_rate_a_m3_s(c, qd)
    lhs = torque_nm(c, pa, pb) * qd
    rhs = pa * dva + pb * (-dva)
    scale = abs(pa * dva) + abs(pb * dva)
    assert lhs == pytest.approx(rhs, rel=1e-12, abs=1e-12 * scale + 1e-280)


@HYP
@given(state, st.floats(-2000.0, 2000.0), st.floats(-2000.0, 2000.0))
def test_torque_rate_is_f_plus_g(s, ua, ub):
    """r A (dP_a/dt - dP_b/dt) from (6)-(7) equals f (12) + g (11)."""
    j, frac, qd, pa, pb = s
    c = CYLS[j]
    va, vb = volumes_m3(c, c.q_a_end_rad + frac * c.theta_max_rad)
    dva = volume_rate_a_m3_s(c, qd)
    dpa, dpb = pressure_rates_pa_s(K, va, vb, dva, ua, ub, pa, pb)
    ra = c.pulley_radius_m * c.area_m2
    dtau = ra * (dpa - dpb)
    f = motion_term_f(c, K, va, vb, qd, pa, pb)
    g = valve_term_g(c, K, va, vb, ua, ub)
    # (12) and (11) as MODEL.md writes them
    assert f == pytest.approx(-K * ra * ra * qd * (pa / va + pb / vb), rel=1e-12, abs=1e-300)
    assert g == pytest.approx((K - 1.0) * ra * (ua / va - ub / vb), rel=1e-12, abs=1e-9)
    assert kappa_m3(c, K) == pytest.approx((K - 1.0) * ra, rel=1e-15)
    scale = abs(f) + (K - 1.0) * ra * (abs(ua) / va + abs(ub) / vb)
    assert dtau == pytest.approx(f + g, rel=1e-11, abs=1e-11 * scale + 1e-280)


def test_motion_term_is_minus_air_stiffness_times_velocity():
    c = CYLS[1]
    va, vb = volumes_m3(c, 0.3)
    kair = air_stiffness_nm_per_rad(c, K, va, vb, 4e5, 5e5)
    assert motion_term_f(c, K, va, vb, 0.0, 4e5, 5e5) == 0.0
    assert motion_term_f(c, K, va, vb, 0.7, 4e5, 5e5) == pytest.approx(-kair * 0.7, rel=1e-15)
    # k_air is the stiffness of the closed chambers: d tau/d theta of the isentropic spring
    dq = 1e-6
    tau = []
    for sgn in (-1.0, 1.0):
        va1, vb1 = volumes_m3(c, 0.3 + sgn * dq)
        tau.append(torque_nm(c, 4e5 * (va / va1) ** K, 5e5 * (vb / vb1) ** K))
    assert -(tau[1] - tau[0]) / (2 * dq) == pytest.approx(kair, rel=1e-6)


@pytest.mark.parametrize("j, expected", [(0, 73.0), (1, 106.0), (2, 27.0)])
def test_air_stiffness_mid_stroke_450_kpa(j, expected):
    """MODEL.md §3: 73, 106 and 27 N m/rad at mid-stroke and 450 kPa."""
    c = CYLS[j]
    va, vb = volumes_m3(c, c.q_a_end_rad + 0.5 * c.theta_max_rad)
    kair = air_stiffness_nm_per_rad(c, K, va, vb, 450e3, 450e3)
    assert kair == pytest.approx(expected, rel=0.02)


def test_air_stiffness_grows_towards_stroke_ends():
    c = CYLS[0]
    ks = [
        air_stiffness_nm_per_rad(c, K, *volumes_m3(c, c.q_a_end_rad + f * c.theta_max_rad), 450e3, 450e3)
        for f in np.linspace(0.02, 0.5, 10)
    ]
    assert np.all(np.diff(ks) < 0)
