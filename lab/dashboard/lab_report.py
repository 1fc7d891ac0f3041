"""The lab report a student hands in: one offline HTML file of a dashboard session.

It holds the session's settings, the live figures of each experiment run (kept when a run is
replaced, see :func:`snapshot`), the error table of each run, each lesson's objective with the
student's last check (pass or fail, the numbers it read), and the diagnosis if one was run.
No viser here: :class:`~lab.dashboard.app.SessionView` gathers the pieces.
"""

from __future__ import annotations

import base64
import html
import io
import time
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from lab.dashboard.diagnose_panel import compared_against  # noqa: E402
from lab.dashboard.settings import SESSION_OWN, SETTING_WORDS, describe, shown_value  # noqa: E402

MODE_TITLES = {
    "torque_sine": "Torque sine, arm held (nonlinear (17) vs proportional)",
    "trajectory": "Five-pose trajectory",
    "hybrid_force": "Hybrid force circle on the table",
    "hold": "Free hold",
}


@dataclass(frozen=True)
class RunSnapshot:
    """The last seconds of one experiment run, as the plots showed them."""

    mode: str
    settings: dict
    sim_time_s: float
    series: dict  #: name -> array over ``series["t"]`` (seconds before the snapshot)
    table: tuple  #: (header, rows) of the run's error table


def snapshot(engine) -> RunSnapshot | None:
    """The engine's current run (call under the session's lock); None before anything ran."""
    from dataclasses import asdict

    ch = engine.channels[0]
    if len(ch.display) < 2:
        return None
    s = engine.settings
    t = np.array(ch.series("t"))  # copies: the engine's display rows are a ring it overwrites
    series = {"t": t - t[-1]}
    for j in (1, 2, 3):
        series[f"pa{j}"], series[f"pb{j}"] = ch.series(f"pa{j}") / 1e3, ch.series(f"pb{j}") / 1e3
    if s.mode == "torque_sine":
        j = s.joint
        cyl = engine.params.cylinders[j - 1]
        series["desired"] = np.array(ch.series(f"tau_ref{j}"))
        n = len(t)
        for c in engine.channels:
            tau = cyl.pulley_radius_m * cyl.area_m2 * (c.series(f"pa{j}") - c.series(f"pb{j}"))
            n = min(n, len(tau))
            series[c.name] = np.array(tau)
        series = {k: v[-n:] for k, v in series.items()}
        table = (
            ("torque law", "RMS error [N·m]", "peak error [N·m]", "peak / amplitude"),
            tuple(
                (name, f"{rms:.3f}", f"{peak:.3f}", f"{100 * peak / s.amplitude_nm:.1f} %" if s.amplitude_nm > 1e-6 else "-")
                for name, (rms, peak) in engine.torque_errors().items()
            ),
        )
    elif s.mode in ("trajectory", "hold"):
        for j in (1, 2, 3):
            series[f"joint {j}"] = np.degrees(ch.series(f"q{j}") - ch.series(f"q_ref{j}"))
        table = (
            ("joint", "RMS tracking error, last 2 s [deg]"),
            tuple((f"J{j + 1}", f"{v:.3f}") for j, v in enumerate(engine.tracking_errors_deg())),
        )
    else:
        series["command"], series["sensor"] = -np.array(ch.series("fz_ref")), -np.array(ch.series("fz"))
        est = -np.array(ch.derived_values.view()[:, 0])[-len(t) :]
        series["estimate"] = np.concatenate([np.full(len(t) - len(est), np.nan), est])
        f = engine.forces_n()
        table = (
            ("normal force", "now [N]"),
            tuple((k, f"{-f[k][2]:.1f}") for k in ("command", "sensor", "estimate")) if f else (),
        )
    return RunSnapshot(s.mode, asdict(s), engine.t, series, table)


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def figure(run: RunSnapshot) -> str:
    """The run's plots as a base64 PNG: the mode's own plot above the chamber pressures."""
    sr = run.series
    t = sr["t"]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8.0, 5.2), sharex=True)
    if run.mode == "torque_sine":
        top.plot(t, sr["desired"], "k--", lw=1.2, label="desired")
        for name, colour in (("nonlinear", "#1f77b4"), ("proportional", "#d62728")):
            if name in sr:
                top.plot(t, sr[name], color=colour, lw=1.0, label=name)
                top.plot(t, sr[name] - sr["desired"], color=colour, lw=0.7, alpha=0.5, label=f"error {name}")
        top.set_ylabel("torque [N·m]")
    elif run.mode in ("trajectory", "hold"):
        for j, colour in zip((1, 2, 3), ("#1f77b4", "#ff7f0e", "#2ca02c"), strict=True):
            top.plot(t, sr[f"joint {j}"], color=colour, lw=1.0, label=f"joint {j}")
        top.set_ylabel("tracking error [deg]")
    else:
        for name, colour, dash in (("command", "black", "--"), ("sensor", "#1f77b4", "-"), ("estimate", "#ff7f0e", "-")):
            top.plot(t, sr[name], color=colour, ls=dash, lw=1.0, label=name)
        top.set_ylabel("normal force [N]")
    top.legend(fontsize=7, ncol=3, loc="upper left")
    top.set_title(MODE_TITLES[run.mode], fontsize=10)
    for j, (ca, cb) in zip((1, 2, 3), (("#08519c", "#a50f15"), ("#3182bd", "#de2d26"), ("#6baed6", "#fb6a4a")), strict=True):
        bottom.plot(t, sr[f"pa{j}"], color=ca, lw=0.9, label=f"Pa{j}")
        bottom.plot(t, sr[f"pb{j}"], color=cb, lw=0.9, label=f"Pb{j}")
    bottom.set_ylabel("chamber pressure [kPa abs]")
    bottom.set_xlabel("t − end of the run [s]")
    bottom.legend(fontsize=7, ncol=6, loc="upper left")
    return _png(fig)


def _table(header, rows) -> str:
    e = html.escape
    head = "".join(f"<th>{e(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def report_html(
    settings: dict, runs: list[RunSnapshot], lessons: list, checks: list, diagnosis: dict | None, diagnosis_figures=()
) -> str:
    """The whole report as one self-contained HTML page (figures inlined as PNG)."""
    e = html.escape
    parts = [
        "<h2>Settings now</h2>",
        _table(("setting", "value"), [(SETTING_WORDS.get(k, k), shown_value(k, v)) for k, v in settings.items()]),
        f"<h2>Experiment runs ({len(runs)})</h2>",
    ]
    if not runs:
        parts.append("<p>No run yet.</p>")
    for k, run in enumerate(runs, start=1):
        shown = {key: v for key, v in run.settings.items() if key not in SESSION_OWN}
        parts += [
            f"<h3>Run {k}: {e(MODE_TITLES[run.mode])}, {run.sim_time_s:.1f} s simulated</h3>",
            f"<p class=small>{e(describe(shown))}</p>",
            f'<img alt="run {k}" src="data:image/png;base64,{figure(run)}">',
            _table(*run.table),
        ]
    parts.append("<h2>Lessons</h2>")
    last = {}
    for c in checks:
        last.setdefault(c.lesson, {})[c.passed] = c
    rows = []
    for les in lessons:
        got = last.get(les.number, {})
        c = got.get(True) or got.get(False)
        verdict = "not checked" if c is None else ("passed" if c.passed else "not yet")
        rows.append((f"{les.number}. {les.title}", les.objective.text, verdict, c.feedback if c else ""))
    parts.append(_table(("lesson", "objective", "result", "your numbers"), rows))
    parts.append("<h2>Sim-to-real diagnosis</h2>")
    if diagnosis is None:
        parts.append("<p>No diagnosis was run in this session.</p>")
    else:
        v = diagnosis["verdict"]
        nominal = diagnosis.get("nominal")
        if nominal:
            parts.append(f"<p>Compared against: {e(compared_against(nominal))}</p>")
        parts.append(
            f"<p><b>Verdict: {e(str(v['effect']))}</b> (joints {e(', '.join(map(str, v.get('joints', []))) or '-')}, "
            f"shrink {v.get('shrink', 0.0):.2f})</p>"
        )
        cands = diagnosis.get("candidates", [])
        parts.append(
            _table(
                ("effect", "joints", "gap before", "gap after", "shrink", "significant"),
                [
                    (
                        c["effect"],
                        ", ".join(map(str, c["joints"])) or "-",
                        f"{c['gap_before']:.3f}",
                        f"{c['gap_after']:.3f}",
                        f"{c['shrink']:.2f}",
                        "yes" if c["significant"] else "no",
                    )
                    for c in cands
                ],
            )
        )
        for png, caption in diagnosis_figures:
            data = base64.b64encode(png).decode()
            parts.append(
                f'<figure><img alt="{e(caption)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{e(caption)}</figcaption></figure>"
            )
    stamp = time.strftime("%Y-%m-%d %H:%M", time.localtime())
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>pneumatic-lab report</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto;padding:0 1em}}
table{{border-collapse:collapse;margin:.5em 0}} img{{max-width:100%}} .small{{color:#555}}
td,th{{border:1px solid #bbb;padding:.2em .6em;text-align:left;vertical-align:top}}</style>
</head><body><h1>pneumatic-lab: lab report</h1>
<p class=small>Written {e(stamp)} by the dashboard from this browser tab's session.</p>
{"".join(parts)}
</body></html>
"""
