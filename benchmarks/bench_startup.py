"""Start-up of ``python server.py``: wall time from launching it to its "compiled core ready" line
(from then on a new tab's simulation runs at once), cold (an empty numba cache: everything
compiles) and warm (the cache filled), with the server's CPU seconds by then (on a machine other
jobs load, the CPU time says more than the wall time). Goals (issue 10): cold <= 30 s, warm <= 5 s.

    python benchmarks/bench_startup.py [--repeats 1]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
READY = "compiled core ready"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far [s] (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def start_seconds(cache_dir: str, timeout_s: float = 600.0) -> tuple[float, float]:
    """(wall, CPU) seconds from Popen to the server's READY line (the server is stopped afterwards)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, str(REPO / "server.py"), "--port", str(free_port())]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for line in proc.stdout:
            if READY in line:
                return time.perf_counter() - t0, cpu_seconds(proc.pid)
            if time.perf_counter() - t0 > timeout_s:
                break
        raise RuntimeError(f"server.py did not print {READY!r} (exit {proc.poll()})")
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1, help="cold/warm pairs, each with its own empty cache (default 1)")
    args = ap.parse_args()
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as cache:
            cold = start_seconds(cache)
            warm = start_seconds(cache)
        print(
            f"server.py start to '{READY}': cold (empty cache) {cold[0]:.1f} s ({cold[1]:.1f} s of CPU), "
            f"warm {warm[0]:.1f} s ({warm[1]:.1f} s of CPU)",
            flush=True,
        )


if __name__ == "__main__":
    main()
