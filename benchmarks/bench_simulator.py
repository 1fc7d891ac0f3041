"""Simulator speed and integration accuracy: 20 s runs at 500 Hz on the compiled core.

Prints, for the ideal plant and the bench plant (40 Hz spool, seal friction, the +-10 mA
driver), the simulated-time to wall-time ratio (best of ``--repeats``), the cost of one
controller tick in µs, and the integration error of the chosen step against a fine reference
(RK4 at 0.05 ms) on the same run: the largest chamber-pressure difference as a percentage of
the supply pressure, and the largest joint-angle difference in degrees. Cases: E2's
torque_sine (arm held), the arm moving (E3's five-pose tour through Slotine-Li and law (17),
repeated), then the cost of a tick of the three experiments, and how long numba takes to
compile the core (cold: an empty cache; warm: the cache filled). Every case runs on the
compiled tick (lab/sim/tick.py). Goals (issue 10): torque_sine (bench) >= 200x real time,
the moving arm >= 150x, error <= 0.1 % of the supply and <= 0.01 deg.

    python benchmarks/bench_simulator.py [--duration 20] [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from lab.sim import experiments as ex
from lab.sim import motion_experiments as mx

REFERENCE_STEP_S = 0.05e-3
REPO = Path(__file__).resolve().parents[1]
#: A process that runs one short run of each kind (compiling the core unless the cache has it).
COMPILE_PROBE = (
    "import time; t = time.perf_counter(); "
    "from lab.sim import experiments as ex, motion_experiments as mx; "
    "ex.run_torque_sine(ex.TorqueSineSettings(duration_s=0.01), ex.PLANTS['bench']); "
    "mx.run_hybrid_force(mx.HybridSettings(duration_s=0.01), ex.PLANTS['bench']); "
    "print(time.perf_counter() - t)"
)


def torque_sine_case(ps: ex.PlantSettings, duration_s: float):
    """The issue's case: E2's 10 N m sine on joint 1 at 5 Hz, arm held still, nonlinear law."""
    result, _ = ex.run_torque_sine(ex.TorqueSineSettings(duration_s=duration_s, frequency_hz=5.0), ps)
    return result


def moving_arm_case(ps: ex.PlantSettings, duration_s: float):
    """The arm moving: E3's five-pose tour (Slotine-Li over law (17)), repeated for the duration."""
    result, _ = mx.run_trajectory(mx.TrajectorySettings(duration_s=duration_s, repeat=True), ps)
    return result


def tick_cost_us(ps: ex.PlantSettings, duration_s: float, repeats: int) -> dict[str, float]:
    """µs per tick of the three experiments' runners (torque_sine, trajectory, hybrid_force)."""
    runs = {
        "torque_sine": lambda: ex.run_torque_sine(ex.TorqueSineSettings(duration_s=duration_s, frequency_hz=5.0), ps),
        "trajectory": lambda: mx.run_trajectory(mx.TrajectorySettings(duration_s=duration_s), ps),
        "hybrid_force": lambda: mx.run_hybrid_force(mx.HybridSettings(duration_s=duration_s), ps),
    }
    out = {}
    for name, run in runs.items():
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            result, _ = run()
            best = min(best, time.perf_counter() - t0)
        out[name] = best / len(result.states) * 1e6
    return out


def compile_seconds() -> tuple[float, float]:
    """Wall time of a short run in a fresh process with an empty numba cache (cold), then again (warm)."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(REPO))
        times = []
        for _ in range(2):
            cmd = [sys.executable, "-c", COMPILE_PROBE]
            out = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, check=True)
            times.append(float(out.stdout.split()[-1]))
    return times[0], times[1]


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
    plants = {"ideal": ex.PLANTS["ideal"], "bench": ex.PLANTS["bench"]}
    cases = {"torque_sine 5 Hz, arm held": torque_sine_case, "moving arm": moving_arm_case}
    print(f"{duration:g} s runs at 500 Hz; reference RK4 at {REFERENCE_STEP_S * 1e3:g} ms; best of {repeats}")
    print(
        f"{'case':28s} {'plant':20s} {'x real time':>11s} {'us/tick':>8s} {'RK4/tick':>8s} {'p err %Ps':>10s} {'q err deg':>10s}"
    )
    for case in cases.values():  # compile (or load from the cache) before anything is timed
        case(plants["bench"], 0.01)
    for cname, case in cases.items():
        for pname, ps in plants.items():
            r = measure(case, ps, duration, repeats)
            print(
                f"{cname:28s} {pname:20s} {r['ratio']:11.1f} {r['tick_us']:8.1f} {r['n_sub']:8d} "
                f"{r['p_err_pct']:10.2e} {r['q_err_deg']:10.2e}"
            )
    costs = tick_cost_us(ex.PLANTS["bench"], duration, repeats)
    print("µs per tick, bench plant: " + ", ".join(f"{name} {us:.1f}" for name, us in costs.items()))
    if args.quick:
        print("numba compile time: not measured with --quick")
    else:
        cold, warm = compile_seconds()
        print(f"numba: a fresh process's first short runs take {cold:.1f} s with an empty cache (compiling), {warm:.1f} s warm")


if __name__ == "__main__":
    main()
