"""Hybrid position/force control (36)-(37) and the pressure-based tip-force estimate (MODEL.md §5.6).

Static checks (§8.4 check 10): on a frictionless, static contact the estimate J^-T (tau - G)
is the contact force, and the controller at rest on its reference asks for exactly
G + J^T (0, 0, -F_n). Capacity: with |tau_j| <= r_j A (P_s - P_atm), the weakest point of
E4's circle allows about 230 N, so F_n = 220 N fits everywhere. E4 on the bench plant: the
F/T sensor's mean normal force is within 10 % of F_n and the estimate from the logged
pressures within 10 N RMS of the sensor.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from lab.control.hybrid import HybridForce, HybridGains, estimate_tip_force_n, pressure_force_estimate
from lab.control.references import TableCircle
from lab.control.torque import VELOCITY_STATE
from lab.model.actuator import torque_nm
from lab.model.arm import ArmModel
from lab.params import load_params
from lab.reproduce import measured_torques
from lab.sim.experiments import PLANTS, balanced_pressures, make_plant, make_simulator
from lab.sim.motion_experiments import HybridSettings, run_hybrid_force
from lab.sim.plant import TableContact

ELBOW_UP = [0.0, math.radians(20.0), math.radians(-100.0)]


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel()


def circle_points(n: int = 36):
    c = TableCircle()
    for k in range(n):
        phi = 2.0 * math.pi * k / n
        yield [c.center_m[0] + c.radius_m * math.cos(phi), c.center_m[1] + c.radius_m * math.sin(phi), c.plane_z_m]


# ---------------------------------------------------------------------- statics


def test_circle_start_is_the_elbow_up_pose_of_e4(arm):
    q = arm.tip_inverse_kinematics(TableCircle().start_m(), ELBOW_UP)
    assert np.allclose(arm.tip_position(q), [0.52, 0.0, 0.0], atol=1e-10)
    # MODEL.md §6 E4: elbow up, q2 about 19 deg, q3 in -98..-123 deg
    assert abs(math.degrees(q[1]) - 19.0) < 1.5
    assert -124.0 <= math.degrees(q[2]) <= -97.0


@pytest.mark.parametrize("force", [0.0, 50.0, 220.0])
def test_estimate_inverts_the_static_balance(arm, force):
    """tau = G + J^T f from the pressures -> the estimate returns f, wherever on the circle."""
    params = load_params()
    q_guess = ELBOW_UP
    for x in list(circle_points(8)):
        q = arm.tip_inverse_kinematics(x, q_guess)
        q_guess = q
        f = np.array([0.0, 0.0, -force])
        tau = arm.gravity(q) + arm.tip_jacobian(q).T @ f
        p0 = 4.5e5
        pa, pb = [], []
        for j, cyl in enumerate(params.cylinders):
            ra = cyl.pulley_radius_m * cyl.area_m2
            pa.append(p0 + tau[j] / (2 * ra))
            pb.append(p0 - tau[j] / (2 * ra))
        tau_hat = [torque_nm(params.cylinders[j], pa[j], pb[j]) for j in range(3)]
        f_hat = estimate_tip_force_n(arm, q, np.zeros(3), tau_hat)
        assert np.allclose(f_hat, f, atol=1e-8)


def test_static_contact_in_the_plant(arm):
    """A real static contact: tip pressed F/k_e into a frictionless table, pressures giving
    G + J^T f, zero current. The state is an equilibrium, the table pushes back with F, and
    the estimate from the chamber pressures equals the contact force to solver precision."""
    force = 120.0
    table = TableContact(friction_coeff=0.0)
    ps = replace(PLANTS["ideal"], sensor_noise=False)
    plant = make_plant(ps, (), table=table)
    q = arm.tip_inverse_kinematics([0.52, 0.0, -force / table.stiffness_n_m], ELBOW_UP)
    f = np.array([0.0, 0.0, -force])  # on the table, by the tip
    tau = arm.gravity(q) + arm.tip_jacobian(q).T @ f
    x0 = plant.initial_state(q, *balanced_pressures(plant, q, tau))
    assert np.allclose(-plant.tip_force_n(q, np.zeros(3)), f, atol=1e-9)
    dx = plant.derivative(0.0, x0, [0.0, 0.0, 0.0])
    # qdd at the 1e-9 level: an unbalanced 1 N at the tip would give ~1e-1 rad/s^2
    assert np.max(np.abs(dx[:12])) < 1e-8
    result = make_simulator(plant, ps, seed=0).run(x0, 0.3, lambda m: ([0.0, 0.0, 0.0], []))
    params = plant.params
    for x in result.states[::30]:
        tau_hat = [torque_nm(params.cylinders[j], x[6 + j], x[9 + j]) for j in range(3)]
        f_true = -plant.tip_force_n(x[0:3], x[3:6])
        f_hat = estimate_tip_force_n(arm, x[0:3], x[3:6], tau_hat)
        assert np.allclose(f_hat, f_true, atol=1e-6)
        assert np.allclose(f_true, f, atol=1e-6)
    # from the logged (measured, noise-free) signals: only the encoder quantisation remains
    c = result.columns
    tau_log = measured_torques(c)
    for k in range(0, len(c["t"]), 30):
        qk = [c["q1"][k], c["q2"][k], c["q3"][k]]
        f_hat = estimate_tip_force_n(arm, qk, np.zeros(3), tau_log[k])
        assert np.allclose(f_hat, [c["fx"][k], c["fy"][k], c["fz"][k]], atol=1e-2)


def test_controller_at_rest_on_the_reference_is_gravity_plus_jt_f(arm):
    ctrl = HybridForce(arm)
    q_guess = ELBOW_UP
    for x in circle_points(12):
        q = arm.tip_inverse_kinematics(x, q_guess)
        q_guess = q
        for fn in (0.0, 50.0, 220.0):
            tau = ctrl.torque_ref(q, np.zeros(3), arm.tip_position(q), np.zeros(3), np.zeros(3), fn)
            want = arm.gravity(q) + arm.tip_jacobian(q).T @ np.array([0.0, 0.0, -fn])
            assert np.allclose(tau, want, rtol=1e-12, atol=1e-9)


def test_controller_acceleration_in_the_plane_and_none_along_z(arm):
    """With tau = tau_d of (36) and no contact, the tip accelerates by a = (a_x, a_y, 0) of (37)."""
    g = HybridGains(900.0, 60.0)
    ctrl = HybridForce(arm, g)
    q = arm.tip_inverse_kinematics([0.45, 0.05, 0.0], ELBOW_UP)
    qd = np.array([0.3, -0.2, 0.4])
    x_d = arm.tip_position(q) + np.array([0.01, -0.02, 0.03])
    xd_d, xdd_d = np.array([0.1, 0.05, 0.2]), np.array([0.5, -0.3, 1.0])
    tau = ctrl.torque_ref(q, qd, x_d, xd_d, xdd_d, 0.0)
    qdd = arm.forward_dynamics(q, qd, tau)
    xdd = arm.tip_jacobian(q) @ qdd + arm.tip_jacobian_dot_qd(q, qd)
    xd = arm.tip_jacobian(q) @ qd
    a = xdd_d + g.kv_per_s * (xd_d - xd) + g.kp_per_s2 * (x_d - arm.tip_position(q))
    assert np.allclose(xdd[:2], a[:2], rtol=1e-9, atol=1e-9)
    assert abs(xdd[2]) < 1e-9


def test_220_n_inside_the_torque_limits_on_the_whole_circle(arm):
    params = load_params()
    air = params.air
    cap = np.array([c.pulley_radius_m * c.area_m2 * (air.p_supply_pa - air.p_atm_pa) for c in params.cylinders])
    largest = []
    q_guess = ELBOW_UP
    for x in circle_points(36):
        q = arm.tip_inverse_kinematics(x, q_guess)
        q_guess = q
        g = arm.gravity(q)
        a = -arm.tip_jacobian(q)[2]  # d tau / d F for f = (0, 0, -F)
        bounds = []
        for j in range(3):
            if a[j] > 1e-12:
                bounds.append((cap[j] - g[j]) / a[j])
            elif a[j] < -1e-12:
                bounds.append((cap[j] + g[j]) / -a[j])
        f_max = min(bounds)
        tau = g + a * f_max
        assert np.max(np.abs(tau) - cap) == pytest.approx(0.0, abs=1e-9)  # one joint exactly at its limit
        largest.append(f_max)
    assert min(largest) >= 220.0
    assert min(largest) == pytest.approx(230.0, abs=5.0)  # MODEL.md §8.4 check 10: "minimum capacity 230 N"


# ---------------------------------------------------------------------- E4 on the bench


@pytest.fixture(scope="module")
def bench_run():
    result, meta = run_hybrid_force(HybridSettings(force_n=50.0, laps=0.5), PLANTS["bench"])
    return result.columns, meta


def test_bench_run_columns(bench_run):
    c, meta = bench_run
    circle = TableCircle(force_n=50.0, laps=0.5)
    assert len(c["t"]) == round(circle.duration_s * meta["sample_rate_hz"])
    for name in ("fx", "fy", "fz", "x_ref", "y_ref", "z_ref", "fz_ref", "tau_ref1", "tau_ref2", "tau_ref3"):
        assert name in c and np.all(np.isfinite(c[name])), name
    after = c["t"] >= circle.force_ramp_s
    assert np.all(c["fz_ref"][after] == -50.0)
    assert c["fz_ref"][0] == 0.0
    assert np.all(c["z_ref"] == 0.0)
    assert np.allclose(np.hypot(c["x_ref"] - 0.42, c["y_ref"]), 0.10, atol=1e-12)
    assert meta["contact"] == {"plane_z_m": 0.0, "normal": [0.0, 0.0, 1.0]}


def test_bench_sensor_force_near_the_command(bench_run):
    c, _ = bench_run
    sel = c["t"] >= 2.0
    sensor = -c["fz"][sel]
    assert abs(np.mean(sensor) - 50.0) <= 5.0
    assert np.all(sensor > 0.0)  # the tip never leaves the table


def test_bench_pressure_estimate_near_the_sensor(bench_run, arm):
    c, meta = bench_run
    q = np.stack([c["q1"], c["q2"], c["q3"]], axis=1)
    qd = np.vstack([np.zeros(3), np.diff(q, axis=0) * meta["sample_rate_hz"]])
    tau = measured_torques(c)
    sel = np.flatnonzero(c["t"] >= 2.0)
    f_hat = np.array([estimate_tip_force_n(arm, q[k], qd[k], tau[k]) for k in sel])
    err = f_hat[:, 2] - c["fz"][sel]
    assert float(np.sqrt(np.mean(err**2))) <= 10.0


def test_bench_tracks_the_circle(bench_run, arm):
    """In-plane tracking against table friction: well under the 3-10 cm the low gains gave."""
    c, _ = bench_run
    sel = np.flatnonzero(c["t"] >= 2.0)
    tip = np.array([arm.tip_position([c["q1"][k], c["q2"][k], c["q3"][k]]) for k in sel])
    xy = np.hypot(tip[:, 0] - c["x_ref"][sel], tip[:, 1] - c["y_ref"][sel])
    assert float(np.sqrt(np.mean(xy**2))) < 0.03
    # the tip stays on the table: the penetration is F / k_e, well under a millimetre
    assert np.max(np.abs(tip[:, 2])) < 1e-3


def test_the_compiled_estimate_equals_pinocchios_at_random_states(arm):
    """F_hat = J^-T (tau - C qd - G) of the compiled core against Pinocchio's J, C qd + G and
    numpy's solve, at random elbow-up states and torques; the dashboard's per-row form (encoder
    velocity + r A (P_a - P_b)) gives the same as the two steps done by hand."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = np.array(ELBOW_UP) + rng.uniform(-0.4, 0.4, 3)
        qd, tau = rng.uniform(-1.5, 1.5, 3), rng.uniform(-30.0, 30.0, 3)
        oracle = np.linalg.solve(arm.tip_jacobian(q).T, tau - arm.nonlinear_effects(q, qd))
        np.testing.assert_allclose(estimate_tip_force_n(arm, q, qd, tau), oracle, rtol=1e-9, atol=1e-9)
    params = load_params()
    ra = np.array([c.pulley_radius_m * c.area_m2 for c in params.cylinders])
    velocity, est = np.zeros(VELOCITY_STATE), np.zeros(3)
    q0, q1 = np.array(ELBOW_UP), np.array(ELBOW_UP) + [0.002, -0.001, 0.003]
    pa, pb = rng.uniform(2e5, 7e5, 3), rng.uniform(2e5, 7e5, 3)
    pressure_force_estimate(arm.coefficients, ra, velocity, 0.0, q0, pa, pb, est)
    pressure_force_estimate(arm.coefficients, ra, velocity, 0.002, q1, pa, pb, est)
    by_hand = estimate_tip_force_n(arm, q1, (q1 - q0) / 0.002, ra * (pa - pb))
    np.testing.assert_allclose(est, by_hand, rtol=1e-9, atol=1e-9)
