"""Tests of the plant (lab.sim.plant), its effects and the tick loop against MODEL.md §8.4's sanity
checks, the §8.3 pressure invariant, divergence handling, locked joints and the table contact."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest

from lab.control.torque import NonlinearGains, NonlinearTorque
from lab.errors import SimulationDiverged
from lab.model.actuator import torque_nm
from lab.model.arm import ArmModel
from lab.model.chamber import volume_rate_a_m3_s, volumes_m3
from lab.model.valve import chamber_flows_w, current_shape, plant_band_pa
from lab.params import load_params
from lab.sim.effects import Friction, Signals, ValveDynamics
from lab.sim.experiments import (
    PlantSettings,
    TorqueSineSettings,
    ValveTestSettings,
    make_plant,
    mid_stroke_q,
    run_torque_sine,
    run_valve_test,
)
from lab.sim.plant import Plant, PlantOptions, TableContact, rk4_step
from lab.sim.sensors import Sensors
from lab.sim.simulator import Simulator

PARAMS = load_params()
AIR = PARAMS.air
K = AIR.k
P_ATM, PS0 = AIR.p_atm_pa, AIR.p_supply_pa
ARM = ArmModel()
ZERO = [0.0, 0.0, 0.0]


def _plant(**options) -> Plant:
    return Plant(PARAMS, ARM, PlantOptions(**options))


def _balanced_pressures(q, p_mean=0.55 * PS0, extra_tau=(0.0, 0.0, 0.0)):
    """Chamber pressures whose torque r A (P_a - P_b) equals G(q) + extra_tau."""
    tau = ARM.gravity(q) + np.asarray(extra_tau)
    pa, pb = [], []
    for j, c in enumerate(PARAMS.cylinders):
        dp = tau[j] / (c.pulley_radius_m * c.area_m2)
        pa.append(p_mean + 0.5 * dp)
        pb.append(p_mean - 0.5 * dp)
    return pa, pb


def _rk4_augmented(f, t, y, h, n):
    for _ in range(n):
        k1 = f(t, y)
        k2 = f(t + 0.5 * h, y + 0.5 * h * k1)
        k3 = f(t + 0.5 * h, y + 0.5 * h * k2)
        k4 = f(t + h, y + h * k3)
        y = y + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
        t += h
    return t, y


def _chamber_energies(x):
    """P V / (k-1) of the six chambers [J], ordered a1, b1, a2, b2, a3, b3."""
    out = []
    for j, c in enumerate(PARAMS.cylinders):
        va, vb = volumes_m3(c, x[j])
        out += [x[6 + j] * va / (K - 1.0), x[9 + j] * vb / (K - 1.0)]
    return np.array(out)


def _in_stroke(x):
    return all(c.q_a_end_rad < x[j] < c.q_b_end_rad for j, c in enumerate(PARAMS.cylinders))


# ------------------------------------------------------------------ §8.4 check 1


def test_isentropic_closed_chambers_free_motion():
    """i = 0, nothing locked: the arm swings on its air springs and P V^k stays constant."""
    plant = _plant()
    q0 = [0.2, 0.3, -1.2]
    pa, pb = [5.0e5, 4.0e5, 4.0e5], [4.0e5, 4.0e5, 4.0e5]  # unbalanced: J1 pushed, J2/J3 sag
    x = plant.initial_state(q0, pa, pb, qd_rad_s=(0.5, -0.3, 0.8))

    def invariants(x):
        out = []
        for j, c in enumerate(PARAMS.cylinders):
            va, vb = volumes_m3(c, x[j])
            out += [x[6 + j] * va**K, x[9 + j] * vb**K]
        return np.array(out)

    inv0 = invariants(x)
    vols0 = np.array([volumes_m3(c, q0[j])[0] for j, c in enumerate(PARAMS.cylinders)])
    t, h = 0.0, 1e-4
    worst, vol_change = 0.0, np.zeros(3)
    for _ in range(100):
        x = rk4_step(plant, t, x, ZERO, h, 50)
        t += 50 * h
        assert _in_stroke(x)
        worst = max(worst, float(np.max(np.abs(invariants(x) / inv0 - 1.0))))
        vols = np.array([volumes_m3(c, x[j])[0] for j, c in enumerate(PARAMS.cylinders)])
        vol_change = np.maximum(vol_change, np.abs(vols / vols0 - 1.0))
    assert np.all(vol_change > 0.02), vol_change  # the test is not trivial: volumes moved
    assert worst < 1e-6


# ------------------------------------------------------------------ §8.4 checks 2 and 3


def test_energy_per_chamber_and_work_during_fill_with_arm_moving():
    """d(PV)/dt/(k-1) = u - P dV/dt per chamber, and Delta(KE+PE) = int tau^T qd dt (no friction)."""
    plant = _plant()
    i_cmd = [1.5, -1.0, 0.8]
    q0 = [0.1, 0.4, -1.0]
    pa, pb = _balanced_pressures(q0)
    x0 = plant.initial_state(q0, pa, pb)
    ps = plant.p_supply_pa
    lo, hi = plant_band_pa(AIR, ps)
    cyls, valves = PARAMS.cylinders, PARAMS.valves

    def f(t, y):
        x = y[:12].tolist()
        dx = plant.derivative(t, x, i_cmd)
        extra, power = [], 0.0
        for j, c in enumerate(cyls):
            dva = volume_rate_a_m3_s(c, x[3 + j])
            ua, ub = chamber_flows_w(valves[j], i_cmd[j], x[6 + j], x[9 + j], ps, lo, hi)
            extra += [ua - x[6 + j] * dva, ub + x[9 + j] * dva]
            power += torque_nm(c, x[6 + j], x[9 + j]) * x[3 + j]
        return np.array(dx + extra + [power])

    y = np.array(x0 + [0.0] * 7)
    t, h = 0.0, 5e-5
    e0 = ARM.kinetic_energy(x0[0:3], x0[3:6]) + ARM.potential_energy(x0[0:3])
    max_power_err = 0.0
    for _ in range(50):
        t, y = _rk4_augmented(f, t, y, h, 100)
        x = y[:12].tolist()
        assert _in_stroke(x)
        # power identity at the true state: sum tau qd = sum (P_a dV_a + P_b dV_b)
        lhs = sum(torque_nm(c, x[6 + j], x[9 + j]) * x[3 + j] for j, c in enumerate(cyls))
        rhs, scale = 0.0, 0.0
        for j, c in enumerate(cyls):
            dva = volume_rate_a_m3_s(c, x[3 + j])
            rhs += x[6 + j] * dva - x[9 + j] * dva
            scale += abs(x[6 + j] * dva) + abs(x[9 + j] * dva)
        max_power_err = max(max_power_err, abs(lhs - rhs) / scale)
    assert t == pytest.approx(0.25)
    assert max_power_err < 1e-12
    x = y[:12].tolist()
    # check 2: per chamber
    d_energy = _chamber_energies(x) - _chamber_energies(x0)
    integral = y[12:18]
    assert np.all(np.abs(d_energy) > 1.0)  # joules: the fill is substantial
    np.testing.assert_allclose(d_energy, integral, rtol=1e-6)
    # check 3: rigid-body energy against the pneumatic work
    e1 = ARM.kinetic_energy(x[0:3], x[3:6]) + ARM.potential_energy(x[0:3])
    work = y[18]
    assert abs(work) > 0.1
    assert abs(x[3]) > 0.1  # the arm really moved
    assert (e1 - e0) == pytest.approx(work, rel=1e-4)


def test_total_energy_conserved_in_free_motion_without_flow():
    """i = 0, no friction: KE + PE + sum P V/(k-1) is constant (checks 2 and 3 together)."""
    plant = _plant()
    q0 = [-0.3, 0.6, -1.4]
    x = plant.initial_state(q0, [4.6e5, 4.2e5, 3.9e5], [4.0e5, 4.4e5, 4.1e5], qd_rad_s=(0.4, 0.0, -0.5))

    def total(x):
        return ARM.kinetic_energy(x[0:3], x[3:6]) + ARM.potential_energy(x[0:3]) + float(np.sum(_chamber_energies(x)))

    def mech(x):
        return ARM.kinetic_energy(x[0:3], x[3:6]) + ARM.potential_energy(x[0:3])

    e_tot0, e_mech0 = total(x), mech(x)
    t, h = 0.0, 5e-5
    swing, worst = 0.0, 0.0
    for _ in range(40):
        x = rk4_step(plant, t, x, ZERO, h, 200)
        t += 200 * h
        assert _in_stroke(x)
        swing = max(swing, abs(mech(x) - e_mech0))
        worst = max(worst, abs(total(x) - e_tot0))
    assert swing > 1.0
    assert worst < 1e-4 * swing


# ------------------------------------------------------------------ §8.4 check 4


def test_static_hold_with_balanced_pressures():
    plant = make_plant(PlantSettings(sensor_noise=False), ())
    q0 = [0.4, 0.5, -1.0]
    pa, pb = _balanced_pressures(q0)
    x0 = plant.initial_state(q0, pa, pb)
    sim = Simulator(plant, Sensors(PARAMS.sensors, noise=False), 500.0)
    res = sim.run(x0, 2.0, lambda m: (ZERO, []))
    s = res.states
    assert s.shape[0] == 1000
    assert np.max(np.abs(s[:, 0:3] - np.asarray(q0))) < 1e-9
    assert np.max(np.abs(s[:, 6:12] - np.asarray(pa + pb))) < 1e-6
    np.testing.assert_array_equal(res.columns["i1"], 0.0)
    # sanity: an unbalanced start does move (the hold is not an artefact of a frozen plant)
    x1 = plant.initial_state(q0, [pa[0], pa[1] + 2e3, pa[2]], pb)
    x1 = rk4_step(plant, 0.0, x1, ZERO, 1e-4, 100)
    assert abs(x1[1] - q0[1]) > 1e-5


# ------------------------------------------------------------------ §8.4 check 5 and E1


def _fill_closed_form(t, x0, a, bf):
    qq = (1.0 + bf * x0) / (1.0 - x0) * np.exp((1.0 + bf) * a * t)
    return (qq - 1.0) / (qq + bf)


def _rise_time(t, x, x0, frac):
    target = x0 + frac * (1.0 - x0)
    n = int(np.argmax(x >= target))
    return float(t[n - 1] + (target - x[n - 1]) / (x[n] - x[n - 1]) * (t[n] - t[n - 1]))


def test_fill_closed_form_and_e1_rise_times():
    plant = _plant(locked_joints=(1, 2, 3))
    cyl = PARAMS.cylinders[0]
    q = mid_stroke_q(PARAMS)
    q[0] = cyl.q_b_end_rad  # chamber A of joint 1 at its largest volume
    x = plant.initial_state(q, [P_ATM, 4e5, 4e5], [P_ATM, 4e5, 4e5])
    v = volumes_m3(cyl, q[0])[0]
    assert v == pytest.approx(7.2e-4, rel=2e-3)  # MODEL.md §6 E1
    bf = 1.25
    x_a = P_ATM / PS0
    n_f = (1.0 - x_a) * (1.0 + bf * x_a)
    i_ma = 6.0
    a = (K - 1.0) * 1650.0 * current_shape(i_ma / 10.0, 0.15) / (v * PS0 * n_f)
    h, n = 2e-4, 20000
    ts, xs = [0.0], [x[6] / PS0]
    t = 0.0
    for _ in range(n):
        x = rk4_step(plant, t, x, [i_ma, 0.0, 0.0], h, 1)
        t += h
        ts.append(t)
        xs.append(x[6] / PS0)
    ts, xs = np.array(ts), np.array(xs)
    exact = _fill_closed_form(ts, x_a, a, bf)
    assert np.max(np.abs(xs / exact - 1.0)) < 1e-6
    assert xs[-1] < 1.0
    # MODEL.md §6 E1 [V]: 50 % at 0.66 s, 90 % at 1.78 s, 99 % at 3.2 s
    assert _rise_time(ts, xs, x_a, 0.5) == pytest.approx(0.66, abs=0.01)
    assert _rise_time(ts, xs, x_a, 0.9) == pytest.approx(1.78, abs=0.01)
    assert _rise_time(ts, xs, x_a, 0.99) == pytest.approx(3.2, abs=0.05)
    # the other chamber (B at atmosphere, exhausting) and the other joints did not change
    assert x[9] == pytest.approx(P_ATM, rel=1e-12)
    assert x[7:9] == [4e5, 4e5] and x[10:12] == [4e5, 4e5]


def test_valve_fill_experiment_rise_time():
    """The E1 experiment as ``python -m lab simulate valve_fill`` runs it (D/A quantised current)."""
    res, meta = run_valve_test("valve_fill", ValveTestSettings(duration_s=2.5), PlantSettings(sensor_noise=False))
    sent = meta["valve_test"]["current_ma"]
    assert sent == pytest.approx(6.0, abs=20.0 / 4095.0)
    t, pa = res.columns["t"], res.columns["pa1"]
    assert pa[0] == P_ATM
    assert _rise_time(t, pa / PS0, P_ATM / PS0, 0.5) == pytest.approx(0.66, abs=0.01)
    assert _rise_time(t, pa / PS0, P_ATM / PS0, 0.9) == pytest.approx(1.78, abs=0.01)


# ------------------------------------------------------------------ §8.4 check 7


def _torque_step(rate_hz, step):
    plant = make_plant(PlantSettings(rate_hz=rate_hz, sensor_noise=False), (1, 2, 3))
    x0 = plant.initial_state(mid_stroke_q(PARAMS), [0.55 * PS0] * 3, [0.55 * PS0] * 3)
    ctrl = NonlinearTorque(PARAMS, NonlinearGains(40.0))
    sim = Simulator(plant, Sensors(PARAMS.sensors, noise=False), rate_hz)
    res = sim.run(x0, 0.1, lambda m: (ctrl.current_ma(m, step, ZERO), []))
    t = res.columns["t"]
    out = []
    for j, c in enumerate(PARAMS.cylinders):
        tau = np.array([torque_nm(c, a, b) for a, b in zip(res.states[:, 6 + j], res.states[:, 9 + j])])
        e = tau - step[j]
        big = np.abs(e) > 0.05 * abs(e[0])
        k_fit = -np.polyfit(t[big], np.log(np.abs(e[big])), 1)[0]
        dev = np.max(np.abs(e - e[0] * np.exp(-40.0 * t))) / abs(e[0])
        i_peak = np.max(np.abs(res.columns[f"i{j + 1}"]))
        out.append((k_fit, dev, i_peak))
    return out


def test_ideal_torque_loop_decays_exponentially():
    """NonlinearTorque on the nominal plant (no valve lag, no noise), joints held: e = e0 exp(-K t)."""
    step = [3.0, -2.0, 1.0]
    fast = _torque_step(2000.0, step)
    slow = _torque_step(500.0, step)
    k, tc = 40.0, 1.0 / 2000.0
    for (k_fit, dev, i_peak), (k_slow, dev_slow, _) in zip(fast, slow):
        assert i_peak < 9.9  # not saturated: the loop is the ideal one
        assert k_fit == pytest.approx(k, rel=0.05)
        assert dev < k * tc  # O(T_c)
        # and the deviation shrinks with the tick: O(T_c), not a fixed model error
        assert dev_slow > 2.0 * dev
        assert abs(k_slow - k) > abs(k_fit - k)


# ------------------------------------------------------------------ §8.3 invariant


def test_pressures_stay_in_band_with_joints_held_and_random_currents():
    plant = make_plant(PlantSettings(sensor_noise=False), (1, 2, 3))
    q = [c.q_a_end_rad + f * c.theta_max_rad for c, f in zip(PARAMS.cylinders, (0.02, 0.5, 0.97))]
    rng = np.random.default_rng(83)
    x0 = plant.initial_state(q, rng.uniform(P_ATM, PS0, 3), rng.uniform(P_ATM, PS0, 3))
    state = {"left": 0, "i": ZERO}

    def policy(m):
        if state["left"] == 0:
            state["left"] = int(rng.integers(1, 1000))
            state["i"] = rng.choice([-12.0, -10.0, 10.0, 12.0, 0.0], 3) * rng.uniform(0.2, 1.0, 3)
            state["i"][rng.uniform(size=3) < 0.3] = rng.choice([-12.0, 12.0])
        state["left"] -= 1
        return list(state["i"]), []

    res = Simulator(plant, Sensors(PARAMS.sensors, noise=False), 500.0).run(x0, 8.0, policy)
    p = res.states[:, 6:12]
    np.testing.assert_array_equal(res.states[:, 0:6], np.tile(res.states[0, 0:6], (len(p), 1)))
    # the band is reached (the test is not trivial) and never left, beyond rounding
    assert np.all(p.max(axis=0)[[0, 4, 5]] > PS0 - 1e2) and np.all(p.min(axis=0)[[0, 1, 4, 5]] < P_ATM + 1e3)
    assert p.min() >= P_ATM * (1.0 - 1e-9)
    assert p.max() <= PS0 * (1.0 + 1e-9)
    assert res.pressure_warnings == 0


# ------------------------------------------------------------------ divergence


@pytest.mark.parametrize(
    "index, value, name",
    [(7, math.nan, "pa2"), (9, 0.0, "pb1"), (11, -5.0, "pb3"), (0, math.nan, "q1"), (4, math.inf, "qd2")],
)
def test_check_state_names_time_and_variable(index, value, name):
    plant = _plant()
    x = plant.initial_state([0.0, 0.3, -1.0], [4e5] * 3, [4e5] * 3)
    assert plant.check_state(0.0, x) == 0
    x[index] = value
    with pytest.raises(SimulationDiverged) as err:
        plant.check_state(1.25, x)
    msg = str(err.value)
    assert "1.25" in msg
    assert re.search(rf"\b{name}\b", msg), msg


def test_simulator_raises_on_bad_initial_state_and_non_finite_current():
    plant = _plant(locked_joints=(1, 2, 3))
    sim = Simulator(plant, Sensors(PARAMS.sensors, noise=False), 500.0)
    x = plant.initial_state(mid_stroke_q(PARAMS), [4e5] * 3, [4e5] * 3)
    bad = list(x)
    bad[8] = 0.0
    with pytest.raises(SimulationDiverged, match=r"pa3"):
        sim.run(bad, 0.1, lambda m: (ZERO, []))
    with pytest.raises(SimulationDiverged, match=r"t = 0\.0100"):
        sim.run(x, 0.1, lambda m: ([math.nan if m.t > 0.0099 else 0.0, 0.0, 0.0], []))


@pytest.mark.parametrize("controller", ["proportional", "nonlinear"])
def test_huge_gain_stays_bounded_or_raises(controller):
    settings = TorqueSineSettings(kp_ma_per_nm=1e4, k_tau_per_s=1e5, duration_s=0.5, frequency_hz=5.0)
    try:
        res, _ = run_torque_sine(replace(settings, controller=controller), PlantSettings(valve_dynamics=True))
    except SimulationDiverged as e:
        assert re.search(r"t = \d", str(e))
        return
    assert res.states.shape[0] == 250
    assert np.all(np.isfinite(res.states))
    for c in res.columns.values():
        assert np.all(np.isfinite(c))
    p = res.states[:, 6:12]
    assert p.min() > 0.25 * P_ATM and p.max() < 1.5 * PS0
    assert np.max(np.abs(res.columns["i1"])) <= 10.0


# ------------------------------------------------------------------ locked joints


def test_locked_joints_keep_q_and_qd_exactly():
    plant = _plant(locked_joints=(1, 3))
    q0 = [0.3, 0.5, -1.1]
    pa, pb = _balanced_pressures(q0)
    x = plant.initial_state(q0, pa, pb, qd_rad_s=(0.7, 0.2, -0.4))
    assert x[3] == 0.0 and x[5] == 0.0 and x[4] == 0.2  # locked velocities are zeroed
    x1 = rk4_step(plant, 0.0, x, [3.0, -4.0, 2.0], 1e-4, 2000)
    assert x1[0] == q0[0] and x1[2] == q0[2]
    assert x1[3] == 0.0 and x1[5] == 0.0
    assert abs(x1[1] - q0[1]) > 1e-3  # the free joint moved
    assert abs(x1[6] - pa[0]) > 1e3 and abs(x1[8] - pa[2]) > 1e3  # the valves still act


# ------------------------------------------------------------------ table contact


def test_table_contact_force_law():
    table = TableContact(plane_z_m=0.0)
    still = np.zeros(3)
    np.testing.assert_array_equal(table.force_on_tip_n(np.array([0.4, 0.0, 0.01]), still), np.zeros(3))
    np.testing.assert_array_equal(table.force_on_tip_n(np.array([0.4, 0.0, 0.0]), still), np.zeros(3))
    f = table.force_on_tip_n(np.array([0.4, 0.0, -1e-4]), still)
    np.testing.assert_allclose(f, [0.0, 0.0, 100.0], rtol=1e-12)
    # moving up fast out of a shallow penetration: the table does not pull
    np.testing.assert_array_equal(table.force_on_tip_n(np.array([0.4, 0.0, -1e-4]), np.array([0, 0, 1.0])), np.zeros(3))
    # sliding: friction opposes the slip, at most mu * F_n
    f = table.force_on_tip_n(np.array([0.4, 0.0, -1e-4]), np.array([0.3, -0.4, 0.0]))
    assert f[2] == pytest.approx(100.0)
    ft = f[:2]
    assert np.dot(ft, [0.3, -0.4]) < 0
    assert abs(ft[0] * 0.4 + ft[1] * 0.3) < 1e-12  # antiparallel to the slip
    assert np.linalg.norm(ft) <= 0.1 * f[2] * (1 + 1e-12)
    assert np.linalg.norm(ft) == pytest.approx(0.1 * f[2], rel=1e-6)  # 0.5 m/s >> smoothing


def test_arm_pressing_on_table():
    """Tip on the table (plane at the tip height), torques G + J^T (0, 0, -50 N): F_n -> 50 N, never < 0."""
    q0 = np.array([0.0, 0.35, -1.5])
    tip = ARM.tip_position(q0)
    jac = ARM.tip_jacobian(q0)
    push = 50.0
    pa, pb = _balanced_pressures(q0, extra_tau=jac.T @ np.array([0.0, 0.0, -push]))
    plant = _plant(table=TableContact(plane_z_m=float(tip[2])))
    x0 = plant.initial_state(q0, pa, pb)
    res = Simulator(plant, Sensors(PARAMS.sensors, noise=False), 500.0).run(x0, 0.3, lambda m: (ZERO, []))
    fn = np.array([plant.tip_force_n(s[0:3], s[3:6])[2] for s in res.states])
    assert np.all(fn >= 0.0)
    assert fn[0] == 0.0  # exactly at the plane: no penetration yet
    assert fn[-1] == pytest.approx(push, rel=0.01)
    # the logged F/T reading is the force on the environment: pushing down
    assert np.all(res.columns["fz"] <= 0.0)
    assert res.columns["fz"][-1] == pytest.approx(-push, rel=0.01)
    # lift the table away: out of contact there is no force at all
    lifted = _plant(table=TableContact(plane_z_m=float(tip[2]) - 0.05))
    for s in res.states[::10]:
        np.testing.assert_array_equal(lifted.tip_force_n(s[0:3], s[3:6]), np.zeros(3))


# ------------------------------------------------------------------ friction effect


def test_friction_opposes_velocity_and_is_continuous():
    fr = Friction()
    tc, ts, b = 1.6, 2.7, 0.2
    for j in range(3):
        assert fr.joint_torque_nm(j, 0.0) == 0.0
        for v in np.concatenate([np.geomspace(1e-8, 20.0, 60), -np.geomspace(1e-8, 20.0, 60)]):
            assert fr.joint_torque_nm(j, float(v)) * v > 0  # subtracted from tau: opposes motion
            assert fr.joint_torque_nm(j, float(-v)) == pytest.approx(-fr.joint_torque_nm(j, float(v)), rel=1e-15)
        # continuous through zero, with the slope of the tanh smoothing
        for d in (1e-6, 1e-8, 1e-10):
            assert abs(fr.joint_torque_nm(j, d)) <= (ts / fr.smoothing_rad_s + b) * d * (1 + 1e-9)
        # far from zero: Coulomb + viscous
        for v in (3.0, 5.0, -8.0):
            assert fr.joint_torque_nm(j, v) == pytest.approx(math.copysign(tc, v) + b * v, rel=1e-12)
        # near (but beyond the smoothing of) zero: the Stribeck peak
        assert fr.joint_torque_nm(j, 0.2) > tc + b * 0.2


def test_friction_hook_acts_on_its_joints_only():
    fr = Friction(joints=(2,), coulomb_nm=(1.0, 2.0, 3.0), static_nm=(1.5, 2.5, 3.5))
    sig = Signals()
    sig.qd = [1.0, 1.0, 1.0]
    sig.tau_ext = [0.5, 0.5, 0.5]
    fr.torques(sig, [], [])
    assert sig.tau_ext[0] == 0.5 and sig.tau_ext[2] == 0.5
    assert sig.tau_ext[1] == pytest.approx(0.5 - fr.joint_torque_nm(1, 1.0))
    # and inside the plant: held pressures, joint 2 moving, friction decelerates it
    free = _plant(locked_joints=(1, 3))
    rub = _plant(locked_joints=(1, 3), effects=(Friction(joints=(2,)),))
    q0 = [0.0, 0.5, -1.0]
    pa, pb = _balanced_pressures(q0)
    for plant in (free, rub):
        x = plant.initial_state(q0, pa, pb, qd_rad_s=(0.0, 1.0, 0.0))
        dx = plant.derivative(0.0, x, ZERO)
        if plant is free:
            a_free = dx[4]
        else:
            a_rub = dx[4]
    m22 = ARM.mass_matrix(q0)[1, 1]
    assert a_rub - a_free == pytest.approx(-Friction().joint_torque_nm(1, 1.0) / m22, rel=1e-9)


def test_experiment_friction_has_model_magnitudes_per_joint():
    """MODEL.md §7.1: F_C = 40-60 N at the piston, i.e. tau_C = r F_C = 1.3-1.9 N m (J1, J2), 0.6-0.85 N m (J3)."""
    plant = make_plant(PlantSettings(friction=True), ())
    (fr,) = [e for e in plant.options.effects if isinstance(e, Friction)]
    for j, (lo, hi) in enumerate(((1.3, 1.9), (1.3, 1.9), (0.6, 0.85))):
        coulomb = fr.joint_torque_nm(j, 10.0) - fr.viscous_nm_s[j] * 10.0
        assert lo <= coulomb <= hi, (j + 1, coulomb)


def test_invalid_effect_settings_are_rejected():
    with pytest.raises(ValueError):
        Friction(joints=(4,))
    with pytest.raises(ValueError):
        Friction(coulomb_nm=(1.0, 2.0))
    with pytest.raises(ValueError):
        _plant(locked_joints=(0,))


# ------------------------------------------------------------------ valve dynamics effect


def test_valve_dynamics_step_overshoot_through_plant():
    vd = ValveDynamics(PARAMS.spool.natural_hz, PARAMS.spool.damping, 10.0)
    assert (vd.natural_hz, vd.damping) == (40.0, 0.707)
    plant = _plant(locked_joints=(1, 2, 3), effects=(vd,))
    x = plant.initial_state(mid_stroke_q(PARAMS), [4e5] * 3, [4e5] * 3)
    assert len(x) == 18
    h = 1e-5
    t = 0.0
    iv = []
    for _ in range(1000):
        x = rk4_step(plant, t, x, [5.0, -3.0, 0.0], h, 10)
        t += 10 * h
        iv.append((t, x[12], x[14], x[16]))
    iv = np.array(iv)
    zeta = 0.707
    overshoot = math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert overshoot == pytest.approx(0.043, abs=5e-4)
    assert iv[:, 1].max() / 5.0 - 1.0 == pytest.approx(overshoot, abs=2e-4)
    assert iv[:, 2].min() / -3.0 - 1.0 == pytest.approx(overshoot, abs=2e-4)
    wd = 2 * math.pi * 40.0 * math.sqrt(1 - zeta**2)
    assert iv[np.argmax(iv[:, 1]), 0] == pytest.approx(math.pi / wd, abs=2e-4)
    assert iv[-1, 1] == pytest.approx(5.0, rel=1e-4)
    np.testing.assert_array_equal(iv[:, 3], 0.0)


def test_valve_dynamics_clips_the_spool_to_i_max():
    plant = _plant(locked_joints=(1, 2, 3), effects=(ValveDynamics(40.0, 0.707, 10.0),))
    x = plant.initial_state(mid_stroke_q(PARAMS), [3e5] * 3, [5e5] * 3)

    def rates(iv):
        y = list(x)
        y[12] = iv
        return plant.derivative(0.0, y, [10.0, 0.0, 0.0])[6]

    assert rates(12.0) == rates(10.0)
    assert rates(8.0) < rates(10.0)
    assert rates(0.0) == 0.0


def _sine_response(vd, f_hz, t_end, h, t_fit):
    sig = Signals()
    w = 2 * math.pi * f_hz

    def deriv(t, e):
        sig.i_cmd = [math.sin(w * t), 0.0, 0.0]
        sig.i_valve = list(sig.i_cmd)
        de = [0.0] * 6
        vd.current(sig, e.tolist(), de)
        return np.array(de)

    e, t = np.zeros(6), 0.0
    ts, ys = [], []
    n = int(round(t_end / h))
    for _ in range(n):
        t, e = _rk4_augmented(deriv, t, e, h, 1)
        if t >= t_fit:
            ts.append(t)
            ys.append(e[0])
    ts = np.array(ts)
    basis = np.column_stack([np.sin(w * ts), np.cos(w * ts)])
    (a, b), *_ = np.linalg.lstsq(basis, np.array(ys), rcond=None)
    return 20 * math.log10(math.hypot(a, b)), math.degrees(math.atan2(b, a))


def test_valve_dynamics_frequency_response():
    """-3 dB and -90 deg at 40 Hz (MODEL.md §4.5); 2.0 deg lag at 1 Hz and 10.2 deg at 5 Hz."""
    vd = ValveDynamics(40.0, 0.707, 10.0)
    gain_db, phase = _sine_response(vd, 40.0, 0.3, 1e-5, 0.1)
    assert gain_db == pytest.approx(-3.0, abs=0.05)
    assert phase == pytest.approx(-90.0, abs=0.2)
    _, phase5 = _sine_response(vd, 5.0, 0.8, 1e-4, 0.2)
    assert phase5 == pytest.approx(-10.2, abs=0.1)
    _, phase1 = _sine_response(vd, 1.0, 2.2, 2e-4, 0.2)
    assert phase1 == pytest.approx(-2.0, abs=0.1)
