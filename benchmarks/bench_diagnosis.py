"""Diagnosis speed: a 7-run bundle, about 40 s of data at 500 Hz (issue "Diagnosis": under 60 s).

Simulates the bundle once (three torque sines, the E3 trajectory, a hybrid-force run, a fill
and an exhaust valve test; the plant with a 40 Hz spool unless ``--clean``), then times
``python -m lab diagnose`` on it, the report included, and prints the seconds.

    python benchmarks/bench_diagnosis.py [--repeats 1] [--clean] [--keep DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from lab.diagnosis import command
from lab.logs import write_run
from lab.sim import experiments as ex
from lab.sim import motion_experiments as mx


def make_bundle(out: Path, clean: bool) -> list[Path]:
    ps = ex.PlantSettings(valve_dynamics=not clean)
    runs = [
        (
            "sine_j1_2hz",
            ex.run_torque_sine(ex.TorqueSineSettings(joint=1, frequency_hz=2.0, offset_nm=4.0, duration_s=6.0), ps, 1),
        ),
        (
            "sine_j2_1hz",
            ex.run_torque_sine(ex.TorqueSineSettings(joint=2, frequency_hz=1.0, offset_nm=-6.0, duration_s=6.0), ps, 2),
        ),
        (
            "sine_j3_5hz",
            ex.run_torque_sine(ex.TorqueSineSettings(joint=3, amplitude_nm=5.0, frequency_hz=5.0, duration_s=6.0), ps, 3),
        ),
        ("trajectory", mx.run_trajectory(mx.TrajectorySettings(), ps, 4)),
        ("hybrid_50n", mx.run_hybrid_force(mx.HybridSettings(duration_s=5.0), ps, 5)),
        ("fill_j1_6ma", ex.run_valve_test("valve_fill", ex.ValveTestSettings(joint=1, current_ma=6.0, duration_s=2.5), ps, 6)),
        (
            "exhaust_j2_8ma",
            ex.run_valve_test("valve_exhaust", ex.ValveTestSettings(joint=2, current_ma=8.0, duration_s=2.5), ps, 7),
        ),
    ]
    paths = []
    for name, (result, meta) in runs:
        path = out / f"{name}.csv"
        write_run(path, result.columns, meta)
        paths.append(path)
    return paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--clean", action="store_true", help="the nominal plant (no spool lag)")
    parser.add_argument("--keep", type=Path, help="write the runs and the diagnosis here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        paths = make_bundle(root, args.clean)
        seconds = sum(float(open(p).read().count("\n") - 1) for p in paths) / 500.0
        print(f"simulated {len(paths)} runs, {seconds:.1f} s of data, in {time.perf_counter() - t0:.1f} s")
        parser2 = argparse.ArgumentParser()
        command.add_arguments(parser2)
        times = []
        for k in range(args.repeats):
            ns = parser2.parse_args([*map(str, paths), "--out", str(root / f"diagnosis{k}"), "--quiet"])
            t = time.perf_counter()
            rc = command.run(ns)
            times.append(time.perf_counter() - t)
            assert rc == 0
        print(f"diagnose (7 runs, {seconds:.1f} s at 500 Hz, report included): best {min(times):.1f} s of {args.repeats}")


if __name__ == "__main__":
    main()
