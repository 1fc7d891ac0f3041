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
#: The effects a mystery started in this lesson hides: those the lesson's recordings show whenever
#: the student presses "Add this session's recording" (a 10 s window ending anywhere from 10.5 to
#: 35 s into each run, measured with the dashboard's engine: friction, a supply droop and a payload
#: named in every window tried; a flow saturation once the hard sines of steps 4-6 are added). Not
#: drawn: heat transfer on one joint (none in 3 of 6 trajectory windows ending at 22-35 s: only some
#: phases of the tour show it), an extra valve lag (none in 1 of 3), a leak (closed-loop runs of
#: 20 s move too little air through it: the diagnosis lists it as not exercised; the command line's
#: closed-chamber valve tests show it) and a delay (a 2.2 ms delay on joint 2 behind the bench
#: plant's 40 Hz spool was diagnosed none, measured with seed 0).
LESSON_EFFECTS = ("friction", "supply_pressure_drop", "payload", "flow_saturation")
HARD_SINE = {"mode": "torque_sine", "frequency_hz": 5.0, "amplitude_nm": 20.0}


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
        unseen = [e["effect"] for e in verdict.get("not_exercised", [])]
        said = (
            "The diagnosis finds nothing beyond the bench plant"
            if verdict["effect"] == "none"
            else f"The diagnosis says {verdict['effect']} (joints {', '.join(map(str, verdict['joints'])) or '-'})"
        )
        if unseen:
            said += f"; it also says what your runs could not show: {', '.join(unseen)}"
        small = [e["effect"] for e in verdict.get("too_small", [])]
        if small:
            said += f"; and what it saw but found too small to matter: {', '.join(small)}"
        return (
            False,
            f"{said}. Drive the valves harder (steps 4-6: a 5 Hz, 20 N·m sine on each joint), add those recordings and diagnose again.",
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
            "effect (friction, a supply droop, a flow saturation or a payload) in your plants. The diagnosis compares your runs with the plant you already know, the bench plant: "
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
            "most of it on the held-out 30 %, and whether the improvement is significant; then Check. If the verdict "
            "is none, read which effects your runs *could not show* (listed under the verdict): steps 4-6 "
            "exercise the valves harder.",
            {},
        ),
        Step(
            "A hard sine on joint 1: 5 Hz and 20 N·m push the valve currents towards their 10 mA, where a flow "
            "saturation shows. Let it run 10 s, then 'Add this session's recording'.",
            {**HARD_SINE, "joint": 1},
        ),
        Step("The same on joint 2: 10 s, then 'Add this session's recording'.", {**HARD_SINE, "joint": 2}),
        Step(
            "The same on joint 3 (its smaller cylinder: 20 N·m is half its reach); 10 s, add the recording, then "
            "Diagnose again and Check.",
            {**HARD_SINE, "joint": 3},
        ),
    ),
    objective=Objective("Diagnose your mystery plant's hidden effect from your own recordings.", objective),
    questions=(
        "Why must a candidate be scored on data it was not fitted on?",
        "Which effects show in the chamber level and which only in the rigid-body level?",
        "Why can the torque sine with the arm held still not reveal a payload?",
        "Why do closed-loop runs of a few seconds hide a small leak, and which test would show it?",
    ),
    headless=headless,
    baseline={"mode": "trajectory"},
    mystery_effects=LESSON_EFFECTS,
)

if __name__ == "__main__":
    sys.exit(main(LESSON))
