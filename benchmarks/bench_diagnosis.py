"""Diagnosis speed: a 14-run bundle (issue 10: <= 10 s with forward selection on).

Simulates the bundle once (three torque sines, the E3 trajectory and ten valve tests, fills
and exhausts on every joint at several currents; the plant with a 40 Hz spool unless
``--clean``), then times ``python -m lab diagnose`` on it (forward selection, coverage and the
report included) and prints the seconds, the verdict and the peak memory.

    python benchmarks/bench_diagnosis.py [--repeats 1] [--clean] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

from lab.diagnosis import command
from lab.logs import write_run
from lab.sim import experiments as ex
from lab.sim import motion_experiments as mx

#: (experiment, joint, chamber, current [mA]) of the bundle's ten valve tests
VALVE_TESTS = [
    ("valve_fill", 1, "a", 6.0),
    ("valve_fill", 2, "b", 3.0),
    ("valve_fill", 3, "a", 8.0),
    ("valve_fill", 1, "b", 4.0),
    ("valve_fill", 2, "a", 9.0),
    ("valve_exhaust", 1, "a", 8.0),
    ("valve_exhaust", 2, "b", 6.0),
    ("valve_exhaust", 3, "a", 5.0),
    ("valve_exhaust", 3, "b", 9.0),
    ("valve_exhaust", 2, "a", 2.0),
]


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
    ]
    for k, (kind, joint, chamber, current) in enumerate(VALVE_TESTS):
        test = ex.ValveTestSettings(joint=joint, chamber=chamber, current_ma=current, duration_s=2.5)
        runs.append((f"{kind.split('_')[1]}_j{joint}{chamber}_{current:.0f}ma", ex.run_valve_test(kind, test, ps, 10 + k)))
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
        times, cpus = [], []
        for k in range(args.repeats):
            ns = parser2.parse_args([*map(str, paths), "--out", str(root / f"diagnosis{k}"), "--quiet"])
            t, cpu = time.perf_counter(), time.process_time()
            rc = command.run(ns)
            times.append(time.perf_counter() - t)
            cpus.append(time.process_time() - cpu)
            assert rc == 0
        doc = json.loads((root / "diagnosis0" / "diagnosis.json").read_text())
        v = doc["verdict"]
        chosen = ", ".join(f"{e['effect']} {e['joints']}" for e in v["effects"]) or "none"
        print(f"verdict: {chosen}, combined shrink {v['shrink']:.2f}; not exercised: {[e['effect'] for e in v['not_exercised']]}")
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(
            f"diagnose ({len(paths)} runs, {seconds:.1f} s at 500 Hz, forward selection, coverage and report included): "
            f"best {min(times):.1f} s of {args.repeats} ({min(cpus):.1f} s of CPU: the wall time on a quiet machine); "
            f"peak RSS {peak_mb:.0f} MB"
        )


if __name__ == "__main__":
    main()
