"""``python -m lab reproduce --out DIR``: the paper's experiments E1-E4 (MODEL.md §6), with
numbers, figures in the style of its Figs. 2-4, 6-8 and 10-15, and a table of claims.

Writes ``DIR/results.json``, ``DIR/claims.md``, ``DIR/fig*.png`` and the E1 runs under
``DIR/e1_runs/``. Every figure and number is computed from the logged (measured) signals, as
anyone could from the runs. ``--quick`` runs a short version (fewer currents, shorter runs)
for the test suite.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from lab.control.hybrid import estimate_tip_force_n
from lab.errors import SimulationDiverged
from lab.logs import read_run, write_run
from lab.model.actuator import torque_nm
from lab.model.arm import ArmModel
from lab.model.valve import current_shape
from lab.params import load_params
from lab.report_files import write_text_atomic
from lab.sim import experiments as ex
from lab.sim import motion_experiments as mx

BENCH, IDEAL = ex.PLANTS["bench"], ex.PLANTS["ideal"]
E2_FREQUENCIES_HZ = (1, 2, 5)
KP_SWEEP_MA_PER_NM = (0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0)
STROKE_POSITIONS = (0.03, 0.5, 0.97)
#: A proportional gain is stable at a stroke position when the held 5 N m step shows less than
#: this peak-to-peak torque over its last 0.5 s (the noise floor is about 0.35 N m) [N m].
LIMIT_CYCLE_PTP_NM = 1.0


@dataclass
class Context:
    out: Path
    quick: bool
    log: callable

    def figure(self, name: str) -> Path:
        return self.out / name


def measured_torques(cols) -> np.ndarray:
    """tau_hat = r A (P_a - P_b) of each joint from the logged pressures, shape (n, 3) [N m]."""
    params = load_params()
    return np.stack([torque_nm(params.cylinders[j], cols[f"pa{j + 1}"], cols[f"pb{j + 1}"]) for j in range(3)], axis=1)


def tip_and_force_estimate(arm: ArmModel, cols, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """From a run's logged columns: the tip path [m] and the pressure-based force on the table
    F_hat [N] (§5.6) at every row, with qd from differencing the encoder angles; shapes (n, 3)."""
    q = np.stack([cols["q1"], cols["q2"], cols["q3"]], axis=1)
    qd = np.vstack([np.zeros(3), np.diff(q, axis=0) * rate_hz])
    tau = measured_torques(cols)
    f_hat = np.array([estimate_tip_force_n(arm, q[k], qd[k], tau[k]) for k in range(len(q))])
    return np.array([arm.tip_position(qk) for qk in q]), f_hat


# ----------------------------------------------------------------------------------- E1


def e1(ctx: Context) -> dict:
    """Valve fill identification (Figs. 2-3): 20 currents per direction on joint 1, chamber A."""
    from lab.identify import figure_pngs, identify, write_outputs

    run_dir = ctx.out / "e1_runs"
    run_dir.mkdir(exist_ok=True)
    currents = (2.0, 4.0, 6.0, 8.0, 10.0) if ctx.quick else tuple(0.5 * k for k in range(1, 21))
    valve = load_params().valves[0]
    paths = []
    for experiment in ("valve_fill", "valve_exhaust"):
        for i_ma in currents:
            # long enough for 99 % of the rise (3.2 s at 6 mA, MODEL.md §6), scaled by h(s)
            rise_s = 3.2 * current_shape(0.6, valve.gamma) / current_shape(i_ma / 10.0, valve.gamma)
            s = ex.ValveTestSettings(joint=1, chamber="a", current_ma=i_ma, duration_s=min(rise_s, 8.0 if ctx.quick else 25.0))
            result, meta = ex.run_valve_test(experiment, s, BENCH, seed=len(paths))
            path = run_dir / f"{experiment}_{i_ma:04.1f}mA.csv"
            write_run(path, result.columns, meta)
            paths.append(path)
        ctx.log(f"E1: {len(currents)} {experiment} runs written")
    ident = identify([read_run(p) for p in paths])
    fill, exhaust = ident.path(1, "a", "fill"), ident.path(1, "a", "exhaust")
    write_outputs(ident, ctx.out / "e1_identification")  # valve.json and report.html, as identify-valve writes
    names = ("fig02_orifice_fit.png", "fig03_surface_fit.png", "fig02b_orifice_area.png")
    for name, (_, png) in zip(names, figure_pngs(ident), strict=True):
        ctx.figure(name).write_bytes(png)
    # Fig. 2 compares (14) with one current's fill: the misfit is that run's RMS over its own peak
    at_6ma = fill.currents_ma.index(min(fill.currents_ma, key=lambda c: abs(c - 6.0)))
    return {
        "orifice_misfit_pct": float(np.median(fill.orifice_by_current_pct)),
        "orifice_misfit_by_current_pct": dict(
            zip((f"{c:g}" for c in fill.currents_ma), fill.orifice_by_current_pct, strict=True)
        ),
        "orifice_misfit_at_6ma_pct": fill.orifice_by_current_pct[at_6ma],
        "orifice_misfit_pooled_pct": fill.orifice_per_current_rms_pct,
        "orifice_linear_area_misfit_pct": fill.orifice_rms_pct,
        "surface_misfit_pct": float(np.median(fill.surface_by_current_pct)),
        "surface_misfit_worst_current_pct": float(np.max(fill.surface_by_current_pct)),
        "surface_misfit_worst_current_ma": fill.currents_ma[int(np.argmax(fill.surface_by_current_pct))],
        "surface_misfit_by_current_pct": dict(
            zip((f"{c:g}" for c in fill.currents_ma), fill.surface_by_current_pct, strict=True)
        ),
        "surface_misfit_pooled_pct": fill.surface_rms_pct,
        "area_linearity_pct": fill.area_linearity_pct,
        "exhaust": {
            "orifice_misfit_pct": exhaust.orifice_per_current_rms_pct,
            "surface_misfit_pct": exhaust.surface_rms_pct,
            "area_linearity_pct": exhaust.area_linearity_pct,
        },
        "gamma": ident.joints[1].gamma,
        "fill_poly_w": list(fill.poly_w),
        "n_runs": len(paths),
    }


# ----------------------------------------------------------------------------------- E2


def _peak_error_pct(result, amplitude_nm: float, skip_s: float) -> tuple[float, np.ndarray]:
    c = result.columns
    err = measured_torques(c)[:, 0] - c["tau_ref1"]
    return float(np.max(np.abs(err[c["t"] >= skip_s])) / amplitude_nm * 100.0), err


def _limit_cycle_ptp_nm(kp: float, stroke: float, duration_s: float) -> float:
    s = ex.TorqueSineSettings(controller="proportional", kp_ma_per_nm=kp, amplitude_nm=0.0, offset_nm=5.0)
    try:
        result, _ = ex.run_torque_sine(replace(s, stroke_fraction=stroke, duration_s=duration_s), BENCH)
    except SimulationDiverged:
        return math.inf
    c = result.columns
    tau = measured_torques(c)[:, 0]
    return float(np.ptp(tau[c["t"] >= duration_s - 0.5]))


def e2(ctx: Context) -> dict:
    """Torque tracking, arm held still (Fig. 4): nonlinear law (17) vs the best proportional law."""
    from lab import figures  # matplotlib loads only when figures are drawn

    amp, dur = 10.0, (2.0 if ctx.quick else 4.0)
    sweep = {}
    for kp in KP_SWEEP_MA_PER_NM:
        sweep[kp] = [_limit_cycle_ptp_nm(kp, sf, 1.5) for sf in STROKE_POSITIONS]
    stable = [kp for kp, ptps in sweep.items() if max(ptps) < LIMIT_CYCLE_PTP_NM]
    kp_best = max(stable) if stable else min(KP_SWEEP_MA_PER_NM)
    ctx.log(f"E2: proportional sweep done, largest gain stable over the stroke {kp_best} mA/(N m)")
    out = {"nonlinear_peak_err_pct": {}, "proportional_peak_err_pct": {}, "proportional_gain_ma_per_nm": kp_best}
    traces = {}
    for f in E2_FREQUENCIES_HZ:
        for name, ctrl in (
            ("nonlinear", {"controller": "nonlinear"}),
            ("proportional", {"controller": "proportional", "kp_ma_per_nm": kp_best}),
        ):
            s = ex.TorqueSineSettings(frequency_hz=float(f), amplitude_nm=amp, duration_s=dur, **ctrl)
            result, _ = ex.run_torque_sine(s, BENCH)
            pct, err = _peak_error_pct(result, amp, skip_s=1.0)
            out[f"{name}_peak_err_pct"][str(f)] = pct
            traces[(name, f)] = (result.columns["t"], result.columns["tau_ref1"], measured_torques(result.columns)[:, 0], err)
        ctx.log(
            f"E2: {f} Hz: nonlinear {out['nonlinear_peak_err_pct'][str(f)]:.1f} %, "
            f"proportional {out['proportional_peak_err_pct'][str(f)]:.1f} %"
        )
    # the ideal plant: a 5 N m step, e(t) = e(0) exp(-K t) (18)-(19)
    k = 40.0
    s = ex.TorqueSineSettings(amplitude_nm=0.0, offset_nm=5.0, k_tau_per_s=k, duration_s=0.5)
    result, _ = ex.run_torque_sine(s, replace(IDEAL, sensor_noise=False, rate_hz=2000.0))
    c = result.columns
    e = measured_torques(c)[:, 0] - c["tau_ref1"]
    band = (np.abs(e) < 0.8 * abs(e[0])) & (np.abs(e) > 0.05 * abs(e[0]))
    rate = -np.polyfit(c["t"][band], np.log(np.abs(e[band])), 1)[0]
    out["ideal_decay_rate_per_s"] = float(rate)
    out["ideal_decay_rate_error_pct"] = float(abs(rate - k) / k * 100.0)
    out["kp_sweep"] = {str(kp): dict(zip((str(sf) for sf in STROKE_POSITIONS), ptps, strict=True)) for kp, ptps in sweep.items()}
    out["kp_sweep_criterion"] = (
        f"peak-to-peak torque over the last 0.5 s of a held 5 N m step < {LIMIT_CYCLE_PTP_NM} N m at every stroke position"
    )
    figures.torque_tracking(traces, E2_FREQUENCIES_HZ, kp_best, ctx.figure("fig04_torque_tracking.png"))
    figures.kp_sweep(sweep, STROKE_POSITIONS, LIMIT_CYCLE_PTP_NM, ctx.figure("fig04b_kp_sweep.png"))
    figures.decay(c["t"], e, k, rate, ctx.figure("fig04c_ideal_decay.png"))
    return out


# ----------------------------------------------------------------------------------- E3


def tracking_rms_deg(cols) -> list[float]:
    """RMS of q - q_ref per joint over a run's logged columns [deg]."""
    return [float(np.degrees(np.sqrt(np.mean((cols[f"q{j}"] - cols[f"q_ref{j}"]) ** 2)))) for j in (1, 2, 3)]


def e3(ctx: Context) -> dict:
    """Five-pose trajectory (Figs. 5-8), both outer loops on the bench plant, and the ideal plant."""
    from lab import figures  # matplotlib loads only when figures are drawn

    out, runs = {}, {}
    for outer in mx.OUTER_LOOPS:
        for plant_name, plant in (("bench", BENCH), ("ideal", IDEAL)):
            result, _ = mx.run_trajectory(mx.TrajectorySettings(outer=outer), plant)
            runs[(outer, plant_name)] = result.columns
            key = f"{outer}_rms_deg" if plant_name == "bench" else f"ideal_{outer}_rms_deg"
            out[key] = tracking_rms_deg(result.columns)
        ctx.log(f"E3: {outer}: bench {np.round(out[f'{outer}_rms_deg'], 2).tolist()} deg")
    out["ideal_rms_deg"] = [
        max(a, b) for a, b in zip(out["ideal_slotine_li_rms_deg"], out["ideal_computed_torque_rms_deg"], strict=True)
    ]
    figures.trajectory(
        runs,
        ctx.figure("fig06_trajectory.png"),
        ctx.figure("fig07_errors_slotine_li.png"),
        ctx.figure("fig08_errors_computed_torque.png"),
    )
    return out


# ----------------------------------------------------------------------------------- E4


def e4(ctx: Context) -> dict:
    """Circle on the table at 50 N and 220 N (Figs. 10-15): sensor, pressure estimate, tracking."""
    from lab import figures  # matplotlib loads only when figures are drawn

    arm, params = ArmModel(), load_params()
    capacity = np.array(
        [c.pulley_radius_m * c.area_m2 * (params.air.p_supply_pa - params.air.p_atm_pa) for c in params.cylinders]
    )
    out = {}
    for n_fig, force in ((10, 50.0), (13, 220.0)):
        s = mx.HybridSettings(force_n=force, laps=1.0 if ctx.quick else 3.0)
        result, _ = mx.run_hybrid_force(replace(s, duration_s=1e9), BENCH)
        c = result.columns
        t = c["t"]
        tau = measured_torques(c)
        tip, f_hat = tip_and_force_estimate(arm, c, BENCH.rate_hz)
        sel = t >= 2.0  # after the force ramp and the speed ramp
        sensor_n = -c["fz"][sel]
        est_err = f_hat[sel, 2] - c["fz"][sel]
        xy_err = np.hypot(tip[sel, 0] - c["x_ref"][sel], tip[sel, 1] - c["y_ref"][sel])
        usage = np.max(np.abs(tau[sel]) / capacity, axis=0)
        out[str(int(force))] = {
            "sensor_mean_n": float(np.mean(sensor_n)),
            "sensor_min_n": float(np.min(sensor_n)),
            "sensor_max_n": float(np.max(sensor_n)),
            "estimate_rms_err_n": float(np.sqrt(np.mean(est_err**2))),
            "xy_rms_mm": float(1000.0 * np.sqrt(np.mean(xy_err**2))),
            "torque_use_of_capacity_pct": (100.0 * usage).tolist(),
            "pressure_range_kpa": [
                float(min(c[f"p{s}{j}"].min() for s in "ab" for j in (1, 2, 3)) / 1e3),
                float(max(c[f"p{s}{j}"].max() for s in "ab" for j in (1, 2, 3)) / 1e3),
            ],
        }
        r = out[str(int(force))]
        ctx.log(
            f"E4: {force:g} N: sensor {r['sensor_mean_n']:.1f} N, "
            f"estimate RMS error {r['estimate_rms_err_n']:.1f} N, xy {r['xy_rms_mm']:.1f} mm"
        )
        figures.hybrid(
            t,
            c,
            tip,
            f_hat,
            force,
            [ctx.figure(f"fig{n_fig + k}_{force:g}N_{name}.png") for k, name in enumerate(("path", "force", "pressures"))],
        )
    return out


# ------------------------------------------------------------------------------- claims


def claims(results: dict) -> list[tuple[str, str, str, bool]]:
    """(experiment, the paper's claim / the issue's bound, our figure, whether it holds)."""
    e1, e2, e3, e4 = results["E1"], results["E2"], results["E3"], results["E4"]
    rows = [
        (
            "E1",
            "(14) fits the fill data poorly: misfit >= 10 % of peak flow (median over currents, each of its own peak)",
            f"{e1['orifice_misfit_pct']:.1f} % ({e1['orifice_misfit_at_6ma_pct']:.1f} % at 6 mA)",
            e1["orifice_misfit_pct"] >= 10,
        ),
        (
            "E1",
            "the quadratic surfaces (15)-(16) fit well: <= 3 % of peak flow (median over currents, the same measure)",
            f"{e1['surface_misfit_pct']:.2f} % (worst {e1['surface_misfit_worst_current_pct']:.1f} % "
            f"at {e1['surface_misfit_worst_current_ma']:.1f} mA)",
            e1["surface_misfit_pct"] <= 3,
        ),
        (
            "E1",
            "A_e roughly linear in current",
            f"{e1['area_linearity_pct']:.1f} % max deviation",
            e1["area_linearity_pct"] <= 10,
        ),
        (
            "E2",
            "nonlinear law: tiny error at 1 Hz (<= 5 % peak)",
            f"{e2['nonlinear_peak_err_pct']['1']:.1f} %",
            e2["nonlinear_peak_err_pct"]["1"] <= 5,
        ),
        (
            "E2",
            "nonlinear law: about 15 % peak at 5 Hz (5-30 %)",
            f"{e2['nonlinear_peak_err_pct']['5']:.1f} %",
            5 <= e2["nonlinear_peak_err_pct"]["5"] <= 30,
        ),
        (
            "E2",
            "best proportional law fails at 5 Hz (>= 50 % peak)",
            f"{e2['proportional_peak_err_pct']['5']:.0f} % at K_P = {e2['proportional_gain_ma_per_nm']:g} mA/(N m)",
            e2["proportional_peak_err_pct"]["5"] >= 50,
        ),
        (
            "E2",
            "ideal plant: e(t) = e(0) exp(-K t), rate within 10 %",
            f"{e2['ideal_decay_rate_error_pct']:.1f} % off K",
            e2["ideal_decay_rate_error_pct"] <= 10,
        ),
    ]
    for outer in mx.OUTER_LOOPS:
        rms = e3[f"{outer}_rms_deg"]
        rows.append(
            (
                "E3",
                f"{outer}: RMS 1-3 deg per joint (bound 0.3-3)",
                ", ".join(f"{v:.2f}" for v in rms) + " deg",
                all(0.3 <= v <= 3 for v in rms),
            )
        )
    rows.append(
        (
            "E3",
            "ideal plant: RMS below 0.05 deg",
            ", ".join(f"{v:.3f}" for v in e3["ideal_rms_deg"]) + " deg",
            max(e3["ideal_rms_deg"]) < 0.05,
        )
    )
    for force in ("50", "220"):
        r = e4[force]
        f = float(force)
        rows.append(
            (
                "E4",
                f"{force} N: sensor force near the command (within 10 %)",
                f"{r['sensor_mean_n']:.1f} N",
                abs(r["sensor_mean_n"] - f) <= 0.1 * f,
            )
        )
        rows.append(
            (
                "E4",
                f"{force} N: pressure estimate close to the sensor (<= 10 N RMS)",
                f"{r['estimate_rms_err_n']:.1f} N RMS",
                r["estimate_rms_err_n"] <= 10,
            )
        )
        rows.append(("E4", f"{force} N: in-plane tracking (reported)", f"{r['xy_rms_mm']:.1f} mm RMS", True))
    use = max(e4["220"]["torque_use_of_capacity_pct"])
    rows.append(
        (
            "E4",
            "220 N is just under the maximum possible force",
            f"joints use up to {use:.0f} % of their torque capacity",
            use < 100,
        )
    )
    return rows


def claims_markdown(rows) -> str:
    lines = ["| experiment | claim | ours | holds |", "|---|---|---|---|"]
    lines += [f"| {e} | {c} | {v} | {'yes' if ok else '**no**'} |" for e, c, v, ok in rows]
    return "\n".join(lines) + "\n"


def reproduce(out_dir: Path, quick: bool = False, log=print) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    ctx = Context(out_dir, quick, log)
    results = {}
    t0 = time.perf_counter()
    for name, fn in (("E1", e1), ("E2", e2), ("E3", e3), ("E4", e4)):
        results[name] = fn(ctx)
        log(f"{name} done ({time.perf_counter() - t0:.0f} s)")
    results["quick"] = quick
    rows = claims(results)
    results["claims_hold"] = all(ok for *_, ok in rows)
    write_text_atomic(out_dir / "results.json", json.dumps(results, indent=2) + "\n")
    write_text_atomic(out_dir / "claims.md", claims_markdown(rows))
    return results


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", required=True, type=Path, metavar="DIR", help="folder for results.json, claims.md and the figures"
    )
    parser.add_argument("--quick", action="store_true", help="a short version (fewer valve currents, one lap): about a minute")


def run(args: argparse.Namespace) -> int:
    results = reproduce(args.out, args.quick, log=lambda s: print(s, file=sys.stderr))
    print((args.out / "claims.md").read_text(), end="")
    print(f"wrote {args.out / 'results.json'}, {args.out / 'claims.md'} and the figures")
    if not results["claims_hold"]:
        print("some claims do not hold: see claims.md", file=sys.stderr)
    return 0
