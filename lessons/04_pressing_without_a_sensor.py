"""Lesson 4: Pressing without a force sensor — hybrid control at 50 N and 220 N; the estimate vs the sensor."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from lab.lessons import Lesson, Objective, Step, main


def objective(engine):
    s = engine.settings
    forces = engine.forces_n()
    if s.mode != "hybrid_force" or s.force_n < 200:
        return False, "Run the hybrid circle pressing 200 N or more (preset 'Press 220 N')."
    if engine.t < 2.0 or not forces:
        return False, "Let the force ramp in first."
    sensor, est, cmd = -forces["sensor"][2], -forces["estimate"][2], -forces["command"][2]
    if abs(sensor - cmd) > 0.1 * cmd:
        return False, f"The table feels {sensor:.0f} N for {cmd:.0f} N commanded."
    if abs(est - sensor) > 15:
        return False, f"The pressure estimate {est:.0f} N is far from the sensor's {sensor:.0f} N."
    return True, f"{sensor:.0f} N on the table for {cmd:.0f} N commanded, estimated {est:.0f} N from pressures alone."


def headless(out: Path):
    from lab import figures
    from lab.model.arm import ArmModel
    from lab.reproduce import tip_and_force_estimate
    from lab.sim import experiments as ex
    from lab.sim import motion_experiments as mx

    arm, checks = ArmModel(), []
    for force in (50.0, 220.0):
        r, _ = mx.run_hybrid_force(mx.HybridSettings(force_n=force, laps=1.0), ex.PLANTS["bench"])
        c = r.columns
        tip, f_hat = tip_and_force_estimate(arm, c, ex.PLANTS["bench"].rate_hz)
        sel = c["t"] >= 2.0
        sensor = float(np.mean(-c["fz"][sel]))
        est_rms = float(np.sqrt(np.mean((f_hat[sel, 2] - c["fz"][sel]) ** 2)))
        figures.hybrid(c["t"], c, tip, f_hat, force, [out / f"{force:g}N_{n}.png" for n in ("path", "force", "pressures")])
        checks.append((f"{force:g} N on the table", abs(sensor - force) <= 0.1 * force, f"sensor mean {sensor:.1f} N"))
        checks.append((f"{force:g} N estimate from pressures", est_rms <= 10, f"{est_rms:.1f} N RMS from the sensor"))
    return checks


LESSON = Lesson(
    number=4,
    title="Pressing without a force sensor",
    goals=(
        "command a force on the table open loop with hybrid control (36)-(37)",
        "estimate the tip force from chamber pressures through the Jacobian (§5.6) and compare with the F/T sensor",
        "see the torque limits at 220 N, just under the maximum",
    ),
    steps=(
        Step(
            "The tip circles on the table pressing 50 N. Arrows at the tip: command (black), sensor (blue), estimate (orange).",
            {"mode": "hybrid_force", "force_n": 50.0},
        ),
        Step("Turn friction off: the estimate's lap-periodic error shrinks — it was J⁻ᵀ τ_f.", {"friction": False}),
        Step(
            "Seal friction back on, and press 220 N: chamber pressures approach the supply and atmosphere; the "
            "shoulder uses most of its capacity. Press Check.",
            {"force_n": 220.0, "friction": True},
        ),
    ),
    objective=Objective(
        "Press 200 N or more with the sensor within 10 % of the command and the estimate within 15 N of the sensor.", objective
    ),
    questions=(
        "Why is the force loop open in z, and what keeps the force near F_n anyway?",
        "Where on the circle is the shoulder closest to its torque limit, and why?",
        "How could the lap-periodic estimate error be calibrated out?",
    ),
    headless=headless,
    baseline={"mode": "hybrid_force", "force_n": 50.0},
)

if __name__ == "__main__":
    sys.exit(main(LESSON))
