"""Figures of ``reproduce`` in the style of the paper's Figs. 2-4, 6-8 and 10-15 (PNG, Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

JOINT_COLOURS = ("tab:blue", "tab:orange", "tab:green")


def _save(fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def torque_tracking(traces: dict, freqs, kp: float, path: Path) -> None:
    """Fig. 4: desired and actual torque, and the error, for each frequency and controller."""
    fig, axes = plt.subplots(2, len(freqs), figsize=(4.2 * len(freqs), 6.0), sharex="col")
    for col, f in enumerate(freqs):
        t, ref, _, _ = traces[("nonlinear", f)]
        sel = (t >= 1.0) & (t <= 1.0 + 2.0 / f)
        ax = axes[0, col]
        ax.plot(t[sel], ref[sel], "k--", lw=1.2, label="desired")
        for name, colour in (("nonlinear", "tab:blue"), ("proportional", "tab:red")):
            ax.plot(t[sel], traces[(name, f)][2][sel], color=colour, lw=1.0, label=name)
            axes[1, col].plot(t[sel], traces[(name, f)][3][sel], color=colour, lw=1.0, label=name)
        ax.set_title(f"{f} Hz, 10 N·m on joint 1")
        ax.set_ylabel("torque [N·m]")
        axes[1, col].set_ylabel("error [N·m]")
        axes[1, col].set_xlabel("t [s]")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"E2 torque tracking, bench plant (proportional K_P = {kp:g} mA/(N·m))")
    _save(fig, path)


def kp_sweep(sweep: dict, strokes, threshold: float, path: Path) -> None:
    """The proportional gain sweep: held-step oscillation at each stroke position."""
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    kps = list(sweep)
    for k, sf in enumerate(strokes):
        ax.semilogy(kps, [max(sweep[kp][k], 1e-3) for kp in kps], "o-", label=f"{100 * sf:.0f} % stroke")
    ax.axhline(threshold, color="k", ls="--", lw=1, label="limit-cycle threshold")
    ax.set_xlabel("K_P [mA/(N·m)]")
    ax.set_ylabel("peak-to-peak torque, last 0.5 s [N·m]")
    ax.set_title("E2: largest proportional gain stable over the stroke")
    ax.legend(fontsize=8)
    _save(fig, path)


def decay(t, e, k: float, rate: float, path: Path) -> None:
    """Ideal plant: |e(t)| against e(0) exp(-K t), Eq. (19)."""
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    ax.semilogy(t, np.abs(e) + 1e-6, label="|tau - tau_d| (ideal plant)")
    ax.semilogy(t, abs(e[0]) * np.exp(-k * t), "k--", label=f"e(0) exp(-K t), K = {k:g}/s")
    ax.set_ylim(1e-3, 2 * abs(e[0]))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("torque error [N·m]")
    ax.set_title(f"E2: torque error decays at {rate:.1f}/s")
    ax.legend(fontsize=8)
    _save(fig, path)


def trajectory(runs: dict, path6: Path, path7: Path, path8: Path) -> None:
    """Figs. 6-8: joint angles against the five-pose reference; errors of each outer loop."""
    c = runs[("slotine_li", "bench")]
    fig, ax = plt.subplots(figsize=(8.0, 4.5))
    for j in range(3):
        ax.plot(c["t"], np.degrees(c[f"q_ref{j + 1}"]), "--", color=JOINT_COLOURS[j], lw=1.0)
        ax.plot(c["t"], np.degrees(c[f"q{j + 1}"]), color=JOINT_COLOURS[j], lw=1.0, label=f"joint {j + 1}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("angle [deg]")
    ax.set_title("E3 five-pose trajectory, Slotine-Li, bench plant (dashed: reference)")
    ax.legend(fontsize=8)
    _save(fig, path6)
    for outer, path in (("slotine_li", path7), ("computed_torque", path8)):
        fig, ax = plt.subplots(figsize=(8.0, 4.0))
        for plant, style in (("bench", "-"), ("ideal", ":")):
            c = runs[(outer, plant)]
            for j in range(3):
                err = np.degrees(c[f"q{j + 1}"] - c[f"q_ref{j + 1}"])
                ax.plot(c["t"], err, style, color=JOINT_COLOURS[j], lw=1.0, label=f"joint {j + 1}, {plant}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("tracking error [deg]")
        ax.set_title(f"E3 tracking error, {outer.replace('_', ' ')}")
        ax.legend(fontsize=7, ncol=2)
        _save(fig, path)


def hybrid(t, c, tip, f_hat, force: float, paths) -> None:
    """Figs. 10-15: the tip path against the circle, normal force (command, sensor, estimate), pressures."""
    fig, ax = plt.subplots(figsize=(5.0, 5.0))
    ax.plot(c["x_ref"], c["y_ref"], "k--", lw=1.0, label="reference")
    ax.plot(tip[:, 0], tip[:, 1], lw=1.0, label="tip")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"E4 tip path pressing {force:g} N")
    ax.legend(fontsize=8)
    _save(fig, paths[0])
    fig, ax = plt.subplots(figsize=(8.0, 4.0))
    ax.plot(t, -c["fz_ref"], "k--", lw=1.0, label="command")
    ax.plot(t, -c["fz"], lw=0.8, label="F/T sensor")
    ax.plot(t, -f_hat[:, 2], lw=0.8, label="estimate from pressures")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("normal force on the table [N]")
    ax.set_title(f"E4 normal force, {force:g} N")
    ax.legend(fontsize=8)
    _save(fig, paths[1])
    fig, ax = plt.subplots(figsize=(8.0, 4.0))
    for j in range(3):
        ax.plot(t, c[f"pa{j + 1}"] / 1e3, color=JOINT_COLOURS[j], lw=0.8, label=f"P_a{j + 1}")
        ax.plot(t, c[f"pb{j + 1}"] / 1e3, "--", color=JOINT_COLOURS[j], lw=0.8, label=f"P_b{j + 1}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("chamber pressure [kPa abs]")
    ax.set_title(f"E4 chamber pressures, {force:g} N")
    ax.legend(fontsize=7, ncol=3)
    _save(fig, paths[2])
