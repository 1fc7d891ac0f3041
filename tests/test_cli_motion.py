"""The command line of the moving experiments: ``python -m lab simulate trajectory|hybrid_force``,
and ``reproduce --help``, run as subprocesses (``sys.executable -m lab``) from the repository root.

Good runs are read back with lab.logs.read_run and the reference checker
shared/tools/validate_log.py; bad options exit 2 with one stderr line naming the option and
leave no run file behind.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lab.logs import read_run

REPO = Path(__file__).resolve().parents[1]
VALIDATOR = Path(__file__).resolve().parents[2] / "shared/tools/validate_log.py"
EFFORT_NM = (101.2, 101.2, 44.7)  # URDF effort limits (ROBOT_SPEC.md)


def lab_cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["COLUMNS"] = "100"
    return subprocess.run(
        [sys.executable, "-m", "lab", *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout
    )


def validate(csv: Path) -> None:
    if not VALIDATOR.is_file():
        pytest.skip(f"{VALIDATOR} not present")
    proc = subprocess.run([sys.executable, str(VALIDATOR), str(csv)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def trajectory_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "traj.csv"
    proc = lab_cli("simulate", "trajectory", "--duration", "1", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out, proc


@pytest.fixture(scope="module")
def hybrid_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "hybrid.csv"
    proc = lab_cli("simulate", "hybrid_force", "--duration", "1", "--force-n", "50", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out, proc


def test_trajectory_run_is_a_valid_log(trajectory_run):
    out, proc = trajectory_run
    assert out.is_file() and out.with_suffix(".json").is_file()
    run = read_run(out)
    validate(out)
    assert run.experiment == "trajectory" and run.robot == "pneumatic_3r"
    rate = run.meta["sample_rate_hz"]
    assert run.n_samples == round(1.0 * rate)
    assert np.allclose(np.diff(run.t), 1.0 / rate)
    assert str(run.n_samples) in proc.stdout


def test_trajectory_run_carries_the_references(trajectory_run):
    run = read_run(trajectory_run[0])
    for j in (1, 2, 3):
        assert run.has(f"q_ref{j}") and run.has(f"tau_ref{j}")
        assert np.all(np.abs(run[f"tau_ref{j}"]) <= EFFORT_NM[j - 1] + 1e-6)
    # the first second is the dwell on pose (a) and half of the first move towards (b)
    assert np.allclose([run[f"q_ref{j}"][0] for j in (1, 2, 3)], np.radians([0.0, 20.0, -90.0]), atol=1e-6)
    assert run.meta["contact"] is None
    assert run.meta["locked_joints"] == []
    assert run.meta["controller"]["name"] == "slotine_li+nonlinear_torque"  # the defaults


def test_hybrid_run_is_a_valid_log(hybrid_run):
    out, _ = hybrid_run
    run = read_run(out)
    validate(out)
    assert run.experiment == "hybrid_force"
    assert run.n_samples == round(1.0 * run.meta["sample_rate_hz"])


def test_hybrid_run_columns_and_contact(hybrid_run):
    run = read_run(hybrid_run[0])
    for name in ("fx", "fy", "fz", "x_ref", "y_ref", "z_ref", "fz_ref"):
        assert run.has(name), name
        assert np.all(np.isfinite(run[name])), name
    assert run.meta["contact"] == {"plane_z_m": 0.0, "normal": [0.0, 0.0, 1.0]}
    # the force is ramped in over the first second: 0 at the start, monotone to -50 N
    fz_ref = run["fz_ref"]
    assert fz_ref[0] == 0.0 and np.all(np.diff(fz_ref) <= 0.0) and fz_ref[-1] >= -50.0
    assert np.all(run["z_ref"] == 0.0)
    side = json.loads(hybrid_run[0].with_suffix(".json").read_text())
    assert side["contact"]["plane_z_m"] == 0.0


@pytest.mark.parametrize(
    "args, option",
    [
        (("simulate", "torque_sine", "--force-n", "50"), "--force-n"),
        (("simulate", "hybrid_force", "--outer", "slotine_li"), "--outer"),
        (("simulate", "trajectory", "--outer", "bogus"), "--outer"),
        (("simulate", "trajectory", "--plant", "bogus"), "--plant"),
        (("simulate", "hybrid_force", "--force-n", "-5"), "--force-n"),
    ],
    ids=["force-n-on-torque_sine", "outer-on-hybrid", "outer-bogus", "plant-bogus", "force-n-negative"],
)
def test_bad_option_exits_2_naming_it(tmp_path, args, option):
    out = tmp_path / "run.csv"
    proc = lab_cli(*args, "--duration", "0.1", "--out", str(out))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert option in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists() and not out.with_suffix(".json").exists()
    assert list(tmp_path.iterdir()) == []


def test_reproduce_help():
    proc = lab_cli("reproduce", "--help")
    assert proc.returncode == 0, proc.stderr
    assert "--out" in proc.stdout and "--quick" in proc.stdout
