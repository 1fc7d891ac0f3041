"""The diagnosis on disk: ``diagnosis.json`` and a self-contained ``report.html``.

The report needs no network: its figures are PNGs inside the page (data URIs). It holds the
verdict, the gap table, where the gap lies, the ranked candidates, how the test works, and
the figures a reader needs to believe the verdict: the held-out errors before and after the
verdict's effect, their spectra against the noise's, the fitted effect's signature (the
error against the quantity the effect depends on, before and after) and the fit's cost
against its parameter.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np
from scipy.signal import welch

from lab.diagnosis.bundle import CHAMBER_JOINT, Bundle
from lab.diagnosis.candidates import Candidate
from lab.diagnosis.chamber import RATE_WINDOW_S
from lab.diagnosis.data import savgol
from lab.diagnosis.significance import MIN_JOINT_SHRINK, MIN_NOISE_FRACTION, MIN_SHRINK, Z_CRIT
from lab.report_files import figures_html, png_bytes, write_texts_atomic
from lab.sim.effects import EFFECTS


def _png(fig) -> bytes:
    return png_bytes(fig, dpi=80)


def _margins(fig, left_in: float = 0.85, bottom_in: float = 0.45, top_in: float = 0.12, right_in: float = 0.15) -> None:
    """Fixed margins [in] for a figure whose labels are known in advance (``tight_layout``
    measures every label first, ~60 ms a figure: kept where labels vary, the waterfall's and
    the coverage's)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left_in / w, right=1.0 - right_in / w, bottom=bottom_in / h, top=1.0 - top_in / h)


def _pick(result: dict, details: dict) -> tuple[Candidate | None, list[int], str]:
    """The candidate the figures show (the verdict's, else the best), its joints (0-based),
    and the level shown."""
    fitted: list[Candidate] = details["candidates"]
    best = details["best"]
    k = best if best is not None else 0
    cand = fitted[k] if fitted else None
    joints = [j - 1 for j in result["candidates"][k]["joints"]] if fitted else []
    if cand is None:
        return None, [0], "chamber"
    if not joints:
        joints = [0, 1, 2] if cand.level == "chamber" else sorted({j for g in details["bundle"].rigids for j in g.free})
    return cand, joints, cand.level


def _chamber_series(bundle: Bundle, cand: Candidate, joints: list[int]):
    """Held-out window-end errors (time, before, after) of the chosen joints' chambers."""
    cols = np.isin(CHAMBER_JOINT, joints)
    t, before, after = [], [], []
    offset = 0.0
    for c, e0, e1 in zip(bundle.chambers, bundle.base.end, cand.chamber.end):
        rows = c.held
        times = c.run.t[c.starts[rows] + c.n_h] + offset
        t.append(np.repeat(times, cols.sum()))
        before.append(e0[rows][:, cols].ravel())
        after.append(e1[rows][:, cols].ravel())
        offset += c.run.t[-1] + 0.5
    return np.concatenate(t), np.concatenate(before), np.concatenate(after)


def _rigid_series(bundle: Bundle, cand: Candidate, joints: list[int]):
    t, before, after = [], [], []
    offset = 0.0
    for g, e0, e1 in zip(bundle.rigids, bundle.base_rigid, cand.rigid_errors):
        js = [j for j in joints if j in g.free]
        if g.usable and js:
            rows = g.held
            t.append(np.repeat(g.run.t[rows] + offset, len(js)))
            before.append(e0[rows][:, js].ravel())
            after.append(e1[rows][:, js].ravel())
        offset += g.run.t[-1] + 0.5
    if not t:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    return np.concatenate(t), np.concatenate(before), np.concatenate(after)


def _one_step(bundle: Bundle, cand: Candidate | None, joints: list[int], level: str):
    """Per run: (one-step residual before, after, noise-only, rate, signature regressor)."""
    out = []
    rng = np.random.default_rng(0)
    for n, (c, g) in enumerate(zip(bundle.chambers, bundle.rigids)):
        if level == "chamber":
            cols = np.isin(CHAMBER_JOINT, joints)
            before = c.rate_residual(**bundle.base_inputs[n])[:, cols]
            after = before
            if cand is not None and cand.level == "chamber":
                after = c.rate_residual(**cand.model.chamber_inputs(bundle, n))[:, cols]
            noise = savgol(rng.standard_normal((c.n, int(cols.sum()))) * c.sigma[cols], RATE_WINDOW_S, c.dt, deriv=1)
            out.append((before, after, noise, 1.0 / c.dt, _chamber_regressor(c, cand, cols)))
        else:
            js = [j for j in joints if j in g.free]
            if not g.usable or not js:
                continue
            before = np.nan_to_num(bundle.base_rigid[n][:, js])
            after = np.nan_to_num(cand.rigid_errors[n][:, js]) if cand is not None else before
            d = _diagnosis(cand, "rigid")
            reg = d.regressor(g, js) if d is not None else g.qd[:, js]
            out.append((before, after, np.zeros_like(before), 1.0 / g.run.dt, reg))
    return out


def _diagnosis(cand: Candidate | None, level: str):
    """The candidate's effect's ``diagnosis`` if it is of ``level`` and has a signature regressor."""
    d = EFFECTS[cand.effect].diagnosis if cand is not None else None
    return d if d is not None and d.level == level and d.regressor is not None else None


def _chamber_regressor(c, cand: Candidate | None, cols: np.ndarray) -> np.ndarray:
    """The quantity the chamber effect depends on, per chamber column (its file's
    ``diagnosis.regressor``; by default the rate of change of current: valve dynamics, delay)."""
    d = _diagnosis(cand, "chamber")
    if d is not None:
        return d.regressor(c, cols)
    return savgol(np.hstack([c.i, c.i])[:, cols], 0.02, c.dt, deriv=1)


def _regressor_label(effect: str) -> str:
    d = EFFECTS[effect].diagnosis if effect in EFFECTS else None
    return d.regressor_label if d is not None and d.regressor_label else "rate of change of current [mA/s]"


def figures(result: dict, details: dict) -> list[tuple[str, bytes]]:
    """(caption, PNG bytes) of the report's figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bundle: Bundle = details["bundle"]
    cand, joints, level = _pick(result, details)
    name = cand.effect if cand is not None else "none"
    figs = []
    # 1. gap by subsystem and joint
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    subs = {k: v for k, v in result["gap"]["by_subsystem"].items() if v is not None}
    axes[0].bar(list(subs), list(subs.values()), color="tab:blue")
    axes[0].set_title("gap by subsystem (held-out)", fontsize=9)
    bj = {k: v for k, v in result["gap"]["by_joint"].items() if v is not None}
    axes[1].bar([f"J{k}" for k in bj], list(bj.values()), color="tab:orange")
    axes[1].set_title("gap by joint (held-out)", fontsize=9)
    for ax in axes:
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    _margins(fig, left_in=0.55, bottom_in=0.3, top_in=0.3)
    figs.append(("Where the gap lies: the metric by subsystem and by joint, on held-out data", _png(fig)))
    plt.close(fig)
    figs.append(_waterfall(plt, result, details))
    if result.get("coverage", {}).get("effects"):
        figs.append(_coverage_figure(plt, result))
    if cand is None:
        return figs
    # 2. held-out errors before / after
    t, before, after = (_chamber_series if level == "chamber" else _rigid_series)(bundle, cand, joints)
    if len(t):
        fig, ax = plt.subplots(figsize=(9, 3.2))
        step = max(1, len(t) // 4000)
        ax.plot(t[::step], before[::step], ".", ms=2, color="tab:red", label="baseline model")
        ax.plot(t[::step], after[::step], ".", ms=2, color="tab:green", label=f"with {name}")
        unit = "Pa (error 0.5 s ahead)" if level == "chamber" else "N m"
        ax.set_ylabel(unit, fontsize=8)
        ax.set_xlabel("time, runs end to end [s]", fontsize=8)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        _margins(fig)
        js = ", ".join(f"J{j + 1}" for j in joints)
        figs.append((f"Held-out prediction errors of the {level} level on {js}, before and after {name}", _png(fig)))
        plt.close(fig)
    # 3. spectra and 4. signature
    series = _one_step(bundle, cand, joints, level)
    if series:
        fig, ax = plt.subplots(figsize=(9, 3.2))
        acc = {}
        for before, after, noise, fs, _ in series:
            nper = int(min(len(before), 2 ** int(np.log2(max(2.0 * fs, 64)))))
            for key, x in (("before", before), ("after", after), ("noise", noise)):
                f, p = welch(x, fs=fs, nperseg=nper, axis=0)
                acc.setdefault(key, []).append((f, p.mean(axis=1)))
        for key, col in (("before", "tab:red"), ("after", "tab:green"), ("noise", "0.5")):
            f, p = acc[key][0]
            p = np.mean([q for g, q in acc[key] if len(g) == len(f)], axis=0)
            if key == "noise" and not np.any(p):
                continue
            ax.loglog(
                f[1:],
                np.maximum(p[1:], 1e-30),
                color=col,
                lw=1,
                label={"before": "nominal", "after": f"with {name}", "noise": "sensor noise alone"}[key],
            )
        ax.set_xlabel("frequency [Hz]", fontsize=8)
        ax.set_ylabel("PSD of the one-step residual", fontsize=8)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, which="both")
        _margins(fig)
        figs.append(("Spectra of the one-step residual before and after, and of the sensor noise alone", _png(fig)))
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(9, 3.2))
        x = np.concatenate([s[4].ravel() for s in series])
        for k, (label, col) in enumerate((("nominal", "tab:red"), (f"with {name}", "tab:green"))):
            y = np.concatenate([s[k].ravel() for s in series])
            ok = np.isfinite(x) & np.isfinite(y)
            if ok.sum() < 20:
                continue
            edges = np.unique(np.quantile(x[ok], np.linspace(0, 1, 31)))
            idx = np.clip(np.searchsorted(edges, x[ok]) - 1, 0, len(edges) - 2)
            means = np.array([y[ok][idx == b].mean() if np.any(idx == b) else np.nan for b in range(len(edges) - 1)])
            ax.plot(0.5 * (edges[1:] + edges[:-1]), means, "o-", ms=3, color=col, label=label)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel(_regressor_label(name), fontsize=8)
        ax.set_ylabel("mean one-step residual", fontsize=8)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        _margins(fig)
        figs.append((f"Signature of {name}: the residual against what the effect depends on (binned means)", _png(fig)))
        plt.close(fig)
    # 5. fit cost against the parameter
    if cand.curve:
        fig, ax = plt.subplots(figsize=(9, 3.0))
        grid = np.asarray(cand.curve["grid"])
        for j, cost in enumerate(cand.curve["cost"]):
            ax.semilogx(grid, cost, "o-", ms=3, label=f"J{j + 1}")
        ax.set_xlabel(cand.curve["param"], fontsize=8)
        ax.set_ylabel("fit cost (fitted part)", fontsize=8)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, which="both")
        _margins(fig)
        figs.append((f"Fit of {name}: cost on the fitted part against its parameter", _png(fig)))
        plt.close(fig)
    return figs


def budget(result: dict, details: dict) -> list[tuple[str, dict]]:
    """The gap budget: (label, held-out gap by joint) from the paper's model (when effects are
    known) through the baseline and each chosen effect."""
    rows = []
    if "paper_by_joint" in details:
        rows.append(("paper model", details["paper_by_joint"]))
    rows.append(("baseline" if result["nominal"]["known"] else "nominal", result["gap"]["by_joint"]))
    for step in details.get("steps", []):
        rows.append((f"+ {step['effect']}", step["gaps"]["by_joint"]))
    return rows


def _waterfall(plt, result: dict, details: dict) -> tuple[str, str]:
    """One waterfall per joint: each bar is what an added effect removes of that joint's
    held-out gap, down to what is left (the metric's zero is the sensor-noise floor)."""
    rows = budget(result, details)
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.4), sharey=True)
    top = max([float(r[1].get(str(j + 1)) or 0.0) for r in rows for j in range(3)] + [1e-6])
    axes[0].set_ylim(0.0, 1.15 * top)
    for j, ax in enumerate(axes):
        key = str(j + 1)
        values = [float(r[1].get(key) or 0.0) for r in rows]
        labels = [r[0] for r in rows]
        x = np.arange(len(values) + 1)
        ax.bar(x[0], values[0], color="tab:red", width=0.6)
        ax.text(x[0], values[0], f"{values[0]:.3g}", ha="center", va="bottom", fontsize=7)
        for k in range(1, len(values)):
            drop = values[k - 1] - values[k]
            ax.bar(x[k], -drop, bottom=values[k - 1], color="tab:green" if drop >= 0 else "tab:gray", width=0.6)
            ax.text(x[k], max(values[k - 1], values[k]), f"-{drop:.3g}", ha="center", va="bottom", fontsize=7)
        ax.bar(x[-1], values[-1], color="tab:blue", width=0.6)
        ax.text(x[-1], values[-1], f"{values[-1]:.3g}", ha="center", va="bottom", fontsize=7)
        ax.axhline(0.0, color="k", lw=0.8, ls="--")
        ax.set_xticks(x, labels + ["left"], rotation=35, ha="right", fontsize=7)
        ax.set_title(f"J{key}", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
        ax.tick_params(labelsize=7)
    axes[0].set_ylabel("held-out gap (0 = sensor noise)", fontsize=8)
    fig.tight_layout()
    png = _png(fig)
    plt.close(fig)
    cap = (
        "Gap budget per joint: "
        + "; ".join(f"J{j + 1} " + " → ".join(f"{float(r[1].get(str(j + 1)) or 0.0):.3g}" for r in rows) for j in range(3))
        + " ("
        + " → ".join(r[0] for r in rows)
        + "; the dashed line is the sensor-noise floor)"
    )
    return cap, png


def _coverage_figure(plt, result: dict) -> tuple[str, bytes]:
    """The expected held-out z of each effect's smallest plausible size on these runs."""
    rows = result["coverage"]["effects"]
    z = [max(r["z"] if r["z"] is not None else 1e6, 1e-2) for r in rows]
    fig, ax = plt.subplots(figsize=(9, 0.35 * len(rows) + 1.0))
    colors = ["tab:green" if r["detectable_on_joints"] else "tab:gray" for r in rows]
    ax.barh([r["effect"] for r in rows], z, color=colors)
    ax.axvline(Z_CRIT, color="k", ls="--", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel(f"expected held-out z of the smallest plausible size (the test needs {Z_CRIT:g})", fontsize=8)
    ax.tick_params(labelsize=8)
    ax.grid(alpha=0.3, axis="x", which="both")
    fig.tight_layout()
    png = _png(fig)
    plt.close(fig)
    missing = result["verdict"].get("not_exercised", [])
    cap = "Coverage: what these runs could show. " + (
        "Not exercised: " + "; ".join(f"{m['effect']}: {m['reason']}" for m in missing) if missing else "Every effect could show."
    )
    return cap, png


def _description(effect: str) -> str:
    """The effect's own words (its file's ``description``)."""
    return EFFECTS[effect].description if effect in EFFECTS else ""


def _fmt(x) -> str:
    if x is None:
        return "–"
    if isinstance(x, float):
        return f"{x:.4g}"
    if isinstance(x, dict):
        return ", ".join(f"{k}: {_fmt(v)}" for k, v in x.items())
    return html.escape(str(x))


def _where_html(where: dict) -> str:
    e = html.escape
    if where["subsystem"] is None or where.get("note"):
        note = where.get("note", "nowhere beyond the sensor noise")
        return f"<p>{e(note[:1].upper() + note[1:])}.</p>"
    return (
        f"<p>Subsystem <b>{e(str(where['subsystem']))}</b>, joint(s) {e(str(where['joints']))}, "
        f"band {e(str(where['band_hz']))} Hz, condition: {e(str(where['condition']))}.</p>"
    )


def report_html(result: dict, details: dict) -> str:
    e = html.escape
    v = result["verdict"]
    where = result["where"]
    gap = result["gap"]
    cands = "".join(
        f'<tr><td title="{e(_description(c["effect"]))}">{e(c["effect"])}</td><td>{e(str(c["joints"]))}</td>'
        f"<td>{_fmt(c['params'])}</td>"
        f"<td>{_fmt(c['gap_before'])}</td><td>{_fmt(c['gap_after'])}</td><td>{_fmt(c['shrink'])}</td>"
        f"<td>{'yes' if c['significant'] else 'no'}</td><td>{_fmt(c['z'])}</td></tr>"
        for c in result["candidates"]
    )
    subs = "".join(f"<tr><td>{e(k)}</td><td>{_fmt(x)}</td></tr>" for k, x in gap["by_subsystem"].items())
    joints = "".join(f"<tr><td>J{e(k)}</td><td>{_fmt(x)}</td></tr>" for k, x in gap["by_joint"].items())
    figs = figures_html(figures(result, details))
    notes = "".join(f"<li>{e(n)}</li>" for n in result.get("notes", []))
    missing = v.get("not_exercised", [])
    if v["effect"] == "none":
        verdict = (
            "<p><b>none</b>: no candidate improves the held-out predictions beyond what sensor noise and its free "
            "parameters would give" + (": none that these runs can show (see below)" if missing else "") + ".</p>"
        )
    else:
        chosen = "".join(
            f"<tr><td>{k + 1}</td><td>{e(x['effect'])}</td><td>{e(', '.join(map(str, x['joints'])) or 'all')}</td>"
            f"<td>{_fmt(x['params'])}</td><td>{_fmt(x['gap_after'])}</td><td>{_fmt(x['shrink_added'])}</td></tr>"
            for k, x in enumerate(v["effects"])
        )
        verdict = (
            f"<p><b>{e(' + '.join(x['effect'] for x in v['effects']))}</b>: "
            f"{'together they shrink' if len(v['effects']) > 1 else 'it shrinks'} the gap by "
            f"{100 * v['shrink']:.0f} % on held-out data (forward selection: each added on top of the earlier ones, "
            "all refitted together, kept only while its addition is significant on held-out data).</p>"
            "<table><tr><th>#</th><th>effect</th><th>joints</th><th>parameters</th><th>gap after</th>"
            f"<th>share of the gap removed</th></tr>{chosen}</table>"
        )
    if missing:
        verdict += (
            "<p>Effects these runs could not reveal even if present:</p><ul>"
            + "".join(f"<li><b>{e(m['effect'])}</b>: {e(m['reason'])}</li>" for m in missing)
            + "</ul>"
        )
    if v.get("too_small"):
        verdict += (
            "<p>Candidates the held-out test passes that are too small to matter (so not in the verdict):</p><ul>"
            + "".join(
                f"<li><b>{e(m['effect'])}</b> (joints {e(', '.join(map(str, m['joints'])) or 'all')}): {e(m['reason'])}</li>"
                for m in v["too_small"]
            )
            + "</ul>"
        )
    nominal = result["nominal"]
    known = "".join(
        f"<li>{e(k['effect'])} on joint(s) {e(', '.join(map(str, k['joints'])) or 'all')}: {_fmt(k['params'])}</li>"
        for k in nominal["known"]
    )
    baseline = f"<p>{e(nominal['model'])}.</p>" + (
        f"<p>Known effects in the baseline:</p><ul>{known}</ul><p>Gap of the paper's model without them: "
        f"{_fmt(nominal.get('gap_without_known'))}.</p>"
        if known
        else ""
    )
    cov = result.get("coverage", {})
    cov_rows = "".join(
        f"<tr><td>{e(r['effect'])}</td><td>{e(r['smallest'])}</td><td>{_fmt(r['z'])}</td>"
        f"<td>{e(', '.join(map(str, r['detectable_on_joints'])) or 'no')}</td></tr>"
        for r in cov.get("effects", [])
    )
    exercised = "".join(f"<tr><td>{e(k)}</td><td>{_fmt(x)}</td></tr>" for k, x in cov.get("exercised", {}).items())
    fitted = "".join(
        f"<li>{e(x['run'])} ({e(x['experiment'])}): fitted {x['fitted_s'][0]:.2f}-{x['fitted_s'][1]:.2f} s, held out "
        f"{x['held_out_s'][0]:.2f}-{x['held_out_s'][1]:.2f} s; levels {e(', '.join(x['levels']))}</li>"
        for x in result.get("fitted_and_held_out", [])
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>Sim-to-real diagnosis</title>
<style>body{{font-family:sans-serif;max-width:62em;margin:2em auto;line-height:1.4}}
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #bbb;padding:.2em .5em;font-size:.9em}}
img{{max-width:100%}}figcaption{{font-size:.9em;color:#444}}</style></head><body>
<h1>Sim-to-real diagnosis</h1>
<p>Runs: {e(", ".join(result["runs"]))}. Validation: {e(result["validation"])}.</p>
{"<ul>" + fitted + "</ul>" if fitted else ""}
<h2>Verdict</h2>{verdict}
<h2>Baseline model</h2>{baseline}
<h2>Where</h2>{_where_html(where)}
<h2>Gap</h2><p>Metric: {e(gap["metric"])}. Total: <b>{_fmt(gap["total"])}</b>.</p>
<table><tr><th>subsystem</th><th>gap</th></tr>{subs}</table>
<table><tr><th>joint</th><th>gap</th></tr>{joints}</table>
<h2>Candidates (best first)</h2>
<table><tr><th>effect</th><th>joints</th><th>fitted parameters</th><th>gap before</th><th>gap after</th><th>shrink</th>
<th>significant</th><th>z</th></tr>{cands}</table>
<h2>Coverage: what the runs could show</h2>
<p>Each effect's smallest plausible size put on top of the baseline on these runs' own inputs, and the z the
held-out test would expect if it were there (z = &Sigma;d<sup>2</sup> / (2 sd), from the noise algebra):
below {Z_CRIT:g} on every joint, the runs could not have shown it.</p>
<table><tr><th>effect</th><th>smallest plausible size</th><th>expected z</th><th>detectable on joints</th></tr>{cov_rows}</table>
<table><tr><th>the runs exercise</th><th>how much</th></tr>{exercised}</table>
<h2>Method</h2>
<ul>
<li><b>Chamber level</b> (valve flow and chamber): from the start of every 0.5 s window, the six chamber
pressures are simulated with the model driven by the logged currents, the encoder angles (volumes) and the
supply the model assumes, and compared with the measured pressures at every sample of the window. The start value
is estimated from samples before the window only, so that no noise the controller reacted to inside the window
enters the comparison. <b>Rigid body</b>: pressure torque r A (P<sub>a</sub> - P<sub>b</sub>) against
M(q) q̈ + C q̇ + G (+ J<sup>T</sup>f in contact) from the encoders; <b>tip force</b>: the same error through J<sup>-T</sup>.</li>
<li><b>Gap</b>: the held-out mean square error minus the sensor noise's share (measured on the same samples),
square-rooted, over the level's scale; the total is the root sum of squares over levels. shrink = 1 - gap_after / gap_before.</li>
<li><b>Candidates</b> are fitted on the first part of each run (grid and parabola for one parameter per joint,
non-negative least squares for linear ones) and scored on the held-out rest.</li>
<li><b>Significance</b>: the held-out improvement D = &Sigma;(e<sub>0</sub><sup>2</sup> - e<sub>c</sub><sup>2</sup>) is
compared with its exact distribution if the nominal model were right (mean -&Sigma;d<sup>2</sup>, the price of the fitted
parameters on fresh noise; variance 4 Var&lang;n, d&rang; from the estimated sensor noise through the known filters):
z = D / (2 sd) &ge; {Z_CRIT:g}, and the candidate must shrink its joint's gap by at least
{100 * MIN_JOINT_SHRINK:.0f} % and remove at
least {100 * MIN_NOISE_FRACTION:.0f} % of the noise power of the tested data. A joint's own effect is tested joint by joint.
Significant also means a practical size: at least {100 * MIN_SHRINK:.0f} % of the total gap removed.</li>
<li><b>Several effects</b>: forward selection. The best significant candidate joins the model; every candidate left
is fitted again on top of it and tested the same way against the model so far (the held-out test on its joints); the
best one that passes joins, the earlier effects are then refitted with the new one held (interactions), and so on.</li>
</ul>
{"<h2>Notes</h2><ul>" + notes + "</ul>" if notes else ""}
{figs}
</body></html>
"""


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON: {type(x).__name__}")


def document_text(result: dict) -> str:
    return json.dumps(result, indent=2, default=_json_default, allow_nan=False) + "\n"


def write_outputs(result: dict, details: dict, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``DIR/diagnosis.json`` and ``DIR/report.html``: both rendered first, written to
    temporaries, then moved into place; on failure nothing new is left (a DIR this call made
    is removed again)."""
    out = Path(out_dir)
    texts = [(out / "diagnosis.json", document_text(result)), (out / "report.html", report_html(result, details))]
    made = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        write_texts_atomic(dict(texts))
    except BaseException:
        if made:
            try:
                out.rmdir()
            except OSError:
                pass
        raise
    return texts[0][0], texts[1][0]
