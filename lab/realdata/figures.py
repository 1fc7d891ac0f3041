"""Figures of ``real-data`` (PNG bytes, Agg): friction loops and held-out errors per model; chamber decays
and their rates against MODEL.md §7.6."""

from __future__ import annotations

import math

import numpy as np

from lab.params import RobotParams, load_params
from lab.realdata import friction_fit as ff
from lab.realdata import leakage_fit as lf
from lab.report_files import png_bytes


def _png(fig) -> bytes:
    return png_bytes(fig, dpi=85)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def friction_figures(analyses: list[ff.SealAnalysis]) -> list[tuple[str, bytes]]:
    """(caption, PNG) per seal: the hysteresis loops, friction against position, measured and predicted;
    then the held-out RMS of every model."""
    plt = _plt()
    out = []
    for a in analyses:
        runs = sorted(a.runs, key=lambda r: r.run.nominal_bar)
        best, base = a.best.law, a.baseline.law
        fig, axes = plt.subplots(1, len(runs), figsize=(3.6 * len(runs), 3.6), squeeze=False, sharey=True)
        for ax, r in zip(axes[0], runs):
            x, p, f = r.position_m * 1e3, r.gauge_pa, r.force_n
            offset = best.area_m2 * p  # the pressure force of the best model, taken off everything
            ax.plot(x, f - offset, ".", color="0.6", ms=1.2, label="measured")
            for seg in r.segments:
                xs = seg.position_m * 1e3
                ax.plot(
                    xs, base.force_n(seg.velocity_m_s, seg.gauge_pa) - best.area_m2 * seg.gauge_pa, "--", color="tab:red", lw=0.7
                )
                ax.plot(xs, best.friction_n(seg.velocity_m_s, seg.gauge_pa), "-", color="tab:blue", lw=0.9)
            held = r.run.nominal_bar == a.holdout_bar
            rms = a.best.holdout_rms_n if held else ff.rms_n(best, [r])
            ax.set_title(
                f"{r.run.nominal_bar:g} bar{' (held out)' if held else ''}: best {rms:.2f} N rms",
                fontsize=9,
                color="tab:purple" if held else "black",
            )
            ax.set_xlabel("position [mm] (+ = pushed in)")
            ax.grid(alpha=0.3)
        axes[0, 0].set_ylabel("F - A_eff p [N]")
        axes[0, 0].plot([], [], "-", color="tab:blue", label=f"best: {a.best.name}")
        axes[0, 0].plot([], [], "--", color="tab:red", label="Coulomb")
        axes[0, 0].legend(fontsize=7, loc="best")
        fig.suptitle(f"{a.seal}: friction loops, fitted on {', '.join(f'{b:g}' for b in a.train_bar)} bar", fontsize=10)
        fig.tight_layout()
        out.append(
            (
                f"{a.seal}: measured rod force minus the best model's pressure force A_eff p (grey), the best model's "
                f"friction (blue) and Coulomb friction's prediction (red dashed), at every pressure; "
                f"the {a.holdout_bar:g} bar panel was not used in the fit",
                _png(fig),
            )
        )
        plt.close(fig)
    if analyses:
        names = list(ff.model_name(e) for e in ff.MODELS)
        fig, ax = plt.subplots(figsize=(9.0, 3.8))
        width = 0.8 / len(analyses)
        for k, a in enumerate(analyses):
            ax.bar(np.arange(len(names)) + k * width, [a.fits[n].holdout_rms_n for n in names], width, label=a.seal)
        ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2)
        ax.set_xticklabels(
            [n.replace("coulomb", "C").replace("viscous", "v").replace("stribeck", "S").replace("load", "mu_L") for n in names],
            fontsize=8,
        )
        ax.set_ylabel(f"held-out RMS at {analyses[0].holdout_bar:g} bar [N]")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=8)
        fig.tight_layout()
        out.append(("Held-out RMS force error of every model (C Coulomb, v viscous, S Stribeck, mu_L pressure term)", _png(fig)))
        plt.close(fig)
    return out


def leakage_figures(analyses: list[lf.ChamberAnalysis], params: RobotParams | None = None) -> list[tuple[str, bytes]]:
    plt = _plt()
    air = (params or load_params()).air
    colours = {"linear": "tab:blue", "laminar": "tab:orange", "orifice": "tab:green"}
    n = len(analyses)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 3.3 * rows), squeeze=False)
    for ax, a in zip(axes.flat, analyses):
        t, p = a.t_s, a.gauge_pa
        ax.plot(t, p / 1e5, ".", color="0.6", ms=1.5, label="measured")
        tt = t[a.start : a.stop]
        for law, f in a.fits.items():
            model = lf.simulate(law, f.kappa, f.p0_pa, tt, air, a.polytropic_n) - air.p_atm_pa
            ax.plot(tt, model / 1e5, "-", color=colours[law], lw=1.0, label=f"{law} {f.holdout_rms_pa / 1e3:.2f} kPa")
        ax.axvline(t[a.split], color="k", lw=0.7, ls=":")
        ax.set_title(f"{a.material} (best {a.best.law})", fontsize=9)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("gauge [bar]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    out = [
        (
            "Chamber pressure (grey) and each leak law fitted on the first half of the decay (left of the dotted line), "
            "predicting the second; legend: held-out RMS",
            _png(fig),
        )
    ]
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    names = [a.material for a in analyses]
    ax.bar(names, [a.fits["linear"].decay_pa_s_at_ref / 1e3 for a in analyses], color="tab:blue")
    lo, hi = lf.MODEL_RANGES["decay_kpa_s"]
    ax.axhspan(lo, hi, color="tab:red", alpha=0.2, label="MODEL.md §7.6 (arm, mid volume)")
    ax.set_yscale("log")
    ax.set_ylabel("decay at 5 bar gauge [kPa/s]")
    ax.tick_params(axis="x", labelrotation=30, labelsize=8)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    out.append(("Pressure decay rate at 5 bar gauge, linear law, against MODEL.md §7.6's range for the arm", _png(fig)))
    plt.close(fig)
    return out
