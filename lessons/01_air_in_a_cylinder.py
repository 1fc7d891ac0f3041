"""Lesson 1: Air in a cylinder — the chamber model, the fill test, the orifice law and the fitted surfaces."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from lab.lessons import Lesson, Objective, Step, main, torque_peak_pct
from lab.model.valve import current_shape
from lab.params import load_params

#: the objective: at a supply of at most P_MAX_PA, a sine of at least F_MIN_HZ tracked within PEAK_PCT
P_MAX_PA, F_MIN_HZ, PEAK_PCT = 450e3, 2.0, 10.0


def objective(engine):
    s = engine.settings
    if s.mode != "torque_sine" or s.p_supply_pa > P_MAX_PA:
        return False, f"Switch to the torque sine and lower the supply to {P_MAX_PA / 1e3:g} kPa abs or less."
    if s.frequency_hz < F_MIN_HZ - 0.05:
        return False, f"Now ask the valve for more flow: raise the frequency to {F_MIN_HZ:g} Hz (step 3)."
    pct, first = torque_peak_pct(engine)
    if pct is None:
        return False, first
    if pct > PEAK_PCT:
        return False, (
            f"Peak error {pct:.0f} % of the amplitude: dP/dt in (6) is proportional to the valve's flow, and the "
            f"largest flow (15) falls with P_s: is the supply near 400 kPa, the frequency near {F_MIN_HZ:g} Hz?"
        )
    return True, (
        f"Tracking within {pct:.0f} % at {s.frequency_hz:g} Hz on {s.p_supply_pa / 1e3:.0f} kPa: the inversion uses "
        "the measured supply, so (15) adapts to it."
    )


def headless(out: Path):
    from lab.identify import figure_pngs, identify, validation_png
    from lab.logs import read_run, write_run
    from lab.sim import experiments as ex

    params = load_params()
    valve, cyl, air = params.valves[0], params.cylinders[0], params.air
    paths = []
    for experiment in ("valve_fill", "valve_exhaust"):
        for i_ma in (2.0, 4.0, 6.0, 8.0, 10.0):
            s = ex.ValveTestSettings(
                current_ma=i_ma, duration_s=min(8.0, 3.2 * current_shape(0.6, 0.15) / current_shape(i_ma / 10, 0.15))
            )
            result, meta = ex.run_valve_test(experiment, s, ex.PLANTS["ideal"], seed=len(paths))
            path = out / f"{experiment}_{i_ma:g}mA.csv"
            write_run(path, result.columns, meta)
            paths.append(path)
    ident = identify([read_run(p) for p in paths])
    for (_caption, png), name in zip(figure_pngs(ident), ("fig2_orifice.png", "fig3_surfaces.png", "area.png"), strict=True):
        (out / name).write_bytes(png)
    (out / "heldout.png").write_bytes(validation_png(ident)[1])  # each current predicted by a fit on the others
    # MODEL.md §8.4 check 5: x(t) = (Q-1)/(Q+bf), 90 % of the rise at 1.78 s for 6 mA into the J1 chamber
    run = read_run(out / "valve_fill_6mA.csv")
    x0 = air.p_atm_pa / air.p_supply_pa
    x90 = x0 + 0.9 * (1.0 - x0)
    t90 = float(run.t[(run["pa1"] / air.p_supply_pa) >= x90][0])
    v = cyl.area_m2 * cyl.stroke_m + cyl.dead_volume_a_m3
    beta_f, n_f = 1.25, (1 - x0) * (1 + 1.25 * x0)
    a = (air.k - 1) * 1650.0 * current_shape(6.0 / 10.0, valve.gamma) / (v * air.p_supply_pa * n_f)
    q90 = (x90 + beta_f) / (1 - x90)  # invert x = (Q-1)/(Q+bf)
    t90_closed = math.log(q90 * (1 - x0) / (1 + beta_f * x0)) / ((1 + beta_f) * a)
    fill = ident.path(1, "a", "fill")
    held = ident.validation["joints"]["1"]["a"]["fill"]["surfaces"]["held_out_pct"]
    g_lo, g_hi = ident.uncertainty["joints"]["1"]["gamma"]["ci95"]
    return [
        (
            "90 % of the 6 mA fill",
            abs(t90 - t90_closed) < 0.05 * t90_closed,
            f"{t90:.2f} s measured, {t90_closed:.2f} s closed form",
        ),
        (
            "the orifice law (14) misfits",
            min(fill.orifice_by_current_pct) >= 10,
            f"{min(fill.orifice_by_current_pct):.1f} % of peak at worst",
        ),
        (
            "the surfaces (15)-(16) fit",
            max(fill.surface_by_current_pct) <= 3,
            f"{max(fill.surface_by_current_pct):.2f} % of peak",
        ),
        (
            "the surfaces predict currents they were not fitted on",
            held <= 1.0,
            f"{held:.2f} % of peak, each current held out in turn; gamma {ident.joints[1].gamma:.3f} "
            f"(95 % interval {g_lo:.3f} to {g_hi:.3f})",
        ),
    ]


LESSON = Lesson(
    number=1,
    title="Air in a cylinder",
    goals=(
        "write the chamber's pressure equation (6) and see which terms move it",
        "read a fill test: why the pressure rises fast, then slowly",
        "see why the theoretical orifice law (14) misfits the valve and the fitted surfaces (15)-(16) do not",
    ),
    steps=(
        Step(
            "The pressure of chamber A obeys (6): dP/dt = (k-1)/V · u − k P (dV/dt)/V. With the piston held "
            "still the second term vanishes and dP/dt is proportional to the valve's flow u. Watch the pressure "
            "plot while the torque sine runs at 1 Hz.",
            {"mode": "torque_sine", "frequency_hz": 1.0, "p_supply_pa": 790825.0},
        ),
        Step(
            "The fill surface (15) scales with the supply pressure. Lower the supply (Plant → Supply) to "
            "400 kPa: the valve has less authority, yet the nonlinear law keeps tracking because it inverts "
            "(15) with the measured P_s; the proportional law, whose gain knows nothing of P_s, lags further.",
            {"p_supply_pa": 400e3},
        ),
        Step(
            "Ask for twice the flow: at 2 Hz the chamber pressures must change twice as fast, and by (6) dP/dt is "
            "proportional to the flow u. At 400 kPa the nonlinear law still tracks within a few %; press Check. "
            "(Outside the browser, `python lessons/01_air_in_a_cylinder.py --headless --out DIR` runs the fill tests "
            "of Figs. 2-3 and draws `heldout.png`: each current predicted by surfaces fitted on the other currents, "
            "the honest test of a fit.)",
            {"frequency_hz": 2.0},
        ),
    ),
    objective=Objective(
        f"With the supply at {P_MAX_PA / 1e3:g} kPa abs or less, track a {F_MIN_HZ:g} Hz sine with the nonlinear law's "
        f"peak error below {PEAK_PCT:g} %.",
        objective,
    ),
    questions=(
        "Why is the start of a fill choked, and at what chamber pressure does it stop being choked in (14)?",
        "Why does the fitted fill flow fall to zero at P_s with a finite slope, when (14)'s does not?",
        "What would a chamber volume twice as large do to the 90 % fill time?",
    ),
    headless=headless,
    baseline={},  # the lab's defaults: the torque sine at 1 Hz on the realistic plant
)

if __name__ == "__main__":
    sys.exit(main(LESSON))
