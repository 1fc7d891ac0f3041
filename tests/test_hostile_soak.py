"""The soak of issue 13, short: sessions keep running and the server's memory stays bounded while
one client uploads hostile files in a loop (``benchmarks/bench_soak.py``, 30 s instead of 10 min)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_a_short_soak_under_attack(tmp_path):
    out = tmp_path / "soak.json"
    args = ["--sessions", "3", "--seconds", "30", "--warmup", "25", "--json", str(out)]
    proc = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "bench_soak.py"), *args], cwd=REPO, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["attack_rounds"] >= 1 and r["uploads_refused"] >= 4, r
    # loose bounds (a busy CI machine): the 10-minute figures are the benchmark's to report
    assert r["rss_growth_mb"] < 100.0 and r["rss_max_mb"] < r["rss_start_mb"] + 150.0, r
    assert all(ratio is not None and ratio > 0.2 for ratio in r["ratios"]), r
    assert r["errors"] == [] and r["full"] == 0, r
    assert r["server_tracebacks"] == 0 and r["longest_log_line"] < 1000, r
    assert r["server_exit"] == 0 and r["left_in_temp"] == [], r
