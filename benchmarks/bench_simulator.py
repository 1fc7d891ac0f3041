"""Simulator speed and integration accuracy: a 20 s torque_sine run at 500 Hz.

Prints, for the nominal plant and the bench plant (40 Hz spool dynamics), the simulated-time
to wall-time ratio (best of ``--repeats``), the cost of one controller tick in µs, and the
integration error of the chosen step against a fine reference (RK4 at 0.05 ms) on the same
run: the largest chamber-pressure difference as a percentage of the supply pressure, and the
largest joint-angle difference in degrees. A second case lets the arm move (gravity-
compensated PD plus a torque sine through the nonlinear torque loop) so that the joint
error is not trivially zero. Goals (issue "Core"): >= 50x real time, error < 0.1 % of the
supply on every chamber and < 0.01 deg on every joint.

    python benchmarks/bench_simulator.py [--duration 20] [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np

from lab.control.torque import NonlinearTorque
from lab.sim import experiments as ex

REFERENCE_STEP_S = 0.05e-3


def torque_sine_case(ps: ex.PlantSettings, duration_s: float):
    """The issue's case: E2's 10 N m sine on joint 1 at 5 Hz, arm held still, nonlinear law."""
    result, _ = ex.run_torque_sine(ex.TorqueSineSettings(duration_s=duration_s, frequency_hz=5.0), ps)
    return result


def moving_arm_case(ps: ex.PlantSettings, duration_s: float):
    """The arm free: tau_d = G(q) + PD to the start pose + 3 N m sines, through law (17)."""
    plant = ex.make_plant(ps, ())
    params = plant.params
    q0 = [0.3, 0.5, -1.0]
    g0 = plant.arm.gravity(q0)
    area = [c.pulley_radius_m * c.area_m2 for c in params.cylinders]
    p0 = 0.55 * ps.p_supply_pa
    x0 = plant.initial_state(q0, [p0 + g0[j] / (2 * area[j]) for j in range(3)], [p0 - g0[j] / (2 * area[j]) for j in range(3)])
    ctrl = NonlinearTorque(params, 40.0)
    kp, kd = 40.0, 4.0
    prev = {"q": None}

    def policy(m):
        q = m.q
        qd = [0.0] * 3 if prev["q"] is None else [(a - b) * ps.rate_hz for a, b in zip(q, prev["q"])]
        prev["q"] = q
        g = plant.arm.gravity(q)
        w = 2.0 * math.pi * 1.0
        tau = [g[j] + kp * (q0[j] - q[j]) - kd * qd[j] + 3.0 * math.sin(w * m.t + j) for j in range(3)]
        dtau = [3.0 * w * math.cos(w * m.t + j) for j in range(3)]
        return ctrl.current_ma(m, tau, dtau), tau

    sim = ex.make_simulator(plant, ps, 0)
    return sim.run(x0, duration_s, policy, ("tau_ref1", "tau_ref2", "tau_ref3"))


def measure(case, ps: ex.PlantSettings, duration_s: float, repeats: int) -> dict:
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = case(ps, duration_s)
        walls.append(time.perf_counter() - t0)
    wall = min(walls)
    ref = case(replace(ps, substeps=round(1.0 / ps.rate_hz / REFERENCE_STEP_S)), duration_s)
    a, b = result.states, ref.states
    p_err = np.max(np.abs(a[:, 6:12] - b[:, 6:12])) / ps.p_supply_pa * 100.0
    q_err = np.degrees(np.max(np.abs(a[:, 0:3] - b[:, 0:3])))
    n_ticks = len(result.states)
    return {
        "ratio": duration_s / wall,
        "tick_us": wall / n_ticks * 1e6,
        "n_sub": result.n_substeps,
        "p_err_pct": p_err,
        "q_err_deg": q_err,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run (default 20)")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats; the best is reported (default 3)")
    ap.add_argument("--quick", action="store_true", help="2 s runs, one repeat (a smoke test)")
    args = ap.parse_args()
    duration, repeats = (2.0, 1) if args.quick else (args.duration, args.repeats)
    plants = {"nominal": ex.PlantSettings(), "bench (40 Hz spool)": ex.PlantSettings(valve_dynamics=True)}
    cases = {"torque_sine 5 Hz, arm held": torque_sine_case, "moving arm": moving_arm_case}
    print(f"{duration:g} s runs at 500 Hz; reference RK4 at {REFERENCE_STEP_S * 1e3:g} ms; best of {repeats}")
    print(
        f"{'case':28s} {'plant':20s} {'x real time':>11s} {'us/tick':>8s} {'RK4/tick':>8s} {'p err %Ps':>10s} {'q err deg':>10s}"
    )
    for cname, case in cases.items():
        for pname, ps in plants.items():
            r = measure(case, ps, duration, repeats)
            print(
                f"{cname:28s} {pname:20s} {r['ratio']:11.1f} {r['tick_us']:8.1f} {r['n_sub']:8d} "
                f"{r['p_err_pct']:10.2e} {r['q_err_deg']:10.2e}"
            )


if __name__ == "__main__":
    main()
