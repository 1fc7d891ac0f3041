"""Lesson 6: A tuning challenge — reach a 5 Hz torque error and a trajectory error with the fewest changes."""

from __future__ import annotations

import sys
from dataclasses import fields
from pathlib import Path

import numpy as np

from lab.lessons import Lesson, Objective, Step, main, torque_peak_pct

TORQUE_TARGET_PCT = 10.0  #: nonlinear peak error at 5 Hz, % of the amplitude
TRACK_TARGET_DEG = 1.0  #: RMS tracking error on every joint


def changes(engine) -> list[str]:
    """The settings changed from the lab's defaults, as the page names them ("K [1/s]")."""
    from lab.dashboard.settings import SETTING_WORDS, Settings

    default = Settings()
    ignore = {"mode", "outer", "frequency_hz", "speed", "seed"}
    return [
        SETTING_WORDS.get(f.name, f.name)
        for f in fields(Settings)
        if f.name not in ignore and getattr(engine.settings, f.name) != getattr(default, f.name)
    ]


PARTS = {"torque": "part 1, the 5 Hz torque sine", "trajectory": "part 2, the five-pose trajectory"}


def _part(engine, part: str, ok: bool, said: str):
    """One part's check: met parts are kept (engine.lesson_state, with the settings changed when each
    was met: the score counts every one of them) and the objective is met once both are."""
    if not ok:
        return False, said + "."
    met = engine.lesson_state.setdefault("lesson6_met", {})
    met[part] = (said, changes(engine))
    other = next(p for p in PARTS if p != part)
    if other in met:
        every = _changed_for_both(engine)
        return (
            True,
            f"both parts with {len(every)} change(s) in all ({', '.join(every)}): {met['torque'][0]}; {met['trajectory'][0]}.",
        )
    return False, f"Part {list(PARTS).index(part) + 1} of 2 met: {said}. Now {PARTS[other]}."


def _changed_for_both(engine) -> list[str]:
    """Every setting changed from the defaults when either part was met, or now (a gain put back
    after its part was met still counts)."""
    met = engine.lesson_state.get("lesson6_met", {})
    every = [c for _, ch in met.values() for c in ch] + changes(engine)
    return list(dict.fromkeys(every))


def objective(engine):
    s = engine.settings
    if not (s.valve_dynamics and s.driver_limit_ma == 10.0 and s.friction):
        return False, "The challenge is under realistic effects: keep valve dynamics and friction on, the driver limit at 10 mA."
    changed = changes(engine)
    if s.mode == "torque_sine":
        if s.frequency_hz < 4.9:
            return False, "Run the torque sine at 5 Hz."
        rel, first = torque_peak_pct(engine)
        if rel is None:
            return False, first
        said = f"5 Hz nonlinear peak error {rel:.1f} % (target < {TORQUE_TARGET_PCT:g} %) with {len(changed)} change(s): {', '.join(changed) or 'none'}"
        return _part(engine, "torque", rel < TORQUE_TARGET_PCT, said)
    if s.mode == "trajectory":
        if engine.t < 5.0:
            return False, "Let the arm run a few poses first."
        rms = engine.tracking_errors_deg()
        said = f"RMS {', '.join(f'{v:.2f}°' for v in rms)} (target < {TRACK_TARGET_DEG:g}°) with {len(changed)} change(s): {', '.join(changed) or 'none'}"
        return _part(engine, "trajectory", max(rms) < TRACK_TARGET_DEG, said)
    return False, "The challenge has two parts: the torque sine at 5 Hz, and the five-pose trajectory."


def headless(out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lab.reproduce import measured_torques, tracking_rms_deg
    from lab.sim import experiments as ex
    from lab.sim import motion_experiments as mx

    ks, errs = (40.0, 60.0, 80.0, 120.0, 160.0), []
    for k in ks:
        r, _ = ex.run_torque_sine(ex.TorqueSineSettings(frequency_hz=5.0, k_tau_per_s=k, duration_s=2.5), ex.PLANTS["bench"])
        c = r.columns
        e = measured_torques(c)[:, 0] - c["tau_ref1"]
        errs.append(float(np.max(np.abs(e[c["t"] >= 1.0]))) / 10.0 * 100.0)
    lams, tracks = (8.0, 12.0, 16.0, 20.0), []
    for lam in lams:
        r, _ = mx.run_trajectory(mx.TrajectorySettings(lambda_per_s=lam), ex.PLANTS["bench"])
        c = r.columns
        tracks.append(max(tracking_rms_deg(c)))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.5))
    a1.plot(ks, errs, "o-")
    a1.axhline(TORQUE_TARGET_PCT, color="k", ls="--")
    a1.set_xlabel("K [1/s]")
    a1.set_ylabel("5 Hz peak error [%]")
    a2.plot(lams, tracks, "o-")
    a2.axhline(TRACK_TARGET_DEG, color="k", ls="--")
    a2.set_xlabel("Slotine-Li Λ [1/s]")
    a2.set_ylabel("worst-joint RMS [deg]")
    fig.tight_layout()
    fig.savefig(out / "tuning.png", dpi=100)
    plt.close(fig)
    k_ok = next((k for k, e in zip(ks, errs, strict=True) if e < TORQUE_TARGET_PCT), None)
    lam_ok = next((lam for lam, e in zip(lams, tracks, strict=True) if e < TRACK_TARGET_DEG), None)
    return [
        ("one change reaches the torque target", k_ok is not None, f"K = {k_ok} /s gives {min(errs):.1f} % at best"),
        ("one change reaches the tracking target", lam_ok is not None, f"Λ = {lam_ok} /s gives {min(tracks):.2f}° at best"),
    ]


LESSON = Lesson(
    number=6,
    title="A tuning challenge",
    goals=(
        "tune the torque loop and the outer loop on the realistic plant",
        "trade gain against noise, valve lag and limit cycles",
        "reach two stated targets with the fewest changes",
    ),
    steps=(
        Step(
            f"Part 1: the torque sine at 5 Hz. Bring the nonlinear law's peak error below {TORQUE_TARGET_PCT:g} %.",
            {"mode": "torque_sine", "frequency_hz": 5.0},
        ),
        Step(
            f"Part 2: the five-pose trajectory. Bring every joint's RMS error below {TRACK_TARGET_DEG:g}°.",
            {"mode": "trajectory"},
        ),
    ),
    objective=Objective(
        f"5 Hz torque error below {TORQUE_TARGET_PCT:g} % and trajectory error below {TRACK_TARGET_DEG:g}° under realistic effects, with the fewest changes.",
        objective,
        score=lambda engine: float(len(_changed_for_both(engine))),
    ),
    questions=(
        "What limits K from above on this plant (MODEL.md §7.2)?",
        "Why does a larger Λ help more than a larger K_D here?",
        "What is the least number of changes, and why can one not do both?",
    ),
    headless=headless,
    baseline={},  # the lab's defaults: the challenge counts changes from them
)

if __name__ == "__main__":
    sys.exit(main(LESSON))
