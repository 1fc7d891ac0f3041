"""Figures of the valve identification (PNG bytes, Agg): Figs. 2-3 of the paper, A_e against current,
and the held-out validation."""

from __future__ import annotations

import numpy as np

from lab.identify.fit import Identification
from lab.identify.samples import PathKey, RunSamples
from lab.identify.surfaces import surface_w
from lab.report_files import png_bytes


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_pngs(ident: Identification) -> list[tuple[str, bytes]]:
    """(caption, PNG bytes) of the three fit figures, in this order: Fig. 2 style (samples and
    the best orifice law (14) per current), Fig. 3 style (samples and the fitted surfaces
    (15)-(16)), and A_e against current with its lines through the origin."""
    plt = _plt()
    fits = ident.paths
    by_key: dict[PathKey, list[RunSamples]] = {}
    for smp in ident.samples:
        by_key.setdefault(smp.key, []).append(smp)
    out = []
    for kind in ("orifice", "surface"):
        fig, axes = plt.subplots(len(fits), 1, figsize=(8.0, 3.2 * len(fits)), squeeze=False)
        for ax, fit in zip(axes[:, 0], fits):
            jf = ident.joints[fit.joint]
            runs = sorted(by_key[(fit.joint, fit.chamber, fit.direction)], key=lambda r: abs(r.current_ma))
            colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(runs)))
            for smp, col in zip(runs, colors):
                step = max(1, len(smp.u_w) // 150)
                ax.plot(smp.p_pa[::step] / 1e3, smp.u_w[::step], ".", ms=2.5, color=col)
                order = np.argsort(smp.p_pa)
                if kind == "orifice":
                    n = fit.currents_ma.index(smp.i_abs_ma)
                    u = fit.areas_m2[n] * smp.orifice_w_per_m2[order]
                else:
                    u = surface_w(smp, fit.poly_w, jf.gamma, ident.p_supply_nominal_pa)[order]
                ax.plot(smp.p_pa[order] / 1e3, u, "-", color=col, lw=1.2, label=f"{abs(smp.current_ma):.2f} mA")
            misfit = fit.orifice_per_current_rms_pct if kind == "orifice" else fit.surface_rms_pct
            ax.set_title(
                f"joint {fit.joint} chamber {fit.chamber} {fit.direction}: rms misfit {misfit:.1f} % of peak", fontsize=9
            )
            ax.set_xlabel("chamber pressure [kPa abs]")
            ax.set_ylabel("u [W]")
            ax.grid(alpha=0.3)
            if len(runs) <= 12:
                ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        caption = (
            "Fig. 2 style: flow samples (dots) and the best orifice law (14), one A_e per current (lines)"
            if kind == "orifice"
            else "Fig. 3 style: flow samples (dots) and the fitted quadratic surfaces (15)-(16) (lines)"
        )
        out.append((caption, png_bytes(fig)))
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(8.0, 4.0))
    for fit in fits:
        (h,) = ax.plot(fit.currents_ma, np.asarray(fit.areas_m2) * 1e6, "o", label=f"J{fit.joint} {fit.chamber} {fit.direction}")
        ii = np.array([0.0, max(fit.currents_ma)])
        ax.plot(ii, fit.area_slope_m2_per_ma * ii * 1e6, "-", color=h.get_color(), lw=0.8)
    for jf in ident.joints.values():
        ii = np.array([0.0, ident.i_max_ma])
        ax.plot(ii, jf.orifice_area_m2_per_ma * ii * 1e6, "k--", lw=0.8)
    ax.set_xlabel("|i| [mA]")
    ax.set_ylabel("A_e [mm²]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    out.append(
        (
            "Effective area A_e of (14) at each current, its line through the origin per path, and the joint's (dashed)",
            png_bytes(fig),
        )
    )
    plt.close(fig)
    return out


def validation_png(ident: Identification) -> tuple[str, bytes] | None:
    """(caption, PNG): held-out misfit per current of the surfaces and of (14), per path, against
    the train misfit and the unfitted datasheet; None without a validation."""
    joints = ident.validation.get("joints", {}) if ident.validation else {}
    paths = [
        (j, ch, d, e) for j, je in joints.items() for ch, ce in je.items() for d, e in ce.items() if e["held_out_currents_ma"]
    ]
    if not paths:
        return None
    plt = _plt()
    fig, axes = plt.subplots(len(paths), 1, figsize=(8.0, 2.9 * len(paths)), squeeze=False)
    for ax, (j, ch, d, e) in zip(axes[:, 0], paths):
        cs = e["held_out_currents_ma"]
        ax.plot(
            cs,
            list(e["surfaces"]["held_out_by_current_pct"].values()),
            "o-",
            color="tab:blue",
            label="surfaces (15)-(16), held out",
        )
        ax.plot(
            cs, list(e["orifice_14"]["held_out_by_current_pct"].values()), "s-", color="tab:red", label="orifice (14), held out"
        )
        every = e["currents_ma"]
        ax.plot(
            every, list(e["surfaces"]["train_by_current_pct"].values()), ":", color="tab:blue", label="surfaces, fitted on all"
        )
        ax.plot(
            every, list(e["orifice_14"]["train_by_current_pct"].values()), ":", color="tab:red", label="orifice, fitted on all"
        )
        ax.plot(every, list(e["datasheet_by_current_pct"].values()), "--", color="0.4", lw=1, label="datasheet, unfitted")
        ax.set_title(
            f"joint {j} chamber {ch} {d}: held out {e['surfaces']['held_out_pct']:.1f} % (surfaces), "
            f"{e['orifice_14']['held_out_pct']:.1f} % (orifice), datasheet {e['datasheet_held_out_currents_pct']:.1f} %",
            fontsize=9,
        )
        ax.set_xlabel("held-out current [mA]")
        ax.set_ylabel("RMS misfit [% of peak]")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    png = png_bytes(fig)
    plt.close(fig)
    return (
        "Held-out validation: each current predicted by a fit on the other currents, RMS misfit over the whole run "
        "(% of that current's peak flow); dotted: the fit on all currents; dashed: the unfitted datasheet; "
        "the title's figures are pooled over the currents (% of the path's peak)",
        png,
    )
