"""The outputs of ``real-data``: JSON documents, honest one-line summaries and self-contained HTML reports
(the figures are :mod:`lab.realdata.figures`').

``friction.json`` / ``friction.html`` for :mod:`lab.realdata.friction_fit`, ``leakage.json`` /
``leakage.html`` for :mod:`lab.realdata.leakage_fit`. Everything is rendered in memory first;
:func:`write_outputs` then writes each file atomically (a temporary file beside it, moved there),
so a failure leaves the directory as it was.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np

from lab.params import RobotParams, load_params
from lab.realdata import friction_fit as ff
from lab.realdata import leakage_fit as lf
from lab.realdata.figures import friction_figures, leakage_figures
from lab.realdata.readers import GAP_FACTOR, VELOCITY_POLYORDER
from lab.report_files import figures_html, write_texts_atomic

FRICTION_FORMAT = "lab-real-data-friction/1"
LEAKAGE_FORMAT = "lab-real-data-leakage/1"
SOURCE = "shared/data/evazillen (EvaZillen/3D-printed-pneumatic-actuator, CC0 1.0; see SOURCE.md there)"
MODEL_WORDS = {
    "coulomb": "Coulomb",
    "coulomb+viscous": "Coulomb + viscous",
    "coulomb+stribeck": "Stribeck (no viscous)",
    "coulomb+load": "Coulomb + pressure term",
    "coulomb+viscous+stribeck": "Stribeck + viscous (§7.1 without mu_L)",
    "coulomb+viscous+load": "Coulomb + viscous + pressure term",
    "coulomb+stribeck+load": "Stribeck + pressure term",
    "coulomb+viscous+stribeck+load": "§7.1 in full (Stribeck + viscous + mu_L)",
}


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


# ----------------------------------------------------------------------------- friction


def seal_summary(a: ff.SealAnalysis) -> str:
    """One sentence, the verdict first: whether any model beats Coulomb friction at the held-out pressure by
    more than the data's noise, by how much, and how much of that the best single effect removes
    ("most" only above half; a difference within the noise is "no difference")."""
    best, base = a.best, a.baseline
    where = f"{a.seal} at the held-out {a.holdout_bar:g} bar"
    if not a.beats_coulomb:
        text = (
            f"{where}: no model beats Coulomb friction ({base.holdout_rms_n:.2f} N RMS) by more than the data's "
            f"noise ({a.noise_n:.2f} N)"
        )
        if best.name != ff.BASELINE:
            text += f"; the best, {best.name}, makes no difference ({best.holdout_rms_n:.2f} N)"
        return text
    text = (
        f"{where}: best {best.name} {best.holdout_rms_n:.2f} N RMS, Coulomb {base.holdout_rms_n:.2f} N "
        f"(margin {a.margin_n:.2f} N, {a.margin_pct:.0f} %; noise {a.noise_n:.2f} N)"
    )
    dom = a.dominant_effect
    if dom is None:
        return text + "; no effect added alone to Coulomb friction makes a difference beyond the noise"
    red = a.reduction_alone_n(dom)
    share = red / a.margin_n
    words = ff.EFFECT_WORDS[dom].split(" (")[0]
    if share > 0.5:
        return text + f"; {words} removes most of the gap: {red:.2f} N, {100 * share:.0f} %"
    return text + f"; the best single effect, {words}, removes {red:.2f} N, {100 * share:.0f} % of the gap"


def _flagged(fit: ff.ModelFit) -> set[str]:
    return {p for flag in fit.not_identifiable for p in flag["params"]}


def friction_document(analyses: list[ff.SealAnalysis], params: RobotParams | None = None) -> dict:
    """The ``friction.json`` document (keys in the module docstring of the command)."""
    params = params or load_params()
    seals = {}
    holdout = analyses[0].holdout_bar if analyses else None
    for a in analyses:
        best = a.best
        bore_m, bore_how = ff.scaling_bore_m(a, best.law)
        pressures = sorted({r.run.nominal_bar for r in a.runs})
        scaled = ff.scaled_to_arm(best.law, bore_m, pressures, params)
        scaled_c = ff.scaled_to_arm(a.baseline.law, bore_m, pressures, params)
        dom = a.dominant_effect
        seals[a.seal] = {
            "bore_mm": a.bore_mm,
            "bore_source": a.bore_source,
            "files": [
                {
                    "path": str(r.run.path),
                    "pressure_bar": r.run.nominal_bar,
                    "median_gauge_bar": float(np.median(r.run.gauge_pa)) / 1e5,
                    "rows": r.run.n_samples,
                    "resampled": r.n_samples,
                    "segments": len(r.segments),
                    "rows_dropped": r.n_dropped,
                    "role": "held out" if r.run.nominal_bar == a.holdout_bar else "fit",
                }
                for r in a.runs
            ],
            "train_bar": list(a.train_bar),
            "holdout_bar": a.holdout_bar,
            "models": {
                name: {
                    "effects": list(f.effects),
                    "params": f.law.as_dict(),
                    "train_rms_n": f.train_rms_n,
                    "holdout_rms_n": f.holdout_rms_n,
                    "on_bound": list(f.on_bound),
                    "ci95": f.intervals,
                    "not_identifiable": list(f.not_identifiable),
                }
                for name, f in a.fits.items()
            },
            "ranking": list(a.ranking),
            "best": best.name,
            "best_holdout_rms_n": best.holdout_rms_n,
            "coulomb_holdout_rms_n": a.baseline.holdout_rms_n,
            "margin_n": a.margin_n,
            "margin_pct": a.margin_pct,
            "noise_n": a.noise_n,
            "beats_coulomb": a.beats_coulomb,
            "effects_alone": {e: {"reduction_n": a.reduction_alone_n(e), "words": ff.EFFECT_WORDS[e]} for e in ff.EFFECTS},
            "dominant_effect": None
            if dom is None
            else {
                "effect": dom,
                "words": ff.EFFECT_WORDS[dom],
                "reduction_n": a.reduction_alone_n(dom),
                "share_of_gap_pct": _finite(100 * a.reduction_alone_n(dom) / a.margin_n) if a.margin_n > 0 else None,
            },
            "area": {
                "fitted_m2": best.law.area_m2,
                "nominal_m2": a.nominal_area_m2,
                "ratio": None if a.nominal_area_m2 is None else best.law.area_m2 / a.nominal_area_m2,
            },
            "scaled_to_arm": {"model": best.name, "bore_used": bore_how, **scaled, "coulomb_model": scaled_c},
            "summary": seal_summary(a),
            "notes": list(a.notes),
            "warnings": list(a.warnings),
        }
    return {
        "format": FRICTION_FORMAT,
        "warnings": [f"{a.seal}: {w}" for a in analyses for w in a.warnings],
        "source": SOURCE,
        "holdout_bar": holdout,
        "method": {
            "law": "F = A_eff p + [F_C + mu_L |A_eff p| + (F_S - F_C) exp(-(v/v_s)^2)] tanh(v/v_eps) + b v "
            "(lab.sim.effects.friction.stribeck_friction), p gauge",
            "velocity": {
                "resampling": "uniform grid at the median interval, linear interpolation within segments",
                "gap": f"a new segment after an interval longer than {GAP_FACTOR:g} median intervals",
                "differentiator": f"Savitzky-Golay, polynomial order {VELOCITY_POLYORDER}",
                "window_samples": analyses[0].runs[0].window if analyses else None,
            },
            "fit": "non-negative least squares for A_eff, F_C, F_S - F_C, b, mu_L A_eff; bounded search for v_eps, v_s; "
            "every pressure file weighs the same",
            "smoothing_bounds_m_s": list(ff.SMOOTHING_BOUNDS_M_S),
            "stribeck_bounds_m_s": list(ff.STRIBECK_BOUNDS_M_S),
            "rms": "measured minus predicted rod force over every resampled sample of the held-out runs [N]",
            "ci95": "95 % intervals from the fit's Jacobian (the linear parameters and the log speeds), inflated by "
            "the residual's lag-1 autocorrelation (1+rho)/(1-rho); a non-negative parameter's interval stops at 0; "
            f"two parameters correlated beyond {ff.CORRELATION_LIMIT} are reported as not identifiable",
            "noise": "the load cell's sample noise on the held-out runs (MAD of the sample-to-sample steps / sqrt 2): "
            "a difference of held-out RMS below it is no difference",
            "scaling": "friction per unit of seal perimeter: F_C, F_S, b times D_arm/D, mu_L times D/D_arm; "
            "joint torque tau = r F by lab.sim.effects.friction.Friction.from_piston",
        },
        "seals": seals,
    }


_STYLE = """<style>body{font-family:sans-serif;max-width:64em;margin:2em auto;line-height:1.4}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:.2em .5em;font-size:.9em}
td.num{text-align:right}tr.best td{background:#e6f0ff}ul.warn{color:#a00}
img{max-width:100%}figcaption{font-size:.9em;color:#444}</style>"""


def _range(r: tuple[float, float], scale: float = 1.0, fmt: str = "{:g}") -> str:
    return f"{fmt.format(r[0] * scale)}–{fmt.format(r[1] * scale)}"


def _vs(fit: ff.ModelFit) -> str:
    """v_s in mm/s where the model has a Stribeck term that is not zero."""
    law = fit.law
    return f"{law.stribeck_m_s * 1e3:.2f}" if "stribeck" in fit.effects and law.static_n > law.coulomb_n else "–"


def _ni(fit: ff.ModelFit, param: str, fmt: str) -> str:
    """A parameter's value, or "n.i." beside it where the data cannot determine it."""
    text = format(getattr(fit.law, param), fmt)
    return f"{text} (n.i.)" if param in _flagged(fit) else text


def _run_notes(doc: dict) -> str:
    e = html.escape
    items = [f"skipped {why}" for why in doc.get("skipped", {}).values()] + list(doc.get("notes", []))
    return f"<h2>Other notes</h2><ul>{''.join(f'<li>{e(n)}</li>' for n in items)}</ul>" if items else ""


def friction_html(analyses: list[ff.SealAnalysis], doc: dict) -> str:
    e = html.escape
    R = ff.MODEL_RANGES
    parts = []
    for a in analyses:
        d = doc["seals"][a.seal]
        rows = "".join(
            f"<tr{' class=best' if n == a.best.name else ''}><td>{k + 1}</td><td>{e(n)}</td><td>{e(MODEL_WORDS.get(n, n))}</td>"
            f"<td class=num>{a.fits[n].holdout_rms_n:.3f}</td><td class=num>{a.fits[n].train_rms_n:.3f}</td>"
            f"<td class=num>{a.fits[n].law.area_m2 * 1e6:.2f}</td><td class=num>{_ni(a.fits[n], 'coulomb_n', '.2f')}</td>"
            f"<td class=num>{a.fits[n].law.static_n:.2f}</td><td class=num>{_vs(a.fits[n])}</td>"
            f"<td class=num>{_ni(a.fits[n], 'viscous_n_s_m', '.1f')}</td><td class=num>{a.fits[n].law.load_coeff:.4f}</td>"
            f"<td class=num>{a.fits[n].law.smoothing_m_s * 1e3:.2f}</td></tr>"
            for k, n in enumerate(a.ranking)
        )
        intervals = "".join(
            f"<tr><td>{e(n)}</td><td>{e(ff.PARAM_WORDS[p])}</td><td class=num>{getattr(a.fits[n].law, p):.4g}</td>"
            f"<td class=num>{lo:.4g} – {hi:.4g}</td><td>{'not identifiable' if p in _flagged(a.fits[n]) else ''}</td></tr>"
            for n in dict.fromkeys((a.best.name, ff.BASELINE))
            for p, (lo, hi) in a.fits[n].intervals.items()
        )
        flags = "".join(
            f"<li>{e(n)}: {e(' and '.join(ff.PARAM_WORDS[p] for p in f['params']))} not identifiable"
            + ("" if f["correlation"] is None else f", correlation {f['correlation']:+.3f}")
            + f": {e(f['why'])}</li>"
            for n in a.ranking
            for f in a.fits[n].not_identifiable
        )
        warnings = "".join(f"<li>{e(w)}</li>" for w in a.warnings)
        effects = "".join(
            f"<tr><td>{e(x)}</td><td>{e(ff.EFFECT_WORDS[x])}</td><td class=num>{a.reduction_alone_n(x):+.3f}</td></tr>"
            for x in ff.EFFECTS
        )
        s = d["scaled_to_arm"]
        pc = s["piston"]
        sliding = "".join(
            f"<tr><td>sliding force and torque at ΔP = {bar} bar, {1e3 * s['sliding_speed_m_s']:g} mm/s</td>"
            f"<td class=num>{v['force_n']:.1f} N; {', '.join(f'{t:.2f}' for t in v['torque_nm'])} N·m</td>"
            f"<td>F<sub>C</sub> {_range(R['coulomb_n'])} N; τ<sub>C</sub> {_range(R['tau_c_nm_j1_j2'])} (J1, J2), "
            f"{_range(R['tau_c_nm_j3'])} N·m (J3)</td></tr>"
            for bar, v in s["sliding_at_bar"].items()
        )
        tau = s["tau_c_nm"]
        vs_note = "" if _vs(a.best) != "–" else " (not in the model)"
        area = d["area"]
        ratio = (
            "" if area["ratio"] is None else f" ({100 * (area['ratio'] - 1):+.1f} % against the nominal {a.bore_mm:g} mm bore)"
        )
        notes = "".join(f"<li>{e(n)}</li>" for n in a.notes) or "<li>none</li>"
        files = "".join(
            f"<tr><td>{e(Path(f['path']).name)}</td><td class=num>{f['pressure_bar']:g}</td>"
            f"<td class=num>{f['median_gauge_bar']:.3f}</td><td class=num>{f['rows']}</td><td class=num>{f['resampled']}</td>"
            f"<td class=num>{f['segments']}</td><td>{f['role']}</td></tr>"
            for f in d["files"]
        )
        parts.append(f"""<h2>{e(a.seal)}</h2>
<p><b>{e(seal_summary(a))}.</b></p>
{f"<h3>Warnings: the inputs look wrong</h3><ul class=warn>{warnings}</ul>" if warnings else ""}
<p>Bore: {"unknown" if a.bore_mm is None else f"{a.bore_mm:g} mm"} ({e(a.bore_source)}); fitted effective area
{area["fitted_m2"] * 1e6:.2f} mm²{ratio}.</p>
<table><tr><th>rank</th><th>model</th><th>terms</th><th>held-out RMS [N]</th><th>fit RMS [N]</th><th>A<sub>eff</sub> [mm²]</th>
<th>F<sub>C</sub> [N]</th><th>F<sub>S</sub> [N]</th><th>v<sub>s</sub> [mm/s]</th><th>b [N·s/m]</th><th>μ<sub>L</sub></th>
<th>v<sub>eps</sub> [mm/s]</th></tr>{rows}</table>
<p>95 % intervals of the best model's and Coulomb friction's parameters ({e(doc["method"]["ci95"])}); "n.i." in the
table above marks a parameter the data cannot determine (its value there is one of many that fit as well):</p>
<table><tr><th>model</th><th>parameter</th><th>value (SI)</th><th>95 % interval</th><th>note</th></tr>{intervals}</table>
{f"<ul>{flags}</ul>" if flags else ""}
<p>Each effect added alone to Coulomb friction (held-out RMS of Coulomb minus that of Coulomb + the effect):</p>
<table><tr><th>effect</th><th>meaning</th><th>reduction [N]</th></tr>{effects}</table>
<p>The best model scaled to our arm's {1e3 * s["arm_bore_m"]:.1f} mm bore (per unit of seal perimeter, from the
{e(s["bore_used"])}, D = {1e3 * s["bore_m"]:.2f} mm, factor {s["scale"]:.3f}), beside MODEL.md §7.1:</p>
<table><tr><th>quantity</th><th>this seal, scaled</th><th>MODEL.md §7.1</th></tr>
<tr><td>F<sub>C</sub> [N]</td><td class=num>{pc["coulomb_n"]:.2f}</td><td>{_range(R["coulomb_n"])}</td></tr>
<tr><td>F<sub>S</sub> [N]</td><td class=num>{pc["static_n"]:.2f}</td><td>{_range(R["static_n"])}</td></tr>
<tr><td>v<sub>s</sub> [mm/s]</td><td class=num>{_vs(a.best)}{vs_note}</td>
<td>{_range(R["stribeck_m_s"], 1e3)}</td></tr>
<tr><td>b [N·s/m]</td><td class=num>{pc["viscous_n_s_m"]:.1f}</td><td>{_range(R["viscous_n_s_m"])}</td></tr>
<tr><td>μ<sub>L</sub> (on |A ΔP|)</td><td class=num>{pc["load_coeff"]:.4f}</td><td>{_range(R["load_coeff"])}</td></tr>
<tr><td>τ<sub>C</sub> = r F<sub>C</sub> [N·m], J1, J2, J3</td><td class=num>{", ".join(f"{t:.3f}" for t in tau)}</td>
<td>{_range(R["tau_c_nm_j1_j2"])} (J1, J2), {_range(R["tau_c_nm_j3"])} (J3)</td></tr>
{sliding}</table>
<h3>Files</h3><table><tr><th>file</th><th>bar (name)</th><th>median gauge [bar]</th><th>rows</th><th>resampled</th>
<th>segments</th><th>role</th></tr>{files}</table>
<h3>Notes</h3><ul>{notes}</ul>""")
    method = doc["method"]
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>Real data: seal friction</title>{_STYLE}</head><body>
<h1>Seal friction of measured cylinders, held out at {doc["holdout_bar"]:g} bar</h1>
<p>Data: {e(SOURCE)}: single-acting 3D-printed cylinders, not our arm. Model of the rod force:
<code>{e(method["law"])}</code>. Every model is fitted on all pressures but the held-out one ({e(method["fit"])}),
then predicts the rod force at the held-out pressure from its measured pressure and velocity;
models are ranked by the RMS error of that prediction. Velocity: {e(method["velocity"]["differentiator"])} over
{method["velocity"]["window_samples"]} samples after {e(method["velocity"]["resampling"])}
({e(method["velocity"]["gap"])}).</p>
{"".join(parts)}
{_run_notes(doc)}
{figures_html(friction_figures(analyses))}
</body></html>
"""


# ------------------------------------------------------------------------------ leakage


def leakage_document(
    analyses: list[lf.ChamberAnalysis], baseline_name: str, params: RobotParams | None = None, volume_m3: float | None = None
) -> dict:
    params = params or load_params()
    air = params.air
    base = lf.find_baseline(analyses, baseline_name)
    chambers = {}
    for a in analyses:
        laws = {}
        for law, f in a.fits.items():
            ratio = None if base is None else f.kappa / base.fits[law].kappa
            laws[law] = {
                "kappa": f.kappa,
                "kappa_ci95": list(f.kappa_ci95),
                "kappa_units": f"{lf.COEFF_UNITS[law]} per m^3 of chamber (C / V)",
                "p0_pa": f.p0_pa,
                "p0_ci95_pa": list(f.p0_ci95_pa),
                "train_rms_kpa": f.train_rms_pa / 1e3,
                "holdout_rms_kpa": f.holdout_rms_pa / 1e3,
                "decay_kpa_s_at_5bar": f.decay_pa_s_at_ref / 1e3,
                "ratio_to_baseline": ratio,
            }
        p, t = a.gauge_pa, a.t_s
        chambers[a.material] = {
            "path": str(a.run.path),
            "rows": a.run.n_samples,
            "decay": {
                "start_s": float(t[a.start]),
                "split_s": float(t[a.split]),
                "stop_s": float(t[a.stop - 1]),
                "start_gauge_bar": float(p[a.start]) / 1e5,
                "stop_gauge_bar": float(p[a.stop - 1]) / 1e5,
                "drop_pct": 100 * a.drop_fraction,
            },
            "laws": laws,
            "ranking": list(a.ranking),
            "best": a.best.law,
            "constant_holdout_rms_kpa": a.constant_rms_pa / 1e3,
            "sensor_step_kpa": a.step_pa / 1e3,
            "distinguishable": a.distinguishable(),
            "scaled_to_arm": {
                "best": {"law": a.best.law, **lf.scaled_to_arm(a.best, params, volume_m3)},
                "linear": lf.scaled_to_arm(a.fits["linear"], params, volume_m3),
            },
            "summary": chamber_summary(a, base),
            "notes": list(a.notes),
        }
    polytropic = analyses[0].polytropic_n if analyses else 1.0
    return {
        "format": LEAKAGE_FORMAT,
        "source": SOURCE,
        "assumption": ("isothermal closed chamber (pV = mRT at T_s)" if polytropic == 1.0 else f"polytropic, n = {polytropic:g}")
        + ": dp/dt = -(n R T / V) mdot(law, C, p, p_atm) with lab.sim.effects.leakage.leak_mass_flow_kg_s; "
        "the unknown volume V is folded into kappa = C / V",
        "polytropic_n": polytropic,
        "temperature_k": air.t_supply_k,
        "p_atm_pa": air.p_atm_pa,
        "baseline": None if base is None else base.material,
        "volume_m3": volume_m3,
        "method": (
            "the decay (after a leading plateau, until the gauge pressure falls below "
            f"{lf.EMPTY_FRACTION:.0%} of its start) is cut in two halves of time; kappa and the initial pressure "
            "are fitted by least squares on the integrated trajectory of the first half, which then predicts the second"
        ),
        "chambers": chambers,
    }


def chamber_summary(a: lf.ChamberAnalysis, base: lf.ChamberAnalysis | None) -> str:
    order = " < ".join(f"{law} {a.fits[law].holdout_rms_pa / 1e3:.3f}" for law in a.ranking)
    text = f"{a.material}: held-out RMS [kPa] {order}"
    if not a.distinguishable():
        text += " (within one sensor step: no difference between the laws)"
    if a.best.holdout_rms_pa >= a.constant_rms_pa:
        text += "; no law predicts the second half better than a constant pressure"
    k = a.fits["linear"]
    text += f"; linear kappa {k.kappa:.3g} (95 % {k.kappa_ci95[0]:.3g}-{k.kappa_ci95[1]:.3g})"
    if base is not None and base is not a:
        text += f"; linear leak {a.fits['linear'].kappa / base.fits['linear'].kappa:.3g} x {base.material}'s"
    return text


def leakage_html(analyses: list[lf.ChamberAnalysis], doc: dict, params: RobotParams | None = None) -> str:
    e = html.escape
    base = doc["baseline"]
    rows = []
    for a in analyses:
        d = doc["chambers"][a.material]
        for k, law in enumerate(a.ranking):
            f = d["laws"][law]
            ratio = "–" if f["ratio_to_baseline"] is None else f"{f['ratio_to_baseline']:.3g}"
            first = k == 0
            rows.append(
                f"<tr{' class=best' if first else ''}><td>{e(a.material) if first else ''}</td><td>{k + 1}</td><td>{law}</td>"
                f"<td class=num>{f['holdout_rms_kpa']:.3f}</td><td class=num>{f['train_rms_kpa']:.3f}</td>"
                f"<td class=num>{f['kappa']:.4g} ({f['kappa_ci95'][0]:.3g}–{f['kappa_ci95'][1]:.3g})</td>"
                f"<td class=num>{ratio}</td><td class=num>{f['decay_kpa_s_at_5bar']:.4g}</td>"
                f"<td class=num>{d['constant_holdout_rms_kpa']:.3f}</td></tr>"
            )
    scaled = "".join(
        f"<tr><td>{e(a.material)}</td><td class=num>{d['scaled_to_arm']['linear']['decay_kpa_s_at_5bar']:.4g}</td>"
        f"<td class=num>{d['scaled_to_arm']['linear']['coeff_same_decay_in_arm']:.3g}</td>"
        + (f"<td class=num>{d['scaled_to_arm']['linear']['coeff_in_chamber']:.3g}</td>" if doc["volume_m3"] is not None else "")
        + "</tr>"
        for a in analyses
        for d in [doc["chambers"][a.material]]
    )
    v_mid = lf.arm_mid_volume_m3(params or load_params())
    r = lf.MODEL_RANGES
    notes = (
        "".join(f"<li>{e(a.material)}: {e(n)}</li>" for a in analyses for n in doc["chambers"][a.material]["notes"])
        or "<li>none</li>"
    )
    summaries = "".join(f"<li>{e(doc['chambers'][a.material]['summary'])}</li>" for a in analyses)
    vol_head = "<th>C in the chamber (its volume given) [kg/(s·Pa)]</th>" if doc["volume_m3"] is not None else ""
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>Real data: chamber leakage</title>{_STYLE}</head><body>
<h1>Leakage of measured closed chambers</h1>
<p>Data: {e(SOURCE)}. Model: {e(doc["assumption"])}. {e(doc["method"])}. Ratios are to the
{e(base or "baseline (none given)")} chamber, law by law; they are ratios of the leak coefficient C when the
chambers have the same volume.</p>
<ul>{summaries}</ul>
<table><tr><th>chamber</th><th>rank</th><th>law</th><th>held-out RMS [kPa]</th><th>fit RMS [kPa]</th>
<th>kappa = C/V (95 % interval)</th><th>ratio to {e(base or "–")}</th><th>decay at 5 bar [kPa/s]</th>
<th>constant pressure, held-out RMS [kPa]</th></tr>{"".join(rows)}</table>
<p>kappa units per m³ of chamber: linear kg/(s·Pa), laminar kg/(s·Pa²), orifice m² (the area of (14)).</p>
<h2>Beside MODEL.md §7.6 (linear law)</h2>
<p>The decay rate at 5 bar gauge needs no volume; the equivalent C<sub>LC</sub> is the coefficient that gives our J1
chamber at mid-stroke (V = {v_mid * 1e6:.0f} cm³) the same decay. MODEL.md §7.6: C<sub>LC</sub>
{_range(r["c_lc_kg_s_pa"], fmt="{:.0e}")} kg/(s·Pa), decay {_range(r["decay_kpa_s"])} kPa/s at mid volume.
The slow chambers were measured near 7.5 bar: their 5 bar value is the law's.</p>
<table><tr><th>chamber</th><th>decay at 5 bar [kPa/s]</th><th>equivalent C<sub>LC</sub> in our chamber [kg/(s·Pa)]</th>
{vol_head}</tr>{scaled}</table>
<h2>Notes</h2><ul>{notes}</ul>
{figures_html(leakage_figures(analyses, params))}
</body></html>
"""


# ------------------------------------------------------------------------------ writing


def render_json(doc: dict) -> str:
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


def write_outputs(out_dir: str | Path, files: dict[str, str]) -> list[Path]:
    """Write ``{name: text}`` into ``out_dir`` (created), each file atomically; return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return write_texts_atomic({out / name: text for name, text in files.items()})
