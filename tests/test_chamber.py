"""Tests of lab.model.chamber: volumes (2)-(3) and the pressure dynamics (6)-(7) of MODEL.md §2.1."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lab.model.chamber import (
    pressure_rate_pa_s,
    pressure_rates_pa_s,
    pulley_angle_rad,
    volume_rate_a_m3_s,
    volumes_m3,
)
from lab.params import load_params

PARAMS = load_params()
CYLS = PARAMS.cylinders
K = PARAMS.air.k

# ROBOT_SPEC.md / MODEL.md §1.3, typed in
AREA = math.pi * 0.0762**2 / 4.0
STROKE = (0.1524, 0.1016, 0.0762)
RADIUS = (0.0322, 0.0322, 0.0142)
Q_A_END = (-2.3666, -0.7924, -2.6831)
Q_B_END = (2.3663, 2.3629, 2.6831)
V0 = 2.5e-5
MID_VOLUME = (3.72e-4, 2.57e-4, 1.99e-4)

HYP = settings(max_examples=200, deadline=None)


@pytest.mark.parametrize("j", [0, 1, 2])
def test_cylinder_geometry_matches_spec(j):
    c = CYLS[j]
    assert c.area_m2 == pytest.approx(4.5604e-3, rel=1e-4)
    assert c.area_m2 == pytest.approx(AREA, rel=1e-12)
    assert c.stroke_m == STROKE[j] and c.pulley_radius_m == RADIUS[j]
    assert c.q_a_end_rad == pytest.approx(Q_A_END[j], abs=1e-4)
    assert c.q_b_end_rad == pytest.approx(Q_B_END[j], abs=1e-4)
    assert c.dead_volume_a_m3 == V0 and c.dead_volume_b_m3 == V0
    assert pulley_angle_rad(c, c.q_a_end_rad) == 0.0
    assert pulley_angle_rad(c, c.q_b_end_rad) == pytest.approx(STROKE[j] / RADIUS[j], rel=1e-12)


@pytest.mark.parametrize("j", [0, 1, 2])
def test_volumes_at_stroke_ends_and_mid_stroke(j):
    c = CYLS[j]
    full = AREA * STROKE[j]
    va, vb = volumes_m3(c, c.q_a_end_rad)
    assert va == pytest.approx(V0, rel=1e-12)
    assert vb == pytest.approx(full + V0, rel=1e-12)
    va, vb = volumes_m3(c, c.q_b_end_rad)
    assert va == pytest.approx(full + V0, rel=1e-12)
    assert vb == pytest.approx(V0, rel=1e-9)
    va, vb = volumes_m3(c, c.q_a_end_rad + 0.5 * c.theta_max_rad)
    assert va == pytest.approx(vb, rel=1e-12)
    assert va == pytest.approx(MID_VOLUME[j], abs=5e-7)  # MODEL.md §1.3, 3 significant figures
    # (2): V_a = A r theta + V_a0 at an arbitrary angle
    theta = 0.37 * STROKE[j] / RADIUS[j]
    va, vb = volumes_m3(c, c.q_a_end_rad + theta)
    assert va == pytest.approx(AREA * RADIUS[j] * theta + V0, rel=1e-12)
    assert vb == pytest.approx(AREA * (STROKE[j] - RADIUS[j] * theta) + V0, rel=1e-12)


@HYP
@given(st.integers(0, 2), st.floats(-0.05, 1.05), st.floats(-10.0, 10.0).filter(lambda v: v == 0.0 or abs(v) > 1e-100))
def test_volume_sum_constant_and_rates_opposite(j, frac, qd):
    c = CYLS[j]
    q = c.q_a_end_rad + frac * c.theta_max_rad
    va, vb = volumes_m3(c, q)
    assert va + vb == pytest.approx(AREA * STROKE[j] + 2 * V0, rel=1e-12)
    dva = volume_rate_a_m3_s(c, qd)
    assert dva == pytest.approx(AREA * RADIUS[j] * qd, rel=1e-12, abs=1e-300)
    # dV_a/dt = -dV_b/dt: central difference of the volumes along q(t) = q + qd t
    dt = 1e-6
    va1, vb1 = volumes_m3(c, q + qd * dt)
    va0, vb0 = volumes_m3(c, q - qd * dt)
    scale = AREA * RADIUS[j] * 10.0
    assert (va1 - va0) / (2 * dt) == pytest.approx(dva, abs=1e-7 * scale)
    assert (vb1 - vb0) / (2 * dt) == pytest.approx(-dva, abs=1e-7 * scale)


@HYP
@given(
    st.floats(5e-5, 1e-3),
    st.floats(5e-5, 1e-3),
    st.floats(-1e-3, 1e-3),
    st.floats(-3000.0, 3000.0),
    st.floats(-3000.0, 3000.0),
    st.floats(5e4, 9e5),
    st.floats(5e4, 9e5),
)
def test_pressure_rates_are_equations_6_7(va, vb, dva, ua, ub, pa, pb):
    dpa, dpb = pressure_rates_pa_s(K, va, vb, dva, ua, ub, pa, pb)
    e6 = (K - 1.0) / va * ua - K * pa * dva / va
    e7 = (K - 1.0) / vb * ub + K * pb * dva / vb
    scale_a = (K - 1.0) * abs(ua) / va + K * abs(pa * dva) / va
    scale_b = (K - 1.0) * abs(ub) / vb + K * abs(pb * dva) / vb
    assert dpa == pytest.approx(e6, rel=1e-12, abs=1e-12 * scale_a + 1e-280)
    assert dpb == pytest.approx(e7, rel=1e-12, abs=1e-12 * scale_b + 1e-280)
    # the single-chamber form with dV_b = -dV_a
    assert pressure_rate_pa_s(K, va, dva, ua, pa) == pytest.approx(dpa, rel=1e-12, abs=1e-12 * scale_a + 1e-280)
    assert pressure_rate_pa_s(K, vb, -dva, ub, pb) == pytest.approx(dpb, rel=1e-12, abs=1e-12 * scale_b + 1e-280)


def test_pressure_rate_signs():
    # filling a fixed volume raises P; compressing (dV < 0) a closed chamber raises P
    assert pressure_rate_pa_s(K, 3e-4, 0.0, 100.0, 3e5) > 0
    assert pressure_rate_pa_s(K, 3e-4, -1e-4, 0.0, 3e5) > 0
    assert pressure_rate_pa_s(K, 3e-4, 1e-4, 0.0, 3e5) < 0
    # fixed V: dP/dt = (k-1) u / V, the basis of the E1 identification
    assert pressure_rate_pa_s(K, 7.2e-4, 0.0, 1650.0, 1e5) == pytest.approx(0.4 * 1650.0 / 7.2e-4, rel=1e-12)


def test_closed_chamber_polytropic_invariant():
    """u = 0: d(P V^k)/dt = V^k (dP/dt + k P dV/dt / V) = 0."""
    rng = np.random.default_rng(3)
    for _ in range(100):
        v, dv, p = rng.uniform(5e-5, 1e-3), rng.uniform(-1e-3, 1e-3), rng.uniform(1e5, 8e5)
        dp = pressure_rate_pa_s(K, v, dv, 0.0, p)
        assert dp * v == pytest.approx(-K * p * dv, rel=1e-12)
