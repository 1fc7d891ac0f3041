"""Level 2 of the hierarchy (MODEL.md §5.4-5.5): computed torque (28) and Slotine-Li (33).

The laws are checked against inverse dynamics computed independently (Pinocchio's RNEA), and
their closed loops on the rigid body (ArmModel.forward_dynamics, tau = tau_d, e_tau = 0) are
integrated and compared with what the spec derives: e'' + K_v e' + K_p e = 0 for (28), with
its critically damped closed form, and M s' + (C + K_D) s = 0 for (33), so that
V = 1/2 s^T M s obeys dV/dt = -s^T K_D s (M' - 2C skew-symmetric).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from lab.control.tracking import ComputedTorque, ComputedTorqueGains, SlotineLi, SlotineLiGains
from lab.model.arm import ArmModel

RNG = np.random.default_rng(12)


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel()


def inverse_dynamics(arm: ArmModel, q, qd, qdd) -> np.ndarray:
    """M qdd + C qd + G by the recursive Newton-Euler algorithm (independent of crba/coriolis)."""
    return pin.rnea(arm.model, arm.model.createData(), np.asarray(q, float), np.asarray(qd, float), np.asarray(qdd, float))


def random_states(n: int):
    for _ in range(n):
        q = RNG.uniform([-2.0, -0.5, -2.4], [2.0, 2.0, 2.4])
        yield q, RNG.normal(0.0, 1.5, 3), RNG.normal(0.0, 5.0, 3)


def sine_reference(t: float):
    """A smooth joint reference: q0 + A sin(w t) per joint (position, velocity, acceleration)."""
    q0 = np.radians([10.0, 30.0, -90.0])
    amp = np.array([0.6, 0.4, 0.8])
    w = np.array([2.0, 3.0, 4.0])
    return q0 + amp * np.sin(w * t), amp * w * np.cos(w * t), -amp * w * w * np.sin(w * t)


def rk4(f, y0: np.ndarray, t_end: float, h: float):
    """Classical RK4; returns the times and the states (rows)."""
    n = int(round(t_end / h))
    ys = [np.asarray(y0, float)]
    y, t = ys[0], 0.0
    for _ in range(n):
        k1 = f(t, y)
        k2 = f(t + h / 2, y + h / 2 * k1)
        k3 = f(t + h / 2, y + h / 2 * k2)
        k4 = f(t + h, y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
        ys.append(y)
    return np.arange(n + 1) * h, np.array(ys)


# -------------------------------------------------------------------- the laws at zero error


def test_computed_torque_at_zero_error_is_inverse_dynamics(arm):
    ct = ComputedTorque(arm)
    for q, qd, qdd in random_states(20):
        want = inverse_dynamics(arm, q, qd, qdd)
        got = ct.torque_ref(q, qd, q, qd, qdd)
        assert np.allclose(got, want, rtol=1e-10, atol=1e-9)
        alt = arm.mass_matrix(q) @ qdd + arm.coriolis_matrix(q, qd) @ qd + arm.gravity(q)
        assert np.allclose(got, alt, rtol=1e-10, atol=1e-9)


def test_slotine_li_at_zero_error_is_inverse_dynamics(arm):
    sl = SlotineLi(arm)
    for q, qd, qdd in random_states(20):
        want = arm.mass_matrix(q) @ qdd + arm.coriolis_matrix(q, qd) @ qd + arm.gravity(q)
        got = sl.torque_ref(q, qd, q, qd, qdd)
        assert np.allclose(got, want, rtol=1e-10, atol=1e-9)
        assert np.allclose(got, inverse_dynamics(arm, q, qd, qdd), rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("law", [ComputedTorque, SlotineLi])
def test_at_rest_on_the_reference_only_gravity(arm, law):
    ctrl = law(arm)
    zero = np.zeros(3)
    for q, _, _ in random_states(10):
        assert np.allclose(ctrl.torque_ref(q, zero, q, zero, zero), arm.gravity(q), rtol=1e-12, atol=1e-10)


def test_computed_torque_gains_critically_damped(arm):
    ct = ComputedTorque(arm, ComputedTorqueGains((10.0, 12.0, 15.0)))
    assert np.allclose(ct.kp, [100.0, 144.0, 225.0]) and np.allclose(ct.kv, [20.0, 24.0, 30.0])
    assert np.allclose(ct.kv**2, 4.0 * ct.kp)  # double pole at -omega


def test_slotine_li_error_terms(arm):
    """Off the reference, tau_d - (M qdd_d + C qd_d + G evaluated with qd_r) is the -K_D s part."""
    g = SlotineLiGains(8.0, (8.0, 15.0, 4.0))
    sl = SlotineLi(arm, g)
    q_d, qd_d, qdd_d = sine_reference(0.3)
    q = q_d + np.array([0.02, -0.01, 0.03])
    qd = qd_d + np.array([0.1, 0.05, -0.2])
    lam = 8.0
    qt, qtd = q - q_d, qd - qd_d
    qd_r, qdd_r, s = qd_d - lam * qt, qdd_d - lam * qtd, qtd + lam * qt
    want = arm.mass_matrix(q) @ qdd_r + arm.coriolis_matrix(q, qd) @ qd_r + arm.gravity(q) - np.array([8.0, 15.0, 4.0]) * s
    assert np.allclose(sl.torque_ref(q, qd, q_d, qd_d, qdd_d), want, rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("law", [ComputedTorqueGains, SlotineLiGains])
def test_negative_gains_rejected(arm, law):
    with pytest.raises(ValueError):
        (ComputedTorque if law is ComputedTorqueGains else SlotineLi)(arm, law(-1.0))


# -------------------------------------------------------------------- closed loops


def test_computed_torque_error_dynamics_match_closed_form(arm):
    """tau = tau_d of (28) on the rigid body: each joint's error is critically damped, (29)."""
    omega = np.array([10.0, 12.0, 15.0])
    ct = ComputedTorque(arm, ComputedTorqueGains(tuple(omega)))
    e0 = np.array([0.05, -0.03, 0.04])
    ed0 = np.array([0.1, 0.0, -0.2])
    q_d0, qd_d0, _ = sine_reference(0.0)

    def f(t, y):
        q, qd = y[:3], y[3:]
        tau = ct.torque_ref(q, qd, *sine_reference(t))
        return np.concatenate([qd, arm.forward_dynamics(q, qd, tau)])

    ts, ys = rk4(f, np.concatenate([q_d0 + e0, qd_d0 + ed0]), 1.0, 1e-3)
    ref = np.array([sine_reference(t)[0] for t in ts])
    e = ys[:, :3] - ref
    closed = (e0 + (ed0 + omega * e0) * ts[:, None]) * np.exp(-omega * ts[:, None])
    assert np.max(np.abs(e - closed)) < 1e-8
    # and the error really decays (the reference keeps moving all the while)
    assert np.all(np.abs(e[-1]) < 1e-3 * np.abs(e0).max())


def test_slotine_li_lyapunov_function_decreases(arm):
    """tau = tau_d of (33): V = 1/2 s^T M s decreases, with dV/dt = -s^T K_D s exactly."""
    lam = 8.0
    kd = np.array([8.0, 15.0, 4.0])
    sl = SlotineLi(arm, SlotineLiGains(lam, tuple(kd)))
    q_d0, qd_d0, _ = sine_reference(0.0)
    y0 = np.concatenate([q_d0 + np.array([0.05, -0.04, 0.06]), qd_d0 + np.array([0.5, -0.3, 0.8])])

    def f(t, y):
        q, qd = y[:3], y[3:]
        tau = sl.torque_ref(q, qd, *sine_reference(t))
        return np.concatenate([qd, arm.forward_dynamics(q, qd, tau)])

    ts, ys = rk4(f, y0, 1.5, 1e-3)
    v, dissipation, qt_norm = [], [], []
    for t, y in zip(ts, ys):
        q_d, qd_d, _ = sine_reference(t)
        qt, qtd = y[:3] - q_d, y[3:] - qd_d
        s = qtd + lam * qt
        v.append(0.5 * s @ arm.mass_matrix(y[:3]) @ s)
        dissipation.append(s @ (kd * s))
        qt_norm.append(np.linalg.norm(qt))
    v, dissipation = np.array(v), np.array(dissipation)
    assert v[0] > 0.0
    assert np.all(np.diff(v) < 0.0)  # strictly decreasing
    # V(t) - V(0) = -int s^T K_D s dt (trapezoid on the 1 ms grid)
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (dissipation[1:] + dissipation[:-1]) * np.diff(ts))])
    assert np.max(np.abs((v - v[0]) + integral)) < 1e-3 * v[0]  # trapezoid error ~1e-4
    # V is bounded by the slowest rate min(K_D / M) of the sliding surface
    assert v[-1] < 1e-3 * v[0]
    assert qt_norm[-1] < 1e-2 * qt_norm[0]


def test_skew_symmetry_used_by_slotine_li(arm):
    """v^T (M' - 2C) v = 0, M' by central differences along qd (MODEL.md §8.4, 8)."""
    for q, qd, _ in random_states(10):
        h = 1e-6
        mdot = (arm.mass_matrix(q + h * qd) - arm.mass_matrix(q - h * qd)) / (2 * h)
        n = mdot - 2.0 * arm.coriolis_matrix(q, qd)
        assert np.allclose(n, -n.T, atol=1e-6 * max(1.0, float(np.abs(mdot).max())))
        v = RNG.normal(size=3)
        assert abs(v @ n @ v) < 1e-6 * max(1.0, math.fsum(abs(x) for x in mdot.ravel()))
