"""Tests of lab.sim.simulator: the fixed-rate tick loop (sample, compute, hold, integrate).

LOG_FORMAT.md: row k holds the measurements at t_k and the current sent from t_k until
t_k+1. ROBOT_SPEC.md "Servovalves": the current goes through a 12-bit mid-tread D/A, codes
-2047..+2047 of 20/4095 mA (extremes +-9.9976 mA, 0 mA a code).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lab.errors import SimulationDiverged
from lab.logs import read_run, write_run
from lab.model.arm import ArmModel
from lab.model.valve import dac_quantise_ma
from lab.params import load_params
from lab.sim.effects import Friction
from lab.sim.plant import Plant, PlantOptions, TableContact, rk4_step
from lab.sim.sensors import Sensors
from lab.sim.simulator import STEP_RATE_PRODUCT, Simulator, choose_substeps

DAC_STEP_MA = 20.0 / 4095.0
DAC_MAX_MA = 2047 * DAC_STEP_MA  # 9.99756 mA
RATE_HZ = 500.0
#: LOG_FORMAT.md's column names
REQUIRED = ["t"] + [f"{n}{j}" for n in ("q", "pa", "pb", "i") for j in (1, 2, 3)]
OPTIONAL = (
    ["ps", "fx", "fy", "fz"]
    + [f"q_ref{j}" for j in (1, 2, 3)]
    + [f"tau_ref{j}" for j in (1, 2, 3)]
    + ["x_ref", "y_ref", "z_ref", "fz_ref"]
)


@pytest.fixture(scope="module")
def params():
    return load_params()


@pytest.fixture(scope="module")
def arm():
    return ArmModel()


def mid_q(params) -> list[float]:
    return [c.q_a_end_rad + 0.5 * c.theta_max_rad for c in params.cylinders]


def locked_plant(params, arm, **options) -> Plant:
    return Plant(params, arm, PlantOptions(locked_joints=(1, 2, 3), **options))


def fill_start(params, plant: Plant) -> list[float]:
    """Joint 1's chamber A at its largest volume and atmospheric, B atmospheric; the others mid-band."""
    air = params.air
    q = mid_q(params)
    q[0] = params.cylinders[0].q_b_end_rad
    p_mid = 0.5 * (air.p_atm_pa + plant.p_supply_pa)
    pa, pb = [p_mid] * 3, [p_mid] * 3
    pa[0] = pb[0] = air.p_atm_pa
    return plant.initial_state(q, pa, pb)


def quiet(params, seed: int = 0) -> Sensors:
    return Sensors(params.sensors, seed, noise=False)


# ---------------------------------------------------------------------------- rate


@pytest.mark.parametrize("rate", [199.9, 2000.5, 50.0, 1.0e4, 0.0, -500.0])
def test_rate_outside_200_2000_is_rejected_naming_it(params, arm, rate):
    with pytest.raises(ValueError, match=r"rate_hz") as info:
        Simulator(locked_plant(params, arm), quiet(params), rate)
    assert str(rate) in str(info.value) or f"{rate:g}" in str(info.value), str(info.value)


def test_nan_rate_is_rejected(params, arm):
    with pytest.raises(ValueError, match="nan"):
        Simulator(locked_plant(params, arm), quiet(params), math.nan)


@pytest.mark.parametrize("rate", [200.0, 2000.0, 1000.0])
def test_rate_limits_are_allowed(params, arm, rate):
    plant = locked_plant(params, arm)
    result = Simulator(plant, quiet(params), rate).run(fill_start(params, plant), 0.01, lambda m: ([0.0] * 3, []))
    assert len(result.columns["t"]) == round(0.01 * rate)
    np.testing.assert_allclose(np.diff(result.columns["t"]), 1.0 / rate, rtol=0, atol=1e-12)


# ------------------------------------------------------------- zero-order hold of i


def wild_policy(m):
    """Currents that depend on the measured time, beyond the D/A range and between its codes."""
    t = m.t
    return [8.0 * math.sin(2 * math.pi * 7.0 * t), 12.0 * math.cos(2 * math.pi * 3.0 * t), -0.3 + 50.0 * t - 1234.5 * t * t], []


def test_logged_current_is_the_quantised_policy_output_at_that_row(params, arm):
    plant = locked_plant(params, arm)
    result = Simulator(plant, quiet(params), RATE_HZ).run(fill_start(params, plant), 0.1, wild_policy)
    cols = result.columns
    assert len(cols["t"]) == 50
    np.testing.assert_allclose(cols["t"], np.arange(50) / RATE_HZ, rtol=0, atol=1e-12)
    for k, t in enumerate(cols["t"]):
        want, _ = wild_policy(type("M", (), {"t": float(t)})())
        for j in range(3):
            expected = dac_quantise_ma(params.valves[j], want[j])
            assert cols[f"i{j + 1}"][k] == expected, f"row {k}, i{j + 1}"
    # the policy's current changes every tick, so a one-row shift would be caught
    assert np.all(np.diff(cols["i1"][:10]) != 0.0)


def test_every_logged_current_is_a_dac_code(params, arm):
    plant = locked_plant(params, arm)
    result = Simulator(plant, quiet(params), RATE_HZ).run(fill_start(params, plant), 0.1, wild_policy)
    i = np.column_stack([result.columns[f"i{j}"] for j in (1, 2, 3)])
    codes = i / DAC_STEP_MA
    assert np.all(np.abs(codes - np.round(codes)) < 1e-9)
    assert np.max(np.abs(i)) <= DAC_MAX_MA + 1e-12
    assert np.max(np.abs(i)) == pytest.approx(DAC_MAX_MA, abs=1e-12)  # the 12 mA of joint 2 clips to the top code
    assert 0.0 in i, "0 mA is a code of the mid-tread D/A"


def test_dac_quantise_ma_codes(params):
    v = params.valves[0]
    assert dac_quantise_ma(v, 0.0) == 0.0
    assert dac_quantise_ma(v, 0.4 * DAC_STEP_MA) == 0.0
    assert dac_quantise_ma(v, 0.6 * DAC_STEP_MA) == pytest.approx(DAC_STEP_MA)
    assert dac_quantise_ma(v, 3.0) == pytest.approx(614 * DAC_STEP_MA)  # 3 mA = 614.25 codes
    assert dac_quantise_ma(v, 10.0) == pytest.approx(DAC_MAX_MA)
    assert dac_quantise_ma(v, -50.0) == pytest.approx(-DAC_MAX_MA)


def test_state_at_row_k_plus_1_reflects_the_current_of_row_k(params, arm):
    """Zero current on rows 0..9, then a fill: pa1 must stay put up to row 10 and rise at row 11."""
    plant = locked_plant(params, arm)
    x0 = fill_start(params, plant)
    start = 10

    def policy(m):
        k = round(m.t * RATE_HZ)
        return [6.0 if k >= start else 0.0, 0.0, 0.0], []

    sim = Simulator(plant, quiet(params), RATE_HZ)
    result = sim.run(x0, 0.06, policy)
    i1 = result.columns["i1"]
    assert np.all(i1[:start] == 0.0) and np.all(i1[start:] == dac_quantise_ma(params.valves[0], 6.0))
    pa1 = result.states[:, 6]
    p_atm = params.air.p_atm_pa
    assert np.all(pa1[: start + 1] == p_atm), "the chamber moved before any current was sent"
    assert pa1[start + 1] > p_atm + 100.0, "the current of row 10 did not act over [t_10, t_11]"
    assert np.all(np.diff(pa1[start:]) > 0)
    # the measured pressure of row k is the state at t_k (noise off)
    np.testing.assert_array_equal(result.columns["pa1"], pa1)


def test_each_tick_integrates_the_logged_current(params, arm):
    """states[k+1] is exactly the ZOH integration of states[k] with row k's current."""
    plant = locked_plant(params, arm)
    sim = Simulator(plant, quiet(params), RATE_HZ)
    result = sim.run(fill_start(params, plant), 0.04, wild_policy)
    period, n_sub = 1.0 / RATE_HZ, result.n_substeps
    for k in range(len(result.states) - 1):
        i_k = [float(result.columns[f"i{j}"][k]) for j in (1, 2, 3)]
        x_next = rk4_step(plant, k * period, list(result.states[k]), i_k, period / n_sub, n_sub)
        np.testing.assert_allclose(result.states[k + 1], x_next, rtol=1e-12, atol=1e-9, err_msg=f"tick {k}")


# ---------------------------------------------------------------------------- columns


def test_columns_follow_log_format(params, arm, tmp_path):
    plant = locked_plant(params, arm)
    refs = ("tau_ref1", "tau_ref2", "tau_ref3")
    result = Simulator(plant, Sensors(params.sensors, 0), RATE_HZ).run(
        fill_start(params, plant), 0.02, lambda m: ([1.0, 0.0, -1.0], [m.t, 0.0, -m.t]), refs
    )
    names = list(result.columns)
    assert set(REQUIRED) <= set(names)
    unknown = [n for n in names if n not in REQUIRED + OPTIONAL]
    assert not unknown, f"columns not in LOG_FORMAT.md: {unknown}"
    assert len(names) == len(set(names))
    for name in refs:
        assert name in names
    np.testing.assert_allclose(result.columns["tau_ref1"], result.columns["t"])
    assert not {"fx", "fy", "fz"} & set(names), "no table: no force sensor columns"
    for values in result.columns.values():
        assert values.shape == (10,)
    # the columns make a run the reader accepts
    meta = {"robot": "pneumatic_3r", "experiment": "free", "sample_rate_hz": RATE_HZ, "locked_joints": [1, 2, 3]}
    write_run(tmp_path / "sim.csv", result.columns, meta)
    run = read_run(tmp_path / "sim.csv")
    assert run.n_samples == 10
    np.testing.assert_array_equal(run["pa1"], result.columns["pa1"])


def test_force_columns_with_a_table(params, arm):
    plant = Plant(params, arm, PlantOptions(table=TableContact(plane_z_m=-10.0)))  # far below: no contact
    q = mid_q(params)
    p = 0.5 * (params.air.p_atm_pa + plant.p_supply_pa)
    x0 = plant.initial_state(q, [p] * 3, [p] * 3)
    result = Simulator(plant, Sensors(params.sensors, 0), RATE_HZ).run(x0, 0.01, lambda m: ([0.0] * 3, []))
    names = list(result.columns)
    assert {"fx", "fy", "fz"} <= set(names)
    assert not [n for n in names if n not in REQUIRED + OPTIONAL]
    f = np.column_stack([result.columns[c] for c in ("fx", "fy", "fz")])
    assert np.all(np.abs(f) < 5 * 0.5), "out of contact the F/T sensor reads only its noise"


def test_wrong_number_of_references_is_an_error(params, arm):
    plant = locked_plant(params, arm)
    with pytest.raises(ValueError):
        Simulator(plant, quiet(params), RATE_HZ).run(fill_start(params, plant), 0.01, lambda m: ([0.0] * 3, [1.0]), ("a", "b"))


# -------------------------------------------------------------------------- substeps


def test_more_substeps_with_table_contact_or_friction(params, arm):
    q = mid_q(params)
    nominal = locked_plant(params, arm)
    friction = Plant(params, arm, PlantOptions(effects=(Friction(),)))
    table = Plant(params, arm, PlantOptions(table=TableContact()))
    n0 = choose_substeps(nominal, q, RATE_HZ)
    nf = choose_substeps(friction, q, RATE_HZ)
    nt = choose_substeps(table, q, RATE_HZ)
    assert n0 >= 1
    assert nf > n0, f"friction: {nf} substeps, locked nominal: {n0}"
    assert nt > n0, f"table: {nt} substeps, locked nominal: {n0}"
    assert nt > choose_substeps(Plant(params, arm, PlantOptions()), q, RATE_HZ), "the table adds to the free plant"


@pytest.mark.parametrize("case", ["locked", "free", "friction", "table"])
@pytest.mark.parametrize("rate", [200.0, 500.0, 2000.0])
def test_substeps_are_the_fewest_that_keep_the_step_stable(params, arm, case, rate):
    options = {
        "locked": PlantOptions(locked_joints=(1, 2, 3)),
        "free": PlantOptions(),
        "friction": PlantOptions(effects=(Friction(),)),
        "table": PlantOptions(table=TableContact()),
    }[case]
    plant = Plant(params, arm, options)
    q = mid_q(params)
    n = choose_substeps(plant, q, rate)
    fastest = plant.max_rate_per_s(q)
    assert isinstance(n, int) and n >= 1
    assert (1.0 / rate / n) * fastest <= STEP_RATE_PRODUCT * (1 + 1e-12)
    if n > 1:
        assert (1.0 / rate / (n - 1)) * fastest > STEP_RATE_PRODUCT
    # a faster tick needs no more substeps
    assert choose_substeps(plant, q, 2 * rate) <= n


def test_run_uses_the_chosen_substeps(params, arm):
    plant = locked_plant(params, arm)
    x0 = fill_start(params, plant)
    assert Simulator(plant, quiet(params), RATE_HZ).run(x0, 0.01, lambda m: ([0.0] * 3, [])).n_substeps == choose_substeps(
        plant, x0[0:3], RATE_HZ
    )
    assert Simulator(plant, quiet(params), RATE_HZ, n_substeps=3).run(x0, 0.01, lambda m: ([0.0] * 3, [])).n_substeps == 3


# ---------------------------------------------------------------------------- diverged


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_policy_output_raises_naming_the_time(params, arm, bad):
    plant = locked_plant(params, arm)

    def policy(m):
        return [1.0, bad if m.t >= 0.0139 else 0.0, 0.0], []

    with pytest.raises(SimulationDiverged) as info:
        Simulator(plant, quiet(params), RATE_HZ).run(fill_start(params, plant), 0.1, policy)
    msg = str(info.value)
    assert "0.014" in msg, f"the message does not name t = 0.014 s: {msg}"
    assert "t =" in msg or "t=" in msg


def test_too_short_duration_is_rejected(params, arm):
    plant = locked_plant(params, arm)
    with pytest.raises(ValueError, match="duration"):
        Simulator(plant, quiet(params), RATE_HZ).run(fill_start(params, plant), 0.001, lambda m: ([0.0] * 3, []))


def test_a_long_run_reports_progress_and_a_huge_one_is_refused(params, arm, monkeypatch, capsys):
    """Issue 13 item 9: inside ``reporting_progress`` a run past PROGRESS_AFTER_S of wall time
    prints its progress on stderr; a run beyond MAX_RUN_TICKS is refused before it starts."""
    from lab.sim import simulator

    plant = locked_plant(params, arm)
    x0 = fill_start(params, plant)
    sim = Simulator(plant, Sensors(params.sensors, 0), RATE_HZ)
    policy = lambda m: ([1.0, 0.0, 0.0], [])  # noqa: E731
    sim.run(x0, 0.6, policy)
    assert capsys.readouterr().err == "", "no progress outside reporting_progress"
    monkeypatch.setattr(simulator, "PROGRESS_AFTER_S", 0.0)
    with simulator.reporting_progress():
        sim.run(x0, 0.6, policy)
    lines = capsys.readouterr().err.splitlines()
    assert lines and all(line.startswith("simulating: t = ") for line in lines), lines
    with pytest.raises(ValueError, match="at most 500000 ticks"):
        sim.run(x0, (simulator.MAX_RUN_TICKS + 1) / RATE_HZ, policy)
    with pytest.raises(ValueError, match="substeps"):
        Simulator(plant, Sensors(params.sensors, 0), RATE_HZ, simulator.MAX_SUBSTEPS + 1).run(x0, 0.1, policy)
