"""Lesson 7: A real seal — fit the lab's friction law to measured cylinders and predict a pressure not seen."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from lab.lessons import Lesson, Objective, Step, main

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "evazillen" / "friction"


def objective(engine):
    s = engine.settings
    if s.mode != "hybrid_force" or not s.friction or s.force_n < 200:
        return False, "Press 200 N or more with seal friction on: where does a pressure-dependent seal bite hardest?"
    forces = engine.forces_n()
    if engine.t < 2.0 or not forces:
        return False, "Let the force ramp in first."
    err = abs(forces["estimate"][2] - forces["sensor"][2])
    return (
        True,
        f"At {-forces['sensor'][2]:.0f} N the pressures run near P_s and P_atm; the estimate is off by {err:.1f} N, mostly J⁻ᵀ τ_f.",
    )


def headless(out: Path):
    from lab.realdata.command import add_arguments, run

    files = sorted(DATA.glob("*_[0-9]bar.csv"))
    if not files:
        return [("the shipped seal data", False, f"no friction files in {DATA}")]
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    code = run(parser.parse_args(["friction", *map(str, files), "--holdout-bar", "7", "--out", str(out)]))
    doc = json.loads((out / "friction.json").read_text())
    checks = [("the fit ran", code == 0, f"exit {code}; report {out / 'friction.html'}")]
    for seal, s in doc["seals"].items():
        checks.append(
            (
                f"{seal}: the best model beats constant Coulomb at 7 bar (by more than the noise)",
                s["beats_coulomb"],
                f"{s['best']} {s['best_holdout_rms_n']:.2f} N vs Coulomb {s['coulomb_holdout_rms_n']:.2f} N RMS, "
                f"noise {s['noise_n']:.2f} N",
            )
        )
        best = s["models"][s["best"]]
        if "load" in best["effects"]:
            lo, hi = best["ci95"]["load_coeff"]
            checks.append(
                (
                    f"{seal}: the pressure term is determined (its 95 % interval excludes 0)",
                    lo > 0,
                    f"mu_L {best['params']['load_coeff']:.4f} (95 % {lo:.4f} to {hi:.4f})"
                    + "".join(f"; {' and '.join(f['params'])} not identifiable" for f in best["not_identifiable"]),
                )
            )
        checks.append(
            (f"{seal}: friction grows with pressure", s["dominant_effect"]["effect"] == "load", s["dominant_effect"]["words"])
        )
    _figure(doc, out / "holdout_rms.png")
    return checks


def _figure(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for k, (seal, s) in enumerate(doc["seals"].items()):
        names = s["ranking"]
        ax.bar([x + 0.27 * k for x in range(len(names))], [s["models"][n]["holdout_rms_n"] for n in names], 0.27, label=seal)
    ax.set_xticks(range(len(names)), [n.replace("coulomb", "C") for n in names], rotation=30, fontsize=7)
    ax.set_ylabel("held-out RMS at 7 bar [N]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


LESSON = Lesson(
    number=7,
    title="A real seal",
    goals=(
        "turn a load-cell force into a seal friction force, fitting the effective piston area",
        "fit MODEL.md §7.1's seal law (the plant's own stribeck_friction) on three pressures and predict the fourth",
        "tell which physical effect a better model captures: friction grows with pressure",
        "scale a measured seal to the arm's 76.2 mm bore and compare with MODEL.md's estimates",
    ),
    steps=(
        Step(
            "At constant gauge pressure p the rod force is F = A_eff p + F_f(v, p), with the seal law "
            "F_f = [F_C + μ_L|A p| + (F_S − F_C) e^{−(v/v_s)²}] tanh(v/v_ε) + b v. The lesson starts with frictionless "
            "seals: the force estimate from the pressures (orange) sits on the sensor (blue). This step gives the arm's "
            "seals the same law (seal friction on) on a light 50 N press: the estimate now wanders from the sensor by a "
            "few N, J⁻ᵀ τ_f. (Outside the browser, `python -m lab real-data friction "
            "../shared/data/evazillen/friction/*.csv --holdout-bar 7 --out DIR` fits the law to measured cylinders; "
            "DIR/friction.html shows the hysteresis loops, measured and predicted at 7 bar.)",
            {"mode": "hybrid_force", "force_n": 50.0, "friction": True},
        ),
        Step(
            "Constant Coulomb friction misses the 7 bar loops by 2.6-8.3 N RMS (O-ring 2.64, NAP310 3.86, X-ring 8.28 N); "
            "adding the pressure term μ_L|A p| "
            "removes 95-100 % of that gap. Press hard, where the chamber pressures run near P_s and P_atm, and "
            "watch the force estimate, which carries J⁻ᵀ τ_f.",
            {"mode": "hybrid_force", "force_n": 220.0, "friction": True},
        ),
    ),
    objective=Objective(
        "Press 200 N or more with seal friction on, and read how far the pressure-based estimate is off.", objective
    ),
    questions=(
        "Why must the piston area be fitted and not taken from the bore?",
        "Viscous and Stribeck terms barely help on held-out data: what in the data (speeds, directions) explains it?",
        "The fitted smoothing v_ε sits on its bound: what kind of friction model would describe the reversals better?",
        "Scaled to 76.2 mm these seals give 30-60 % of MODEL.md's τ_C: which is closer to the real arm, and why?",
    ),
    headless=headless,
    baseline={"mode": "hybrid_force", "force_n": 220.0, "friction": False},  # frictionless seals: step 1 adds them
)

if __name__ == "__main__":
    sys.exit(main(LESSON))
