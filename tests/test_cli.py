"""Tests of the command line, ``python -m lab simulate ...``, run as a subprocess.

Each test runs the real entry point (``sys.executable -m lab``) from the repository root
and checks the files it writes with :func:`lab.logs.read_run` and the reference checker
``shared/tools/validate_log.py``, or, for a bad command, the exit status 2, the one line
on stderr and that no run file was left behind.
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
DAC_STEP_MA = 20.0 / 4095.0  # ROBOT_SPEC.md "Servovalves": 12-bit mid-tread D/A, codes of 20/4095 mA
P_ATM_PA = 101325.0
P_SUPPLY_PA = 790825.0
PRESSURE_NOISE_PA = 300.0
OPTIONS = ("--out", "--duration", "--controller", "--seed", "--set")
EXPERIMENTS = ("torque_sine", "valve_fill", "valve_exhaust")
PLANT_KEYS = ("rate_hz", "p_supply_pa", "valve_dynamics", "current_limit_ma", "friction", "sensor_noise")
VALVE_KEYS = ("joint", "chamber", "current_ma", "duration_s")
SINE_KEYS = ("joint", "amplitude_nm", "frequency_hz", "k_tau_per_s", "kp_ma_per_nm", "p_mean_fraction", "duration_s")


def lab_cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run ``python -m lab ARGS`` from the repository root; capture stdout and stderr."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["COLUMNS"] = "100"  # argparse's wrapping of --help
    return subprocess.run(
        [sys.executable, "-m", "lab", *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def simulate(out: Path, experiment: str, *args: str) -> subprocess.CompletedProcess:
    """A command that must succeed: assert exit 0 and that both files exist."""
    proc = lab_cli("simulate", experiment, "--out", str(out), *args)
    assert proc.returncode == 0, f"exit {proc.returncode}\nstdout: {proc.stdout}\nstderr: {proc.stderr}"
    assert out.is_file() and out.with_suffix(".json").is_file()
    return proc


def is_dac_code(i_ma: np.ndarray | float) -> bool:
    codes = np.asarray(i_ma, dtype=float) / DAC_STEP_MA
    return bool(np.all(np.abs(codes - np.round(codes)) < 1e-6))


def smooth(x: np.ndarray, n: int = 10) -> np.ndarray:
    """Means of consecutive blocks of ``n`` samples (takes the sensor noise out of a trend)."""
    m = len(x) // n
    return x[: m * n].reshape(m, n).mean(axis=1)


# ------------------------------------------------------------------------ torque_sine


@pytest.fixture(scope="module")
def sine_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sine") / "run.csv"
    proc = simulate(out, "torque_sine", "--duration", "0.5")
    return out, proc


def test_torque_sine_writes_a_readable_run(sine_run):
    out, proc = sine_run
    run = read_run(out)
    assert run.n_samples == 250
    assert run.meta["sample_rate_hz"] == 500.0
    np.testing.assert_allclose(np.diff(run.t), 1.0 / 500.0, rtol=0, atol=1e-12)
    assert run.t[0] == 0.0
    assert run.experiment == "torque_sine"
    assert run.robot == "pneumatic_3r"
    assert run.meta["locked_joints"] == [1, 2, 3]
    for name in ("tau_ref1", "tau_ref2", "tau_ref3"):
        assert run.has(name), f"no column {name}"
    assert "valve_test" not in run.meta
    assert str(out) in proc.stdout, "the command should say what it wrote"


def test_torque_sine_references_are_the_sine(sine_run):
    out, _ = sine_run
    run = read_run(out)
    # default settings: 10 N m, 1 Hz on joint 1, the other references zero
    np.testing.assert_allclose(run["tau_ref1"], 10.0 * np.sin(2 * np.pi * run.t), atol=1e-9)
    assert np.all(run["tau_ref2"] == 0.0) and np.all(run["tau_ref3"] == 0.0)
    assert is_dac_code(run.i_ma)
    assert np.max(np.abs(run.i_ma)) <= 2047 * DAC_STEP_MA + 1e-12
    # the arm is locked: every encoder reading is constant
    assert np.all(run.q == run.q[0])


def test_torque_sine_passes_the_reference_checker(sine_run):
    if not VALIDATOR.is_file():
        pytest.skip(f"reference checker {VALIDATOR} not found (expected beside the repository in shared/tools)")
    out, _ = sine_run
    proc = subprocess.run([sys.executable, str(VALIDATOR), str(out)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_default_controller_is_recorded(sine_run):
    out, _ = sine_run
    meta = json.loads(out.with_suffix(".json").read_text())
    assert "nonlinear" in meta["controller"]["name"]


def test_proportional_controller_is_recorded(tmp_path, sine_run):
    out = tmp_path / "p.csv"
    simulate(out, "torque_sine", "--duration", "0.5", "--controller", "proportional")
    run = read_run(out)
    assert "proportional" in run.meta["controller"]["name"]
    assert "nonlinear" not in run.meta["controller"]["name"]
    # a different law makes different currents from the same measurements
    assert not np.array_equal(run.i_ma, read_run(sine_run[0]).i_ma)


def test_rate_hz_1000(tmp_path):
    out = tmp_path / "fast.csv"
    simulate(out, "torque_sine", "--duration", "0.5", "--set", "rate_hz=1000")
    run = read_run(out)
    assert run.meta["sample_rate_hz"] == 1000.0
    assert run.n_samples == 500
    np.testing.assert_allclose(np.diff(run.t), 1e-3, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------- seeds


def test_same_seed_reproduces_the_run_byte_for_byte(tmp_path):
    a, b, c = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"
    simulate(a, "valve_fill", "--duration", "0.2", "--seed", "7")
    simulate(b, "valve_fill", "--duration", "0.2", "--seed", "7")
    simulate(c, "valve_fill", "--duration", "0.2", "--seed", "8")
    assert a.read_bytes() == b.read_bytes()
    assert a.with_suffix(".json").read_bytes() == b.with_suffix(".json").read_bytes()
    assert a.read_bytes() != c.read_bytes()
    ra, rc = read_run(a), read_run(c)
    # the seed changes the noise, not the signal: same currents and encoders, pressures differ
    assert np.array_equal(ra.i_ma, rc.i_ma)
    assert np.array_equal(ra.q, rc.q)
    diff = ra.pa - rc.pa
    assert np.all(diff != 0.0)
    assert 0.5 * np.sqrt(2) * PRESSURE_NOISE_PA < np.std(diff) < 2.0 * np.sqrt(2) * PRESSURE_NOISE_PA


# ------------------------------------------------------------------------ valve tests


def test_valve_fill_chamber_a(tmp_path):
    out = tmp_path / "fill.csv"
    simulate(out, "valve_fill", "--set", "current_ma=6", "--duration", "1")
    run = read_run(out)
    assert run.experiment == "valve_fill"
    assert run.n_samples == 500
    test = run.meta["valve_test"]
    assert test["joint"] == 1 and test["chamber"] == "a"
    i = test["current_ma"]
    assert i > 0
    assert abs(i - 6.0) <= DAC_STEP_MA / 2 + 1e-12
    assert is_dac_code(i)
    # the logged current is the one held, on joint 1 only
    assert np.all(run["i1"] == i)
    assert np.all(run["i2"] == 0.0) and np.all(run["i3"] == 0.0)
    pa1 = run["pa1"]
    assert abs(pa1[0] - P_ATM_PA) < 5 * PRESSURE_NOISE_PA, f"pa1 starts at {pa1[0]} Pa, not atmospheric"
    s = smooth(pa1)
    assert np.all(np.diff(s) > 0), "pa1 should rise throughout a fill"
    assert pa1[-1] > P_ATM_PA + 0.3 * (P_SUPPLY_PA - P_ATM_PA)
    assert pa1.max() < P_SUPPLY_PA + 5 * PRESSURE_NOISE_PA
    # chamber B of the joint under test exhausts: it stays near atmospheric
    assert np.all(np.abs(run["pb1"] - P_ATM_PA) < 5 * PRESSURE_NOISE_PA)


def test_valve_fill_passes_the_reference_checker(tmp_path):
    if not VALIDATOR.is_file():
        pytest.skip(f"reference checker {VALIDATOR} not found (expected beside the repository in shared/tools)")
    out = tmp_path / "fill.csv"
    simulate(out, "valve_fill", "--duration", "0.2")
    proc = subprocess.run([sys.executable, str(VALIDATOR), str(out)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_valve_fill_chamber_b(tmp_path):
    out = tmp_path / "fillb.csv"
    simulate(out, "valve_fill", "--set", "chamber=b", "--duration", "0.5")
    run = read_run(out)
    test = run.meta["valve_test"]
    assert test["chamber"] == "b" and test["joint"] == 1
    assert test["current_ma"] < 0
    assert is_dac_code(test["current_ma"])
    assert np.all(run["i1"] == test["current_ma"])
    pb1 = run["pb1"]
    assert abs(pb1[0] - P_ATM_PA) < 5 * PRESSURE_NOISE_PA
    assert np.all(np.diff(smooth(pb1)) > 0), "pb1 should rise throughout a fill of chamber b"
    assert pb1[-1] > pb1[0] + 1e5
    assert np.all(np.abs(run["pa1"] - P_ATM_PA) < 5 * PRESSURE_NOISE_PA)


def test_valve_exhaust_falls_from_the_supply(tmp_path):
    out = tmp_path / "exhaust.csv"
    simulate(out, "valve_exhaust", "--duration", "0.5")
    run = read_run(out)
    assert run.experiment == "valve_exhaust"
    test = run.meta["valve_test"]
    assert test["chamber"] == "a" and test["current_ma"] < 0  # chamber A exhausts with i < 0
    pa1 = run["pa1"]
    assert abs(pa1[0] - P_SUPPLY_PA) < 5 * PRESSURE_NOISE_PA, f"pa1 starts at {pa1[0]} Pa, not the supply"
    assert np.all(np.diff(smooth(pa1)) < 0), "pa1 should fall throughout an exhaust"
    assert pa1[-1] < pa1[0] - 1e5
    assert pa1.min() > P_ATM_PA - 5 * PRESSURE_NOISE_PA


def test_valve_joint_2(tmp_path):
    out = tmp_path / "j2.csv"
    simulate(out, "valve_fill", "--set", "joint=2", "--set", "current_ma=4", "--duration", "0.3")
    run = read_run(out)
    assert run.meta["valve_test"]["joint"] == 2
    assert np.all(run["i1"] == 0.0) and np.all(run["i3"] == 0.0)
    assert np.all(run["i2"] == run.meta["valve_test"]["current_ma"])
    assert abs(run.meta["valve_test"]["current_ma"] - 4.0) <= DAC_STEP_MA / 2 + 1e-12
    assert run["pa2"][-1] > run["pa2"][0] + 5e4


# ------------------------------------------------------------------------------- help


def test_simulate_help_names_options_experiments_and_keys():
    proc = lab_cli("simulate", "--help")
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    for option in OPTIONS:
        assert option in text, f"simulate --help does not name {option}"
    for experiment in EXPERIMENTS:
        assert experiment in text, f"simulate --help does not name {experiment}"
    for key in PLANT_KEYS + VALVE_KEYS + SINE_KEYS:
        assert key in text, f"simulate --help does not list the --set key {key}"
    for controller in ("nonlinear", "proportional"):
        assert controller in text


def test_top_level_help_names_options_and_experiments():
    proc = lab_cli("--help")
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    missing = [w for w in OPTIONS + EXPERIMENTS if w not in text]
    assert not missing, f"python -m lab --help does not name {missing}"


def test_top_level_help_exits_0_and_names_simulate():
    proc = lab_cli("--help")
    assert proc.returncode == 0, proc.stderr
    assert "simulate" in proc.stdout


# ---------------------------------------------------------------------- bad commands


def _keys_listed(line: str, keys) -> list[str]:
    return [k for k in keys if k not in line]


BAD = [
    # (id, experiment, extra args, words the one error line must contain)
    ("unknown-experiment", "bogus", ["--out", "{d}/x.csv"], ["bogus"]),
    ("missing-out", "torque_sine", [], ["--out"]),
    ("out-not-csv", "torque_sine", ["--out", "{d}/x.txt"], ["--out", ".csv"]),
    ("out-missing-dir", "torque_sine", ["--out", "{d}/nowhere/x.csv"], ["--out", "nowhere"]),
    ("duration-negative", "torque_sine", ["--out", "{d}/x.csv", "--duration", "-1"], ["--duration", "-1"]),
    ("duration-zero", "valve_fill", ["--out", "{d}/x.csv", "--duration", "0"], ["--duration"]),
    ("set-unknown-key", "torque_sine", ["--out", "{d}/x.csv", "--set", "foo=1"], ["foo", "rate_hz", "amplitude_nm"]),
    ("set-no-equals", "torque_sine", ["--out", "{d}/x.csv", "--set", "rate_hz"], ["rate_hz", "KEY=VALUE"]),
    ("set-rate-not-number", "torque_sine", ["--out", "{d}/x.csv", "--set", "rate_hz=abc"], ["rate_hz", "abc"]),
    ("set-rate-too-low", "torque_sine", ["--out", "{d}/x.csv", "--set", "rate_hz=50"], ["rate_hz", "50", "200", "2000"]),
    ("set-rate-too-high", "valve_fill", ["--out", "{d}/x.csv", "--set", "rate_hz=5000"], ["rate_hz", "5000"]),
    ("set-joint-4-valve", "valve_fill", ["--out", "{d}/x.csv", "--set", "joint=4"], ["joint", "4"]),
    ("set-joint-4-sine", "torque_sine", ["--out", "{d}/x.csv", "--set", "joint=4"], ["joint", "4"]),
    ("set-current-20", "valve_fill", ["--out", "{d}/x.csv", "--set", "current_ma=20"], ["current_ma", "20"]),
    ("set-chamber-c", "valve_exhaust", ["--out", "{d}/x.csv", "--set", "chamber=c"], ["chamber", "c"]),
    ("set-bool-word", "torque_sine", ["--out", "{d}/x.csv", "--set", "friction=maybe"], ["friction", "maybe"]),
    ("controller-for-valve", "valve_fill", ["--out", "{d}/x.csv", "--controller", "proportional"], ["--controller"]),
    ("unknown-controller", "torque_sine", ["--out", "{d}/x.csv", "--controller", "bogus"], ["--controller", "bogus"]),
    ("seed-not-int", "torque_sine", ["--out", "{d}/x.csv", "--seed", "abc"], ["--seed", "abc"]),
    # issue 13 item 9: what would not fit in memory is refused before it runs
    ("duration-too-long", "torque_sine", ["--out", "{d}/x.csv", "--duration", "1e6"], ["1e+06 s", "500000 ticks"]),
    ("duration-too-long-arm", "trajectory", ["--out", "{d}/x.csv", "--duration", "1e6"], ["1e+06 s", "500000 ticks"]),
    ("substeps-too-many", "torque_sine", ["--out", "{d}/x.csv", "--set", "substeps=100000000"], ["substeps", "10000"]),
]


@pytest.mark.parametrize("experiment, extra, words", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_command_exits_2_with_one_line(tmp_path, experiment, extra, words):
    args = [a.format(d=tmp_path) for a in extra]
    proc = lab_cli("simulate", experiment, *args)
    assert proc.returncode == 2, f"exit {proc.returncode}\nstderr: {proc.stderr}"
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{proc.stderr}"
    assert "Traceback" not in proc.stderr
    missing = [w for w in words if w not in lines[0]]
    assert not missing, f"the error line does not name {missing}: {lines[0]!r}"
    assert list(tmp_path.rglob("*")) == [], f"files left behind: {list(tmp_path.rglob('*'))}"
    assert proc.stdout == ""


def test_unknown_key_message_lists_every_valid_key(tmp_path):
    for experiment, keys in (("torque_sine", PLANT_KEYS + SINE_KEYS), ("valve_fill", PLANT_KEYS + VALVE_KEYS)):
        proc = lab_cli("simulate", experiment, "--out", str(tmp_path / "x.csv"), "--set", "nosuchkey=1")
        assert proc.returncode == 2
        assert len(proc.stderr.splitlines()) == 1
        missing = _keys_listed(proc.stderr, keys)
        assert not missing, f"{experiment}: the message does not list {missing}: {proc.stderr!r}"
    assert list(tmp_path.iterdir()) == []


def test_failed_command_keeps_an_existing_run(tmp_path):
    out = tmp_path / "run.csv"
    simulate(out, "valve_fill", "--duration", "0.1")
    before = out.read_bytes(), out.with_suffix(".json").read_bytes()
    proc = lab_cli("simulate", "valve_fill", "--out", str(out), "--set", "current_ma=20")
    assert proc.returncode == 2
    assert (out.read_bytes(), out.with_suffix(".json").read_bytes()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv", "run.json"]


def test_infinite_duration_is_a_usage_error(tmp_path):
    proc = lab_cli("simulate", "torque_sine", "--out", str(tmp_path / "x.csv"), "--duration", "inf")
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.splitlines()) == 1, proc.stderr
    assert "--duration" in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_current_below_one_dac_code_is_a_usage_error(tmp_path):
    proc = lab_cli("simulate", "valve_fill", "--out", str(tmp_path / "x.csv"), "--set", "current_ma=0.001", "--duration", "0.1")
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.splitlines()) == 1, proc.stderr
    assert "current_ma" in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_simulate_progress_percentage_follows_the_simulated_time(tmp_path, monkeypatch, capsys):
    """Issue 14: the progress line said 68 % at t = 2.6 of 3 s (the percentage counted the ticks
    before the chunk just run, t those after it). Every line's percentage is 100 t / duration."""
    import re

    from lab.__main__ import main
    from lab.sim import simulator

    monkeypatch.setattr(simulator, "PROGRESS_AFTER_S", 0.0)  # report from the first chunk on
    out = tmp_path / "run.csv"
    args = ["simulate", "torque_sine", "--out", str(out), "--plant", "ideal", "--duration", "3", "--set", "rate_hz=2000"]
    assert main(args) == 0
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("simulating:")]
    assert lines
    for line in lines:
        t, duration, pct = map(float, re.match(r"simulating: t = ([\d.]+) of ([\d.]+) s \((\d+) %\)", line).groups())
        assert duration == 3.0 and abs(pct - 100.0 * t / duration) <= 0.5 + 100.0 * 0.05 / duration, line
