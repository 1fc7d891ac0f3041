"""The identification on disk: ``valve.json`` (``pneumatic-valve/1``) and a self-contained ``report.html``."""

from __future__ import annotations

import html
import math
from pathlib import Path

from lab.identify.figures import figure_pngs, validation_png
from lab.identify.fit import Identification
from lab.identify.samples import END_BAND
from lab.report_files import figures_html, write_texts_atomic
from lab.valve_file import check_valve_data, valve_file_text


def _pct(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.2f}"


def _ci(pair) -> str:
    return "–" if not pair else f"[{pair[0]:.4g}, {pair[1]:.4g}]"


def _validation_rows(ident: Identification) -> str:
    rows = []
    for j, je in ident.validation.get("joints", {}).items():
        for ch, ce in je.items():
            for d, e in ce.items():
                s, o = e["surfaces"], e["orifice_14"]
                by = ", ".join(f"{c}: {v:.1f}" for c, v in s["held_out_by_current_pct"].items())
                rows.append(
                    f"<tr><td>{j}</td><td>{ch}</td><td>{d}</td><td>{_pct(s['train_pct'])}</td><td>{_pct(s['held_out_pct'])}</td>"
                    f"<td>{_pct(o['train_pct'])}</td><td>{_pct(o['held_out_pct'])}</td>"
                    f"<td>{_pct(e['datasheet_held_out_currents_pct'])}</td><td>{html.escape(by)}</td></tr>"
                )
    return "".join(rows)


def _interval_rows(ident: Identification) -> str:
    rows = []
    for j, je in ident.uncertainty.get("joints", {}).items():
        g = je["gamma"]
        how = "fixed (not identified by these runs)" if g.get("fixed") else _ci(g["ci95"])
        rows.append(f"<tr><td>{j}</td><td>gamma</td><td>{g['value']:.4f}</td><td colspan=3>{how}</td></tr>")
        a = je["orifice_area_m2_per_ma"]
        rows.append(
            f"<tr><td>{j}</td><td>orifice area [m²/mA]</td><td>{a['value']:.4g}</td><td colspan=3>{_ci(a['ci95'])}</td></tr>"
        )
        for ch in ("a", "b"):
            for d, e in je.get(ch, {}).items():
                cells = "".join(f"<td>{c:.4g} {_ci(ci)}</td>" for c, ci in zip(e["poly_w"], e["ci95"]))
                rows.append(f"<tr><td>{j}</td><td>{ch} {d} poly_w c0, c1, c2</td><td></td>{cells}</tr>")
        rows.append(f"<tr><td>{j}</td><td colspan=5>{html.escape(je['method'])}</td></tr>")
    return "".join(rows)


def report_html(ident: Identification) -> str:
    """A self-contained HTML report (PNGs as data URIs): metrics, validation, intervals, notes, figures."""
    e = html.escape
    rows = "".join(
        f"<tr><td>{f.joint}</td><td>{f.chamber}</td><td>{f.direction}</td><td>{len(f.currents_ma)}</td><td>{f.n_samples}</td>"
        f"<td>{f.peak_w:.0f}</td><td>{_pct(f.surface_rms_pct)}</td><td>{_pct(f.orifice_rms_pct)}</td>"
        f"<td>{_pct(f.orifice_per_current_rms_pct)}</td><td>{_pct(f.area_linearity_pct)}</td>"
        f"<td>[{f.poly_w[0]:.5g}, {f.poly_w[1]:.5g}, {f.poly_w[2]:.5g}]</td></tr>"
        for f in ident.paths
    )
    joints = "".join(
        f"<tr><td>{j.joint}</td><td>{j.gamma:.4f} ({'fitted' if j.gamma_fitted else 'fixed'})</td>"
        f"<td>{j.orifice_area_m2_per_ma:.4g}</td><td>{j.orifice_area_m2_per_ma * ident.i_max_ma * 1e6:.3f}</td></tr>"
        for j in ident.joints.values()
    )
    runs = "".join(
        f"<tr><td>{e(s.source.name)}</td><td>{s.joint}</td><td>{s.chamber}</td><td>{s.direction}</td>"
        f"<td>{s.current_ma:+.4f}</td><td>{len(s.u_w)}</td><td>{int(s.moving.sum())}</td><td>{s.n_dropped}</td><td>{s.window}</td></tr>"
        for s in ident.samples
    )
    notes = "".join(f"<li>{e(n)}</li>" for n in ident.notes) or "<li>none</li>"
    figs = list(figure_pngs(ident))
    val_fig = validation_png(ident)
    if val_fig is not None:
        figs.insert(0, val_fig)
    validation = (
        f"""<h2>Held-out validation</h2><p>{e(ident.validation["method"])}; {e(ident.validation["measure"])}.
The datasheet column scores the unfitted surfaces on the same held-out runs.</p>
<table><tr><th>joint</th><th>chamber</th><th>direction</th><th>surfaces, train [%]</th><th>surfaces, held out [%]</th>
<th>orifice (14), train [%]</th><th>orifice (14), held out [%]</th><th>datasheet [%]</th>
<th>surfaces held out, by current [mA: %]</th></tr>{_validation_rows(ident)}</table>"""
        if ident.validation
        else "<p>No held-out validation was run.</p>"
    )
    uncertainty = (
        f"""<h2>95 % intervals</h2><table><tr><th>joint</th><th>parameter</th><th>value</th><th colspan=3>interval</th></tr>
{_interval_rows(ident)}</table>"""
        if ident.uncertainty
        else ""
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>Valve identification</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto;line-height:1.4}}
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #bbb;padding:.2em .5em;font-size:.9em}}
img{{max-width:100%}}figcaption{{font-size:.9em;color:#444}}</style></head><body>
<h1>Valve identification (Section IV)</h1>
<p>Flow samples u = (V dP/dt + k P dV/dt)/(k-1) by (6), dP/dt from a quadratic Savitzky-Golay
differentiator; fills in the nominal-supply frame p P<sub>s0</sub>/P<sub>s</sub> (P<sub>s0</sub> =
{ident.p_supply_nominal_pa:.0f} Pa). The surfaces are fitted on the samples farther than {END_BAND:.0%} of
(P<sub>s</sub> - P<sub>atm</sub>) from the end pressure, with the fill's flow zero at P<sub>s</sub>, the exhaust's
zero at P<sub>atm</sub> = {ident.p_atm_pa:.0f} Pa, both monotone in pressure. In-sample misfits are RMS over those
samples, in % of that path's peak |u|. Area linearity: the largest deviation of the per-current A<sub>e</sub> from
their least-squares line through the origin, % of the largest A<sub>e</sub>.</p>
{validation}
<h2>Paths (in sample)</h2><table><tr><th>joint</th><th>chamber</th><th>direction</th><th>currents</th><th>samples</th>
<th>peak |u| [W]</th><th>surfaces (15)-(16) misfit [%]</th><th>orifice (14), linear A<sub>e</sub>, misfit [%]</th>
<th>orifice (14), A<sub>e</sub> per current, misfit [%]</th><th>A<sub>e</sub> linearity [%]</th>
<th>poly_w [W, W/Pa, W/Pa²]</th></tr>{rows}</table>
<h2>Joints</h2><table><tr><th>joint</th><th>gamma</th><th>orifice area [m²/mA]</th>
<th>A<sub>e</sub> at i<sub>max</sub> [mm²]</th></tr>{joints}</table>
{uncertainty}
<h2>Notes</h2><ul>{notes}</ul>
{figures_html(figs)}
<h2>Runs</h2><table><tr><th>run</th><th>joint</th><th>chamber</th><th>direction</th><th>current [mA]</th>
<th>samples</th><th>fitted (pressure moving)</th><th>rows dropped</th><th>window</th></tr>{runs}</table>
</body></html>
"""


def write_outputs(ident: Identification, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``out_dir/valve.json`` and ``out_dir/report.html`` (each atomically); return both paths.

    Both are rendered before anything is written, so a failure leaves the directory as it was.
    """
    out = Path(out_dir)
    doc = ident.valve_document()
    check_valve_data(doc, str(out / "valve.json"))
    texts = {out / "valve.json": valve_file_text(doc, str(out / "valve.json")), out / "report.html": report_html(ident)}
    out.mkdir(parents=True, exist_ok=True)
    write_texts_atomic(texts)
    return out / "valve.json", out / "report.html"
