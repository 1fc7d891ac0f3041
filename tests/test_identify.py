"""Tests of lab.identify (the paper's Section IV valve identification) and of the ISO 6358 test
valve lab.sim.iso_valve, on simulated valve_fill / valve_exhaust runs written and read back
through LOG_FORMAT.md.

The runs are short on purpose (5 fill and 3 exhaust currents per chamber of joint 1, 2.5-3 s
each, sensor noise on): the paper's 20 + 20 currents take too long for a unit test.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from lab import identify as ident_mod
from lab.identify import IdentificationError, current_shape, flow_samples, identify, surfaces, write_outputs
from lab.logs import Run, read_run, write_run
from lab.model.arm import ArmModel
from lab.model.chamber import volumes_m3
from lab.model.valve import orifice_mass_flow_kg_s
from lab.params import load_params
from lab.sim import experiments as ex
from lab.sim.effects import Effect
from lab.sim.iso_valve import DM3_PER_S_BAR, Iso6358Valve, iso6358_ratio_factor, run_iso_valve_test
from lab.sim.plant import Plant, PlantOptions
from lab.valve_file import read_valve_file

PARAMS = load_params()
VALVE = PARAMS.valves[0]
P_ATM, PS0 = 101325.0, 790825.0  # ROBOT_SPEC.md [Pa]
CPT = 1005.0 * 293.15  # cp T_s [J/kg]
FILL_MA = (2.0, 4.0, 6.0, 8.0, 10.0)
EXHAUST_MA = (3.0, 6.0, 10.0)
DATASHEET = {("a", "fill"): VALVE.fill_a_w, ("a", "exhaust"): VALVE.exhaust_a_w}
DATASHEET |= {("b", "fill"): VALVE.fill_b_w, ("b", "exhaust"): VALVE.exhaust_b_w}


def poly(c, p):
    return c[0] + (c[1] + c[2] * p) * p


def simulate(out: Path, chambers="ab", fills=FILL_MA, exhausts=EXHAUST_MA, iso=False, plant=None, joint=1) -> list:
    """Write valve-test runs into ``out`` and return them as read back by lab.logs."""
    out.mkdir(parents=True, exist_ok=True)
    make = run_iso_valve_test if iso else ex.run_valve_test
    plant = plant or ex.PlantSettings()
    paths, seed = [], 0
    for ch in chambers:
        tests = [("valve_fill", i, 3.0) for i in fills] + [("valve_exhaust", i, 2.5) for i in exhausts]
        for experiment, i, duration in tests:
            seed += 1
            result, meta = make(experiment, ex.ValveTestSettings(joint, ch, i, duration), plant, seed)
            path = out / f"{experiment}_j{joint}{ch}_{i:g}mA.csv"
            write_run(path, result.columns, meta)
            paths.append(path)
    return [read_run(p) for p in paths]


@pytest.fixture(scope="module")
def nominal_runs(tmp_path_factory):
    return simulate(tmp_path_factory.mktemp("nominal"))


@pytest.fixture(scope="module")
def nominal(nominal_runs):
    return identify(nominal_runs)


@pytest.fixture(scope="module")
def iso_runs(tmp_path_factory):
    return simulate(tmp_path_factory.mktemp("iso"), chambers="a", iso=True)


@pytest.fixture(scope="module")
def iso(iso_runs):
    return identify(iso_runs)


# ------------------------------------------------------------------------------ our valve


def test_surfaces_reproduce_the_datasheet(nominal):
    p = np.linspace(P_ATM, PS0, 300)
    assert len(nominal.paths) == 4
    for fit in nominal.paths:
        true = poly(DATASHEET[(fit.chamber, fit.direction)], p)
        dev = np.max(np.abs(poly(fit.poly_w, p) - true)) / np.max(np.abs(true))
        assert dev < 0.02, (fit.chamber, fit.direction, dev)
        assert fit.surface_rms_pct <= 3.0
        assert fit.currents_ma == pytest.approx(FILL_MA if fit.direction == "fill" else EXHAUST_MA, abs=0.01)


def test_gamma_is_fitted_near_the_datasheets(nominal):
    jf = nominal.joints[1]
    assert jf.gamma_fitted
    assert jf.gamma == pytest.approx(0.15, abs=0.02)
    assert set(nominal.joints) == {1}


def test_orifice_law_fits_the_fills_poorly(nominal):
    """The paper's finding (Fig. 2): (14) is a relatively poor match, the quadratic a good one."""
    for fit in nominal.paths:
        assert fit.orifice_rms_pct > fit.surface_rms_pct
        if fit.direction == "fill":
            assert fit.orifice_rms_pct >= 10.0
            assert fit.orifice_per_current_rms_pct >= 10.0
    # MODEL.md §4.3: the exhaust flow is close to the orifice law, the fill is not
    for ch in "ab":
        assert (
            nominal.path(1, ch, "exhaust").orifice_per_current_rms_pct < nominal.path(1, ch, "fill").orifice_per_current_rms_pct
        )


def test_effective_areas(nominal):
    jf = nominal.joints[1]
    assert 1e-7 < jf.orifice_area_m2_per_ma < 4e-7  # MODEL.md §4.1: A_e,max about 3 mm^2 at 10 mA
    for fit in nominal.paths:
        assert np.all(np.diff(fit.areas_m2) > 0)  # grows with the current
        assert fit.area_slope_m2_per_ma > 0
        assert 0.0 <= fit.area_linearity_pct < 15.0


def test_fixed_gamma_and_one_current(nominal_runs):
    fixed = identify(nominal_runs, gamma=0.1)
    assert fixed.joints[1].gamma == 0.1 and not fixed.joints[1].gamma_fitted
    one = [r for r in nominal_runs if abs(abs(r.meta["valve_test"]["current_ma"]) - 6.0) < 0.01]
    single = identify(one)
    assert single.joints[1].gamma == ident_mod.GAMMA_DEFAULT and not single.joints[1].gamma_fitted
    assert any("gamma" in n for n in single.notes)
    assert all(f.area_linearity_pct is None for f in single.paths)


def test_a_joint_or_chamber_without_runs_is_left_out(nominal_runs):
    only_a_fill = [r for r in nominal_runs if r.meta["valve_test"]["chamber"] == "a" and r.experiment == "valve_fill"]
    doc = identify(only_a_fill).valve_document()
    assert list(doc["joints"]) == ["1"]
    assert list(doc["joints"]["1"]) == ["a", "gamma", "orifice_area_m2_per_ma"]
    assert list(doc["joints"]["1"]["a"]) == ["fill"]


def test_fill_samples_at_another_supply_land_in_the_nominal_frame(tmp_path):
    """Fills at a 650 kPa regulator setting give the datasheet's surface at 790.8 kPa (homogeneity of (15))."""
    runs = simulate(tmp_path, chambers="a", fills=(3.0, 6.0, 10.0), exhausts=(), plant=ex.PlantSettings(p_supply_pa=650e3))
    fit = identify(runs, gamma=0.15).path(1, "a", "fill")
    p = np.linspace(P_ATM * PS0 / 650e3, PS0, 200)
    true = poly(VALVE.fill_a_w, p)
    assert np.max(np.abs(poly(fit.poly_w, p) - true)) / np.max(true) < 0.02
    assert fit.surface_rms_pct < 3.0


def test_samples_mark_the_end_band_and_drop_the_edges(nominal_runs):
    run = nominal_runs[4]  # the 10 mA fill of chamber a
    smp = flow_samples(run, PARAMS)
    assert smp.direction == "fill" and smp.current_ma == pytest.approx(10.0, abs=0.01)
    assert smp.n_dropped >= smp.window - 1
    band = ident_mod.END_BAND * (smp.ps_pa - P_ATM)
    assert np.array_equal(smp.moving, smp.ps_pa - smp.p_pa > band)
    assert 0 < smp.moving.sum() < len(smp.moving)  # the whole run: the flat end is kept, marked
    assert len(smp.u_w) == len(smp.p_pa) == len(smp.orifice_w_per_m2) == len(smp.moving)
    # (14) at unit area, choked at the start of the fill
    assert smp.orifice_w_per_m2[0] == pytest.approx(
        CPT * orifice_mass_flow_kg_s(1.0, PS0, smp.p_pa[0], 293.15, PARAMS.air), rel=1e-3
    )


def test_a_run_that_is_not_a_valve_test_is_rejected(tmp_path):
    result, meta = ex.run_torque_sine(ex.TorqueSineSettings(duration_s=0.1), ex.PlantSettings())
    write_run(tmp_path / "sine.csv", result.columns, meta)
    with pytest.raises(IdentificationError, match="sine.csv.*not a valve test"):
        identify([read_run(tmp_path / "sine.csv")])
    with pytest.raises(IdentificationError):
        identify([])


# ------------------------------------------------------------------------------ ISO 6358


def test_iso_valve_law():
    v = Iso6358Valve()
    assert v.name == "iso6358_valve"
    assert v.c_max_m3_per_s_pa == pytest.approx(6e-9)
    assert DM3_PER_S_BAR == pytest.approx(1e-8)
    choked = 0.60e-3 / 1e5 * 1.185 * PS0 * CPT  # C rho0 Pu cp T_s, T0 = T_s
    assert v.full_current_flow_w(PS0, P_ATM) == pytest.approx(choked, rel=1e-12)
    assert v.full_current_flow_w(PS0, 0.3 * PS0) == pytest.approx(choked)  # choked up to b
    assert v.full_current_flow_w(PS0, 0.3 * PS0 * (1 + 1e-9)) == pytest.approx(choked)  # continuous at b
    assert v.full_current_flow_w(PS0, PS0) == 0.0
    assert v.full_current_flow_w(P_ATM, PS0) == -v.full_current_flow_w(PS0, P_ATM)
    x = 0.65
    assert iso6358_ratio_factor(x, 0.3, 1e-3) == pytest.approx(math.sqrt(1 - ((x - 0.3) / 0.7) ** 2))
    # regularised end: continuous and linear to zero
    assert iso6358_ratio_factor(1 - 1e-3, 0.3, 1e-3) == pytest.approx(iso6358_ratio_factor(1 - 1e-3 - 1e-12, 0.3, 1e-3))
    assert iso6358_ratio_factor(1 - 5e-4, 0.3, 1e-3) == pytest.approx(0.5 * iso6358_ratio_factor(1 - 1e-3, 0.3, 1e-3))
    # port logic of (15)-(16), conductance linear in |i| and saturating at i_max
    ua, ub = v.chamber_flows_w(5.0, 3e5, 4e5, PS0)
    assert ua > 0 > ub
    assert ua == pytest.approx(0.5 * v.full_current_flow_w(PS0, 3e5))
    ua, ub = v.chamber_flows_w(-12.0, 3e5, 4e5, PS0)
    assert ua < 0 < ub and ub == pytest.approx(v.full_current_flow_w(PS0, 4e5))
    assert v.chamber_flows_w(0.0, 3e5, 4e5, PS0) == (0.0, 0.0)
    with pytest.raises(ValueError, match="critical_ratio"):
        Iso6358Valve(critical_ratio=1.0)


def test_iso_valve_replaces_the_surfaces_in_the_plant():
    v = Iso6358Valve.for_params(PARAMS)
    plant = Plant(PARAMS, ArmModel(), PlantOptions(locked_joints=(1, 2, 3), effects=(v,)))
    q = ex.mid_stroke_q(PARAMS)
    x = plant.initial_state(q, [2e5] * 3, [5e5] * 3)
    dx = plant.derivative(0.0, x, [6.0, -3.0, 0.0])
    va, vb = zip(*(volumes_m3(c, qj) for c, qj in zip(PARAMS.cylinders, q)))
    ua1, ub1 = v.chamber_flows_w(6.0, 2e5, 5e5, PS0)
    assert dx[6] == pytest.approx(0.4 * ua1 / va[0]) and dx[9] == pytest.approx(0.4 * ub1 / vb[0])
    ua2, ub2 = v.chamber_flows_w(-3.0, 2e5, 5e5, PS0)
    assert dx[7] == pytest.approx(0.4 * ua2 / va[1]) and dx[10] == pytest.approx(0.4 * ub2 / vb[1])
    assert dx[8] == 0.0 and dx[11] == 0.0


def best_quadratic(samples, constrained: bool) -> tuple[float, float]:
    """The best the quadratic family u = h(s) (c0 + c1 p + c2 p^2) does on ``samples`` themselves, over whole
    runs, by the pooled measure of the validation: (RMS % of peak, gamma). ``constrained``: only its
    physically valid members (zero where no air flows, monotone); else any quadratic (the paper's)."""
    ps0, za = PS0, P_ATM / PS0
    direction = samples[0].direction
    rows = surfaces.monotone_rows(direction, za)
    peak = max(float(np.max(np.abs(s.u_w))) for s in samples)

    def fit(gamma):
        cols, y = [], []
        for s in samples:
            z, r = surfaces.nominal_z(s, ps0)
            h = r * current_shape(np.asarray(s.s), gamma)
            b = surfaces.basis(direction, z, za) if constrained else np.column_stack([np.ones_like(z), z, z * z])
            cols.append(h[:, None] * b)
            y.append(s.u_w)
        a, y = np.vstack(cols), np.concatenate(y)
        c = surfaces.solve_monotone(a.T @ a, a.T @ y, rows) if constrained else np.linalg.lstsq(a, y, rcond=None)[0]
        return float(np.sqrt(np.mean((a @ c - y) ** 2))) / peak * 100.0

    grid = np.linspace(-0.95, 0.95, 77)
    errs = [fit(g) for g in grid]
    return min(errs), float(grid[int(np.argmin(errs))])


def pooled_misfit_pct(samples, poly_w, gamma) -> float:
    res = np.concatenate([s.u_w - surfaces.surface_w(s, poly_w, gamma, PS0) for s in samples])
    return 100.0 * float(np.sqrt(np.mean(res**2))) / max(float(np.max(np.abs(s.u_w))) for s in samples)


def is_physical(poly_w, direction) -> bool:
    """Zero flow where no air can flow, monotone and positive in between."""
    p = np.linspace(P_ATM, PS0, 400)
    u = poly(poly_w, p)
    start, end = (u[0], u[-1]) if direction == "fill" else (u[-1], u[0])
    slope = np.diff(u) * (-1 if direction == "fill" else 1)
    return abs(end) <= 1e-6 * start and bool(np.all(slope >= -1e-9 * start)) and bool(np.all(u[1:-1] > 0))


def test_surfaces_are_physically_valid(nominal, iso):
    """Fill flow zero at the supply, exhaust flow zero at atmosphere, monotone between (issue 12:
    the unconstrained fit gave 475 W at the supply and 165 W at atmosphere)."""
    for ident in (nominal, iso):
        for fit in ident.paths:
            assert is_physical(fit.poly_w, fit.direction), (fit.chamber, fit.direction, fit.poly_w)


def test_the_iso_valve_with_physical_surfaces(iso, iso_runs):
    """The quadratic family fits ISO 6358 (b = 0.3) fills only by letting the flow rise with
    pressure and run on at the supply; held monotone, it misfits the fill by about 9.5 % while
    the pressure moves (the exhaust by 2.5 %): worse than (14) on this valve, still better than
    the datasheet on held-out currents. The report says which bound holds the surface."""
    v = Iso6358Valve()
    jf = iso.joints[1]
    assert abs(jf.gamma) < 0.1  # the ISO conductance is linear in the current: h(s) = s
    fill, exhaust = iso.path(1, "a", "fill"), iso.path(1, "a", "exhaust")
    assert fill.surface_rms_pct <= 12.0 and exhaust.surface_rms_pct <= 3.0
    assert fill.area_linearity_pct < 2.0 and exhaust.area_linearity_pct < 2.0
    assert "at P_atm" in fill.active_constraints and any("held flat at P_atm" in n for n in iso.notes)
    for d in ("fill", "exhaust"):
        e = iso.validation["joints"]["1"]["a"][d]
        assert e["surfaces"]["held_out_pct"] < e["datasheet_held_out_currents_pct"], d
    # against the true law at the sampled pressures
    samples = [s for s in iso.samples if s.key == (1, "a", "fill")]
    law = np.concatenate([[v.full_current_flow_w(PS0, x) * s.s for x in s.p_pa] for s in samples])
    fitted = np.concatenate([surfaces.surface_w(s, fill.poly_w, jf.gamma, PS0) for s in samples])
    assert np.sqrt(np.mean((fitted - law) ** 2)) / law.max() < 0.12


@dataclass(frozen=True)
class PowerIsoValve(Iso6358Valve):
    """ISO 6358 with a sonic conductance growing as a power of the current, C = C_max s^n (test only)."""

    exponent: float = 1.4

    def chamber_flows_w(self, i_ma, pa_pa, pb_pa, ps_pa):
        if i_ma == 0.0:
            return 0.0, 0.0
        c = min(abs(i_ma) / self.i_max_ma, 1.0) ** self.exponent
        if i_ma > 0.0:
            return c * self.full_current_flow_w(ps_pa, pa_pa), -c * self.full_current_flow_w(pb_pa, self.p_atm_pa)
        return -c * self.full_current_flow_w(pa_pa, self.p_atm_pa), c * self.full_current_flow_w(ps_pa, pb_pa)


@pytest.fixture(scope="module")
def power_iso_fills(tmp_path_factory):
    """Fills of chamber a at 2..10 mA of an ISO 6358 valve with b = 0.35 and C ~ s^1.4, each long
    enough to reach the supply and sit there (whole runs)."""
    out = tmp_path_factory.mktemp("power_iso")
    valve = PowerIsoValve.for_params(PARAMS, critical_ratio=0.35, exponent=1.4)
    runs = {}
    for i in range(2, 11):
        duration = min(7.0, 3.0 * (10.0 / i) ** 0.7)
        result, meta = ex.run_valve_test(
            "valve_fill", ex.ValveTestSettings(1, "a", float(i), duration), ex.PlantSettings(), i, (valve,)
        )
        write_run(out / f"fill_{i}mA.csv", result.columns, meta)
        runs[i] = read_run(out / f"fill_{i}mA.csv")
    return runs


def test_held_out_currents_of_a_valve_outside_the_family(power_iso_fills):
    """Issue 12's target: trained on 2, 4, 6, 8, 10 mA, scored on 3, 5, 7, 9 mA over whole runs.

    Measured: held out 7.0 % of peak flow; the unfitted datasheet 8.9 %; the best physically valid
    member of the family, fitted on those very runs, 7.0 %; the best quadratic of any shape 4.3 %
    (its flow rises with pressure and runs on at the supply). Before issue 12: 15-24 %.
    """
    train = identify([power_iso_fills[i] for i in (2, 4, 6, 8, 10)])
    test = [flow_samples(power_iso_fills[i], PARAMS) for i in (3, 5, 7, 9)]
    fit, gamma = train.path(1, "a", "fill"), train.joints[1].gamma
    held = pooled_misfit_pct(test, fit.poly_w, gamma)
    datasheet = pooled_misfit_pct(test, VALVE.fill_a_w, VALVE.gamma)
    best_valid, _ = best_quadratic(test, constrained=True)
    best_any, _ = best_quadratic(test, constrained=False)
    assert held < datasheet
    assert held <= 1.5 * best_valid
    assert best_any <= best_valid  # the unconstrained family can only fit better ...
    assert held <= 1.8 * best_any  # ... and we stay within 1.8x of it (1.5x is not reachable monotone: see the docstring)
    # the validation inside identify agrees: every held-out current predicted, better than the datasheet
    e = train.validation["joints"]["1"]["a"]["fill"]
    assert len(e["held_out_currents_ma"]) == 5
    assert e["surfaces"]["held_out_pct"] < e["datasheet_held_out_currents_pct"]


def test_held_out_on_the_papers_valve(nominal):
    """On the paper's own valve the surfaces predict every held-out current within 1 % (measured 0.34 %)."""
    val = nominal.validation
    assert val["method"].startswith("leave-one-current-out")
    for ch in "ab":
        for d in ("fill", "exhaust"):
            e = val["joints"]["1"][ch][d]
            assert e["held_out_currents_ma"] == pytest.approx(FILL_MA if d == "fill" else EXHAUST_MA, abs=0.01)
            assert e["surfaces"]["held_out_pct"] <= 1.0
            assert e["surfaces"]["train_pct"] <= e["surfaces"]["held_out_pct"] + 1e-9
            assert max(e["surfaces"]["held_out_by_current_pct"].values()) <= 2.0
            assert e["orifice_14"]["held_out_pct"] > e["surfaces"]["held_out_pct"]  # (14) misfits, held out too
            assert e["orifice_14"]["train_pct"] > 0


def test_intervals_for_every_parameter(nominal):
    unc = nominal.uncertainty["joints"]["1"]
    assert unc["method"].startswith("bootstrap over runs")
    jf = nominal.joints[1]
    lo, hi = unc["gamma"]["ci95"]
    assert lo <= jf.gamma <= hi and 0 < hi - lo < 0.05
    lo, hi = unc["orifice_area_m2_per_ma"]["ci95"]
    assert lo <= jf.orifice_area_m2_per_ma <= hi and hi > lo
    for ch in "ab":
        for d in ("fill", "exhaust"):
            e = unc[ch][d]
            assert e["poly_w"] == list(nominal.path(1, ch, d).poly_w)
            for c, (lo, hi) in zip(e["poly_w"], e["ci95"]):
                assert lo <= c <= hi and hi > lo
            # the datasheet's flow lies within a few interval widths of the fit at mid pressure
            true = poly(DATASHEET[(ch, d)], 4.5e5)
            assert abs(poly(e["poly_w"], 4.5e5) - true) < 0.01 * true


def test_intervals_with_few_runs_and_a_fixed_gamma(nominal_runs):
    """One run per path: intervals from the Jacobian, gamma reported as fixed, never a confident value."""
    one = [r for r in nominal_runs if abs(abs(r.meta["valve_test"]["current_ma"]) - 6.0) < 0.01]
    ident = identify(one)
    unc = ident.uncertainty["joints"]["1"]
    assert unc["method"].startswith("the fit's Jacobian")
    assert unc["gamma"] == {"value": ident_mod.GAMMA_DEFAULT, "fixed": True, "ci95": None}
    for ch in "ab":
        for d in ("fill", "exhaust"):
            for c, (lo, hi) in zip(unc[ch][d]["poly_w"], unc[ch][d]["ci95"]):
                assert lo < c < hi
    assert any("Jacobian" in n for n in ident.notes)
    assert ident.validation["joints"] == {} and any("nothing to hold out" in n for n in ident.notes)


def test_a_fitted_valve_keeps_simulate_within_the_band(tmp_path, power_iso_fills, capsys):
    """Issue 12: the valve.json fitted to an ISO 6358 valve, used by `simulate --set valve_file=...`,
    never drives a chamber past the supply or below atmosphere (it did: 49 kPa within 0.1 s)."""
    from lab.__main__ import main

    ident = identify(list(power_iso_fills.values()), validate=False, intervals=False)
    valve, _ = write_outputs(ident, tmp_path / "fit")
    for experiment in ("valve_fill", "valve_exhaust"):
        out = tmp_path / f"{experiment}.csv"
        argv = ["simulate", experiment, "--plant", "ideal", "--out", str(out), "--duration", "3"]
        argv += ["--set", f"valve_file={valve}", "--set", "current_ma=10", "--set", "sensor_noise=false"]
        assert main(argv) == 0
        captured = capsys.readouterr()
        assert "outside" not in captured.out + captured.err
        run = read_run(out)
        for col in ("pa1", "pb1"):
            assert P_ATM - 1.0 <= run[col].min() and run[col].max() <= PS0 + 1.0, (experiment, col)


def test_orifice_law_fits_the_iso_valve_better_than_ours(iso, nominal):
    """ISO 6358 with b = 0.3 has (14)'s shape (choked, then an elliptic fall); the paper's valve has not."""
    for d in ("fill", "exhaust"):
        assert iso.path(1, "a", d).orifice_per_current_rms_pct < nominal.path(1, "a", d).orifice_per_current_rms_pct


# ------------------------------------------------------------------------- outputs and CLI


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="identify-valve")
    ident_mod.add_arguments(parser)
    return parser.parse_args(argv)


def test_write_outputs(nominal, tmp_path):
    out = tmp_path / "new" / "dir"
    valve, report = write_outputs(nominal, out)
    assert valve == out / "valve.json" and report == out / "report.html"
    doc = json.loads(valve.read_text())
    assert doc["format"] == "pneumatic-valve/1"
    assert doc["joints"]["1"]["gamma"] == nominal.joints[1].gamma
    assert "validation" in doc and "uncertainty" in doc
    assert read_valve_file(valve, PARAMS).valves[0].fill_a_w == nominal.path(1, "a", "fill").poly_w
    text = report.read_text()
    assert text.count("data:image/png;base64,") == 4
    assert "Held-out validation" in text and "95 % intervals" in text
    assert "http://" not in text and "https://" not in text  # readable offline
    assert "Fig. 2" in text and "Fig. 3" in text
    assert sorted(p.name for p in out.iterdir()) == ["report.html", "valve.json"]
    figs = ident_mod.figure_pngs(nominal)
    assert [cap[:6] for cap, _ in figs] == ["Fig. 2", "Fig. 3", "Effect"]
    assert all(png.startswith(b"\x89PNG\r\n") for _, png in figs)


def test_run_writes_valve_json_and_report(nominal_runs, tmp_path, capsys):
    few = [r.csv_path for r in nominal_runs if r.meta["valve_test"]["chamber"] == "a"][:3]
    out = tmp_path / "out"
    assert ident_mod.run(parse(*map(str, few), "--out", str(out), "--gamma", "0.15")) == 0
    assert (out / "valve.json").is_file() and (out / "report.html").is_file()
    captured = capsys.readouterr()
    assert "gamma 0.1500 (fixed)" in captured.out and captured.err == ""


def test_run_on_a_malformed_csv_returns_2_and_writes_nothing(nominal_runs, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    good = nominal_runs[0].csv_path
    bad.write_text(good.read_text().replace("\n", "\nx,", 1))
    bad.with_suffix(".json").write_text(good.with_suffix(".json").read_text())
    out = tmp_path / "out"
    assert ident_mod.run(parse(str(good), str(bad), "--out", str(out))) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "bad.csv" in err
    assert not out.exists()


def test_run_on_a_torque_sine_run_returns_2(tmp_path, capsys):
    result, meta = ex.run_torque_sine(ex.TorqueSineSettings(duration_s=0.1), ex.PlantSettings())
    write_run(tmp_path / "sine.csv", result.columns, meta)
    out = tmp_path / "out"
    assert ident_mod.run(parse(str(tmp_path / "sine.csv"), "--out", str(out))) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "sine.csv" in err and "torque_sine" in err
    assert not out.exists()


def test_arguments(tmp_path):
    args = parse("a.csv", "b.csv", "--out", "d")
    assert args.runs == [Path("a.csv"), Path("b.csv")] and args.out == Path("d") and args.gamma is None
    for argv in (("a.csv",), ("--out", "d"), ("a.csv", "--out", "d", "--gamma", "1.0"), ("a.csv", "--out", "d", "--gamma", "x")):
        with pytest.raises(SystemExit) as e:
            parse(*argv)
        assert e.value.code == 2


@dataclass(frozen=True)
class SupplySag(Effect):
    """The supply dips by ``depth`` at the start of the run and recovers with ``tau_s`` (test only)."""

    depth: float = 0.10
    tau_s: float = 0.6

    name = "test_supply_sag"

    def supply(self, sig, e, de) -> None:
        sig.ps *= 1.0 - self.depth * math.exp(-sig.t / self.tau_s)


def without(run, *names: str, rows: slice | np.ndarray = slice(None)):
    """``run`` with columns removed and only ``rows`` kept."""
    return Run(run.csv_path, {k: v[rows] for k, v in run.columns.items() if k not in names}, run.meta)


def test_a_sagging_supply_is_taken_from_the_ps_column(tmp_path):
    runs = []
    for n, i in enumerate((3.0, 6.0, 10.0)):
        s = ex.ValveTestSettings(1, "a", i, 3.0)
        result, meta = ex.run_valve_test("valve_fill", s, ex.PlantSettings(), n, effects=(SupplySag(),))
        write_run(tmp_path / f"sag{n}.csv", result.columns, meta)
        runs.append(read_run(tmp_path / f"sag{n}.csv"))
    assert np.min(runs[0]["ps"]) < 0.92 * PS0
    p = np.linspace(P_ATM, PS0, 200)
    true = poly(VALVE.fill_a_w, p)

    def deviation(rs) -> float:
        fit = identify(rs, gamma=0.15).path(1, "a", "fill")
        return float(np.max(np.abs(poly(fit.poly_w, p) - true)) / np.max(true))

    with_ps, without_ps = deviation(runs), deviation([without(r, "ps") for r in runs])
    assert with_ps < 0.02
    assert without_ps > 3 * with_ps  # the sidecar's regulator setting misses the sag


def test_uneven_sampling_and_rows_at_another_current(nominal_runs):
    run = nominal_runs[2]  # 6 mA fill of chamber a
    ref = flow_samples(run, PARAMS)
    keep = np.ones(run.n_samples, bool)
    keep[::7] = False  # uneven sampling: resampled onto a uniform grid
    uneven = flow_samples(without(run, rows=keep), PARAMS)
    common = np.intersect1d(np.round(ref.t_s, 6), np.round(uneven.t_s, 6))
    assert len(common) > 0.8 * len(ref.t_s)
    a = np.interp(common, ref.t_s, ref.u_w)
    b = np.interp(common, uneven.t_s, uneven.u_w)
    assert np.sqrt(np.mean((a - b) ** 2)) < 0.01 * ref.u_w.max()
    # rows logged at another current (a pre-roll at 0 mA) are not flow samples of the test
    cols = dict(run.columns)
    cols["i1"] = cols["i1"].copy()
    cols["i1"][:100] = 0.0
    pre = flow_samples(Run(run.csv_path, cols, run.meta), PARAMS)
    assert pre.t_s[0] >= run.t[100 + pre.window // 2] - 1e-9


def test_run_with_an_unwritable_out_returns_1(nominal_runs, tmp_path, capsys):
    (tmp_path / "file").write_text("")
    assert ident_mod.run(parse(str(nominal_runs[2].csv_path), "--out", str(tmp_path / "file"))) == 1
    assert capsys.readouterr().err.startswith("error: ")
