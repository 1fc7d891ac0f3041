"""Run-log speed: write and read a 40 s, 500 Hz run (20 000 rows, 20 columns).

    python benchmarks/bench_logs.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from lab.logs import read_run, write_run


def main() -> None:
    n = 20_000
    rng = np.random.default_rng(0)
    cols = {"t": np.arange(n) / 500.0}
    for j in (1, 2, 3):
        cols[f"q{j}"] = rng.uniform(-1, 1, n)
        cols[f"pa{j}"] = rng.uniform(2e5, 7e5, n)
        cols[f"pb{j}"] = rng.uniform(2e5, 7e5, n)
        cols[f"i{j}"] = rng.uniform(-9, 9, n)
        cols[f"tau_ref{j}"] = rng.uniform(-10, 10, n)
    cols["ps"] = np.full(n, 790825.0)
    meta = {"robot": "pneumatic_3r", "experiment": "free", "sample_rate_hz": 500.0}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "long.csv"
        t0 = time.perf_counter()
        write_run(path, cols, meta)
        t1 = time.perf_counter()
        run = read_run(path)
        t2 = time.perf_counter()
        size_mb = path.stat().st_size / 1e6
    print(f"{n} rows x {len(run.columns)} columns ({size_mb:.1f} MB): write {t1 - t0:.3f} s, read {t2 - t1:.3f} s")


if __name__ == "__main__":
    main()
