"""Lesson 3: Following a path — computed torque vs Slotine-Li through the five poses; friction and valve lag."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from lab.lessons import Lesson, Objective, Step, main


def objective(engine):
    s = engine.settings
    if s.mode != "trajectory" or not (s.friction and s.valve_dynamics):
        return False, "Run the five-pose trajectory with friction and valve dynamics on."
    if engine.t < 5.0:
        return False, "Let the arm run through a few poses first."
    rms = engine.tracking_errors_deg()
    if max(rms) >= 1.5:
        return False, "RMS error " + ", ".join(f"{v:.2f}°" for v in rms) + ": which gain stiffens the error dynamics?"
    return True, "RMS error " + ", ".join(f"{v:.2f}°" for v in rms) + " — below 1.5° on every joint."


def headless(out: Path):
    from lab import figures
    from lab.reproduce import tracking_rms_deg
    from lab.sim import experiments as ex
    from lab.sim import motion_experiments as mx

    runs, rms = {}, {}
    for outer in ("slotine_li", "computed_torque"):
        for plant in ("bench", "ideal"):
            r, _ = mx.run_trajectory(mx.TrajectorySettings(outer=outer), ex.PLANTS[plant])
            runs[(outer, plant)] = r.columns
            rms[(outer, plant)] = tracking_rms_deg(r.columns)
    r, _ = mx.run_trajectory(mx.TrajectorySettings(), ex.PlantSettings(valve_dynamics=True, friction=False))
    no_friction = tracking_rms_deg(r.columns)
    figures.trajectory(runs, out / "fig6_trajectory.png", out / "fig7_slotine_li.png", out / "fig8_computed_torque.png")
    bench = rms[("slotine_li", "bench")]
    return [
        (
            "ideal plant tracks",
            max(max(rms[(o, "ideal")]) for o in ("slotine_li", "computed_torque")) < 0.05,
            "below 0.05° on every joint",
        ),
        (
            "bench plant: 0.3-3° per joint",
            all(0.3 <= v <= 3 for o in ("slotine_li", "computed_torque") for v in rms[(o, "bench")]),
            str(bench),
        ),
        (
            "friction dominates the error",
            max(no_friction) < 0.5 * max(bench),
            f"without friction {np.round(no_friction, 2).tolist()}°",
        ),
    ]


LESSON = Lesson(
    number=3,
    title="Following a path",
    goals=(
        "track the five poses with computed torque (28) and Slotine-Li (33) over the torque loop",
        "see the hierarchy at work: the torque error enters the rigid body as a disturbance (29)-(31)",
        "find what limits the tracking: friction more than valve lag",
    ),
    steps=(
        Step(
            "Slotine-Li with Λ = 8/s and K_D = (8, 15, 4) N·m·s/rad, the realistic bench plant.",
            {"mode": "trajectory", "outer": "slotine_li"},
        ),
        Step(
            "Computed torque with ω = 15 rad/s (K_p = ω², K_v = 2ω). Joint 3's small inertia makes it the weak one.",
            {"outer": "computed_torque"},
        ),
        Step(
            "Turn friction off: the error drops several-fold. Friction, not the valve, dominates the 1-3°.", {"friction": False}
        ),
        Step(
            "Turn friction back on and raise Slotine-Li's Λ to 12/s: the error dynamics stiffen and every "
            "joint tracks within about 1.2°. Press Check (or raise Λ further).",
            {"friction": True, "outer": "slotine_li", "lambda_per_s": 12.0},
        ),
    ),
    objective=Objective("With friction and valve dynamics on, track the five poses within 1.5° RMS on every joint.", objective),
    questions=(
        "Why does the error spike at the velocity reversals and the dwells?",
        "What does the hierarchy theorem (20)-(25) need from the torque loop, and does our torque loop give it?",
        "Why does the ideal plant track to hundredths of a degree and not exactly?",
    ),
    headless=headless,
    baseline={"mode": "trajectory", "outer": "slotine_li"},
)

if __name__ == "__main__":
    sys.exit(main(LESSON))
