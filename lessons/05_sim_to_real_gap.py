"""Lesson 5: The sim-to-real gap — a mystery plant with a hidden effect: record, diagnose, see the gap shrink."""

from __future__ import annotations

import sys
from pathlib import Path

from lab.lessons import Lesson, Objective, Step, main

#: The headless run's mystery: drawn among effects a short recording shows clearly.
HEADLESS_EFFECTS = ("payload", "valve_dynamics", "friction")
HEADLESS_SEED = 3
#: What the student already knows of the bench plant, as ``--known`` effects (as the dashboard does)
BENCH_KNOWN = ("valve_dynamics", "friction", "driver_limit:current_limit_ma=10")


def objective(engine):
    from lab.sim.mystery import draw_mystery

    s = engine.settings
    if s.mystery_seed < 0:
        return False, "Start a mystery plant first (Diagnose tab → Mystery plant → Start)."
    result = getattr(engine, "last_diagnosis", None)
    if result is None:
        return False, "Record a few seconds (Diagnose tab → Add this session's recording), then press Diagnose."
    hidden = draw_mystery(s.mystery_seed)
    verdict = result["verdict"]
    if verdict["effect"] != hidden.effect:
        return (
            False,
            f"The diagnosis says {verdict['effect']}. Record another experiment (the trajectory moves every joint) and diagnose again.",
        )
    return True, f"Found it: {hidden.reveal()}; modelled, the gap shrinks by {100 * verdict['shrink']:.0f} % on held-out data."


def headless(out: Path):
    from lab.dashboard.diagnose_panel import report_figures
    from lab.diagnosis.core import diagnose
    from lab.logs import write_run
    from lab.sim import experiments as ex
    from lab.sim import motion_experiments as mx
    from lab.sim.mystery import draw_mystery

    mystery = draw_mystery(HEADLESS_SEED, HEADLESS_EFFECTS)
    plant = ex.PlantSettings(valve_dynamics=True, friction=True, effects=(mystery.spec,))  # the realistic plant
    runs = []
    for k, (name, run) in enumerate(
        (
            ("trajectory", lambda: mx.run_trajectory(mx.TrajectorySettings(duration_s=8.0), plant, seed=1)),
            ("torque_sine", lambda: ex.run_torque_sine(ex.TorqueSineSettings(frequency_hz=2.0, duration_s=4.0), plant, seed=2)),
        )
    ):
        result, meta = run()
        path = out / f"mystery_{k}_{name}.csv"
        write_run(path, result.columns, meta)
        runs.append(path)
    doc = diagnose(runs, out_dir=out / "diagnosis", known=BENCH_KNOWN)
    for k, (png, _caption) in enumerate(report_figures((out / "diagnosis" / "report.html").read_text())):
        (out / f"diagnosis_{k}.png").write_bytes(png)
    verdict = doc["verdict"]
    return [
        (
            "the diagnosis finds the hidden effect",
            verdict["effect"] == mystery.effect,
            f"verdict {verdict['effect']}; {mystery.reveal()}",
        ),
        ("modelling it shrinks the held-out gap", verdict.get("shrink", 0.0) >= 0.5, f"shrink {verdict.get('shrink', 0.0):.2f}"),
        (
            "against the bench plant the student knows",
            [k["effect"] for k in doc["nominal"]["known"]] == [k.split(":")[0] for k in BENCH_KNOWN],
            doc["nominal"]["model"],
        ),
    ]


LESSON = Lesson(
    number=5,
    title="The sim-to-real gap",
    goals=(
        "measure where a plant departs from the nominal model, level by level of the hierarchy",
        "rank candidate effects by how much of the gap each removes on data it was not fitted on",
        "see the gap shrink once the right effect is modelled",
    ),
    steps=(
        Step(
            "Open the Diagnose tab and start a mystery plant (or your teacher starts one): the server hides one more "
            "effect (friction, valve lag, a delay, a leak, heat transfer, supply droop, flow saturation or a payload) "
            "in your plants. The diagnosis compares your runs with the plant you already know, the bench plant: "
            "seal friction, the 40 Hz valve lag and the ±10 mA driver; what is left beyond it is the hidden effect.",
            {"mode": "trajectory"},
        ),
        Step(
            "Let the arm run 10 s, then 'Add this session's recording'. Switch to the torque sine for 10 s and add "
            "that recording too: different experiments excite different effects.",
            {"mode": "torque_sine", "frequency_hz": 2.0},
        ),
        Step(
            "Press Diagnose. Read where the gap lies (which level, which joint, which band), which candidate removes "
            "most of it on the held-out 30 %, and whether the improvement is significant. Then reveal.",
            {},
        ),
    ),
    objective=Objective("Diagnose your mystery plant's hidden effect from your own recordings.", objective),
    questions=(
        "Why must a candidate be scored on data it was not fitted on?",
        "Which effects show in the chamber level and which only in the rigid-body level?",
        "Why can the torque sine with the arm held still not reveal a payload?",
    ),
    headless=headless,
    baseline={"mode": "trajectory"},
)

if __name__ == "__main__":
    sys.exit(main(LESSON))
