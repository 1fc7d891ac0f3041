"""Simulator speed and integration accuracy: 20 s runs at 500 Hz on the compiled core.

Prints, for the ideal plant and the bench plant (40 Hz spool, seal friction, the +-10 mA
driver), the simulated-time to wall-time ratio (best of ``--repeats``; then to the process's
CPU time, which other jobs on the machine disturb less), the cost of one
controller tick in µs, and the error of the chosen step against a fine reference (RK4 at
0.05 ms): the largest chamber-pressure difference as a percentage of the supply pressure, and
the largest joint-angle difference in degrees, of the closed loop run again at the fine step
(where the encoders' and the D/A's quantisers amplify any difference) and of the logged
currents replayed open loop at both steps (the integration error itself). Cases: E2's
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
from lab.sim import kernel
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
    return ex.torque_sine_setup(ex.TorqueSineSettings(duration_s=duration_s, frequency_hz=5.0), ps)


def moving_arm_case(ps: ex.PlantSettings, duration_s: float):
    """The arm moving: E3's five-pose tour (Slotine-Li over law (17)), repeated for the duration."""
    return mx.trajectory_setup(mx.TrajectorySettings(duration_s=duration_s, repeat=True), ps)


def replay_states(setup, currents: np.ndarray, rate_hz: float, n_sub: int) -> np.ndarray:
    """The plant's states at each tick under the logged currents held tick by tick (open loop)."""
    plant = setup.plant
    x, h = np.array(setup.x0, dtype=float), 1.0 / rate_hz / n_sub
    out = np.zeros((len(currents), len(x)))
    for k, i_cmd in enumerate(currents):
        out[k] = x
        x = kernel.rk4(k / rate_hz, x, i_cmd, h, n_sub, *plant._arrays(), plant._S)
    return out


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


def session_cpu_ms(sim_s: float = 4.0, ticks_a_call: int = 3) -> dict[str, float]:
    """CPU ms per simulated second of one dashboard session of each mode (the Engine advanced
    ``ticks_a_call`` ticks at a time, as the server's loop does every 5 ms; no rendering)."""
    from lab.dashboard.engine import Engine
    from lab.dashboard.settings import Settings

    out = {}
    for mode in ("torque_sine", "trajectory", "hybrid_force"):
        engine = Engine(Settings(mode=mode))
        engine.advance(ticks_a_call)
        n_calls = round(sim_s * engine.rate_hz / ticks_a_call)
        c0 = time.process_time()
        for _ in range(n_calls):
            engine.advance(ticks_a_call)
        out[mode] = (time.process_time() - c0) / (n_calls * ticks_a_call / engine.rate_hz) * 1e3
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
    """Speed of the run, and its error against a fine reference two ways: the closed loop run again
    at the fine step (the quantisers of the encoders and the D/A amplify any difference: a count
    or a code flips), and the integration error itself, the logged currents replayed open loop
    at the chosen and at the fine step."""
    walls, cpus = [], []
    for _ in range(repeats):
        setup = case(ps, duration_s)
        t0, c0 = time.perf_counter(), time.process_time()
        result, _ = setup.run(ps, 0)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    wall = min(walls)
    fine = round(1.0 / ps.rate_hz / REFERENCE_STEP_S)
    ref, _ = case(replace(ps, substeps=fine), duration_s).run(replace(ps, substeps=fine), 0)
    currents = np.column_stack([result.columns[f"i{j}"] for j in (1, 2, 3)])
    replayed = replay_states(setup, currents, ps.rate_hz, fine)
    out = {"ratio": duration_s / wall, "cpu_ratio": duration_s / min(cpus), "tick_us": wall / len(result.states) * 1e6}
    out["n_sub"] = result.n_substeps
    for key, b in (("loop", ref.states), ("replay", replayed)):
        a = result.states
        out[f"p_{key}"] = np.max(np.abs(a[:, 6:12] - b[:, 6:12])) / ps.p_supply_pa * 100.0
        out[f"q_{key}"] = np.degrees(np.max(np.abs(a[:, 0:3] - b[:, 0:3])))
    return out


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
        f"{'case':28s} {'plant':8s} {'x real time':>11s} {'(CPU)':>7s} {'us/tick':>8s} {'RK4/tick':>8s} "
        f"{'closed loop: p err %Ps':>22s} {'q err deg':>10s} {'replayed: p err %Ps':>20s} {'q err deg':>10s}"
    )
    for case in cases.values():  # compile (or load from the cache) before anything is timed
        case(plants["bench"], 0.01).run(plants["bench"], 0)
    for cname, case in cases.items():
        for pname, ps in plants.items():
            r = measure(case, ps, duration, repeats)
            print(
                f"{cname:28s} {pname:8s} {r['ratio']:11.1f} {r['cpu_ratio']:7.1f} {r['tick_us']:8.1f} {r['n_sub']:8d} "
                f"{r['p_loop']:22.2e} {r['q_loop']:10.2e} {r['p_replay']:20.2e} {r['q_replay']:10.2e}"
            )
    costs = tick_cost_us(ex.PLANTS["bench"], duration, repeats)
    print("µs per tick, bench plant: " + ", ".join(f"{name} {us:.1f}" for name, us in costs.items()))
    ms = session_cpu_ms(0.4 if args.quick else 4.0)
    print(
        "a dashboard session's simulation, CPU ms per simulated s: "
        + ", ".join(f"{mode} {v:.0f} ({1000 / v:.0f} sessions a core)" for mode, v in ms.items())
    )
    if args.quick:
        print("numba compile time: not measured with --quick")
    else:
        cold, warm = compile_seconds()
        print(f"numba: a fresh process's first short runs take {cold:.1f} s with an empty cache (compiling), {warm:.1f} s warm")


if __name__ == "__main__":
    main()
