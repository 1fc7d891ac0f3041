"""The compiled core's disk cache shared by several processes (lab/jit.py).

numba saves a function's cached overload by reading the index, picking the first free data-file
number and writing the index back. Three processes that compile three overloads of one function
at the same moment must leave three entries, each naming its own machine code: else a later
process runs code compiled for other argument types (a segmentation fault in CI, where the
tests' servers and the test process compiled the core at once on a fresh clone).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

MODULE = """
from lab.jit import kernel

@kernel
def weighted(a):
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * (i + 1)
    return s
"""

#: one process: wait for the common start, then compile (or load) one overload and print its value;
#: numba's index write is slowed so that the three saves overlap as they did in CI
RUN = """
import sys, time
sys.path.insert(0, sys.argv[1])
from numba.core import caching
save_index = caching.IndexDataCacheFile._save_index
def slow(self, overloads):
    time.sleep(0.4)
    save_index(self, overloads)
caching.IndexDataCacheFile._save_index = slow
import numpy as np
import toy_kernel
kinds = {
    "float": lambda: np.arange(10.0),
    "strided": lambda: np.arange(20.0)[::2],
    "int": lambda: np.arange(10),
}
start = float(sys.argv[2])
while time.time() < start:
    time.sleep(0.001)
for kind in sys.argv[3:]:
    print(kind, toy_kernel.weighted(kinds[kind]()), flush=True)
print("hits", sum(toy_kernel.weighted.stats.cache_hits.values()))
"""


def _run(folder: Path, start: float, *kinds: str) -> subprocess.Popen:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(folder / "cache"), "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, str(folder / "run.py"), str(folder), str(start), *kinds],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def test_three_processes_compiling_three_overloads_at_once_leave_three_entries(tmp_path):
    (tmp_path / "toy_kernel.py").write_text(textwrap.dedent(MODULE))
    (tmp_path / "run.py").write_text(textwrap.dedent(RUN))
    start = time.time() + 3.0  # after the three have imported numba
    procs = [_run(tmp_path, start, kind) for kind in ("float", "strided", "int")]
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    data_files = sorted(f.name for f in (tmp_path / "cache").rglob("*.nbc"))
    assert len(data_files) == 3, data_files  # unlocked, all three took number 1
    # a fourth process loads all three from the cache, and each is the right one
    check = _run(tmp_path, 0.0, "float", "strided", "int")
    out, err = check.communicate(timeout=120)
    assert check.returncode == 0, err
    lines = dict(line.split() for line in out.splitlines())
    assert lines == {"float": "330.0", "strided": "660.0", "int": "330.0", "hits": "3"}, out
