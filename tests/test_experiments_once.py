"""Each experiment is one definition: a dashboard Engine recording and ``simulate`` of the same
experiment, settings and seed agree sample for sample (issue 10 item 2)."""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest

from lab.dashboard.engine import Engine
from lab.dashboard.settings import Settings
from lab.logs import read_run
from lab.sim import experiments as ex
from lab.sim import motion_experiments as mx

TICKS = 300


def recorded(engine: Engine, name: str, tmp_path) -> dict[str, np.ndarray]:
    with zipfile.ZipFile(io.BytesIO(engine.recording_zip())) as z:
        z.extractall(tmp_path)
    return read_run(tmp_path / f"{name}.csv").columns


def assert_same_samples(dash: dict, cli: dict) -> None:
    shared = [c for c in cli if c in dash]
    assert {"t", "q1", "pa1", "pb3", "i1", "i3", "ps"} <= set(shared), shared
    n = len(dash["t"])
    for c in shared:
        np.testing.assert_array_equal(dash[c], cli[c][:n], err_msg=c)


@pytest.mark.parametrize("seed", [0, 7])
def test_torque_sine_dashboard_equals_simulate(tmp_path, seed):
    engine = Engine(Settings(mode="torque_sine", frequency_hz=2.0, amplitude_nm=12.0, k_tau_per_s=55.0, seed=seed))
    engine.advance(TICKS)
    s = ex.TorqueSineSettings(frequency_hz=2.0, amplitude_nm=12.0, k_tau_per_s=55.0, duration_s=TICKS / 500.0)
    result, _ = ex.run_torque_sine(s, ex.PLANTS["bench"], seed)
    assert_same_samples(recorded(engine, "nonlinear", tmp_path), result.columns)


def test_trajectory_dashboard_equals_simulate(tmp_path):
    engine = Engine(Settings(mode="trajectory", outer="slotine_li", seed=3))
    engine.advance(TICKS)
    result, _ = mx.run_trajectory(mx.TrajectorySettings(duration_s=TICKS / 500.0), ex.PLANTS["bench"], 3)
    assert_same_samples(recorded(engine, "trajectory", tmp_path), result.columns)


@pytest.mark.parametrize("mode", ["trajectory", "hold"])
def test_tour_and_hold_dashboard_equal_simulate(tmp_path, mode):
    """Computed torque on the dashboard's endless tour (or its hold) is simulate's trajectory with ``repeat`` (``hold``)."""
    engine = Engine(Settings(mode=mode, outer="computed_torque", omega_rad_s=12.0, k_tau_per_s=50.0, seed=5))
    engine.advance(TICKS)
    s = mx.TrajectorySettings(
        outer="computed_torque", omega_rad_s=12.0, k_tau_per_s=50.0, repeat=True, hold=mode == "hold", duration_s=TICKS / 500.0
    )
    result, _ = mx.run_trajectory(s, ex.PLANTS["bench"], 5)
    assert_same_samples(recorded(engine, mode, tmp_path), result.columns)


def test_hybrid_force_dashboard_equals_simulate(tmp_path):
    """The dashboard's hybrid force is simulate's E4 with the dashboard's table (its wider friction
    smoothing, the step chosen for the slider's top force) and endless laps."""
    from lab.dashboard.engine import ENDLESS_LAPS, TABLE_SLIP_M_S
    from lab.dashboard.settings import RANGES

    engine = Engine(Settings(mode="hybrid_force", force_n=120.0, k_tau_per_s=60.0, seed=2))
    engine.advance(TICKS)
    s = mx.HybridSettings(
        force_n=120.0, k_tau_per_s=60.0, laps=ENDLESS_LAPS, table_slip_m_s=TABLE_SLIP_M_S, step_force_n=RANGES["force_n"][1]
    )
    result, _ = mx.run_hybrid_force(mx.HybridSettings(**{**s.__dict__, "duration_s": TICKS / 500.0}), ex.PLANTS["bench"], 2)
    dash = recorded(engine, "hybrid_force", tmp_path)
    assert {"fx", "fz", "x_ref", "fz_ref"} <= set(dash)
    assert_same_samples(dash, result.columns)


def test_hybrid_force_dashboard_ramps_the_force_as_e4(tmp_path):
    """The dashboard's hybrid force commands E4's quintic ramp (it used to ramp linearly); its table
    differs from E4's only in a wider friction smoothing (fewer RK4 steps a tick)."""
    from lab.control.references import TableCircle, quintic

    engine = Engine(Settings(mode="hybrid_force", force_n=120.0, seed=2))
    engine.advance(TICKS)
    dash = recorded(engine, "hybrid_force", tmp_path)
    expected = -120.0 * np.array([quintic(t / TableCircle().force_ramp_s)[0] for t in dash["t"]])
    np.testing.assert_allclose(dash["fz_ref"], expected, rtol=0, atol=1e-12)
    k = TICKS // 4  # t = 0.15 s: the quintic is at 2.7 % of the force, a linear ramp at 15 %
    assert abs(dash["fz_ref"][k] - (-120.0 * dash["t"][k])) > 10.0


def test_controllers_do_not_import_the_simulator():
    """Imports flow one way (model <- controllers <- simulation): nothing in lab/control names lab.sim."""
    from pathlib import Path

    control = Path(__file__).resolve().parents[1] / "lab" / "control"
    offenders = [p.name for p in control.glob("*.py") if "lab.sim" in p.read_text()]
    assert offenders == []
