"""The compiled tick (lab/sim/tick.py) against the Python tick loop: the same experiment, seed and
controller objects give the same log rows, sample for sample; divergence through the compiled path
raises SimulationDiverged naming time and state; NUMBA_DISABLE_JIT=1 still runs an experiment."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lab.control.hierarchy import TorqueHierarchy
from lab.control.references import clip_to_limits
from lab.errors import SimulationDiverged
from lab.sim import experiments as ex
from lab.sim import motion_experiments as mx
from lab.sim.simulator import CompiledSimulation, Simulation

TICKS = 250
REPO = Path(__file__).resolve().parents[1]


def python_policy(law):
    """The law's own controller objects driven through their Python methods, tick by tick (the
    way the experiments were written before the tick was compiled)."""
    loop, ref, outer = law.torque_loop, law.reference, law.outer
    if outer is None:

        def sine(m):
            tau, dtau = ref.sample(m.t)
            return loop.current_ma(m, tau, dtau), tau

        return sine
    level1 = TorqueHierarchy(loop, outer.arm.effort_nm)
    if law.ref_names[0] == "x_ref":

        def hybrid(m):
            x_d, xd_d, xdd_d = ref.sample(m.t)
            fn = ref.normal_force_n(m.t)
            qd = level1.joint_velocity(m)
            currents, tau = level1.currents(m, qd, outer.torque_ref(m.q, qd, x_d, xd_d, xdd_d, fn))
            return currents, [*x_d, -fn, *tau]

        return hybrid
    arm = outer.arm

    def tour(m):
        q_d, qd_d, qdd_d = clip_to_limits(*ref.sample(m.t), arm.q_lower_rad, arm.q_upper_rad)
        qd = level1.joint_velocity(m)
        currents, tau = level1.currents(m, qd, outer.torque_ref(m.q, qd, q_d, qd_d, qdd_d))
        return currents, [*q_d.tolist(), *tau]

    return tour


def both_paths(setup, ps, seed):
    """(compiled rows, Python rows, compiled states, Python states) of TICKS ticks."""
    out = []
    for compiled in (True, False):
        sim = setup.start(ps, seed)
        assert isinstance(sim, CompiledSimulation)
        if not compiled:
            sim = Simulation(sim.plant, sim.sensors, sim.rate_hz, setup.x0, python_policy(setup.law), sim.n_substeps)
        n_cols = 17 + len(setup.law.ref_names)
        rows, states = np.zeros((TICKS, n_cols)), np.zeros((TICKS, len(setup.x0)))
        sim.advance(TICKS, rows, states)
        out.append((rows, states, sim.pressure_warnings))
    return out


SETUPS = {
    "torque_sine nonlinear": lambda ps: ex.torque_sine_setup(ex.TorqueSineSettings(frequency_hz=5.0, amplitude_nm=20.0), ps),
    "torque_sine proportional": lambda ps: ex.torque_sine_setup(
        ex.TorqueSineSettings(joint=2, controller="proportional", kp_ma_per_nm=1.5, offset_nm=2.0), ps
    ),
    "trajectory slotine_li": lambda ps: mx.trajectory_setup(mx.TrajectorySettings(), ps),
    "trajectory computed_torque proportional": lambda ps: mx.trajectory_setup(
        mx.TrajectorySettings(outer="computed_torque", controller="proportional"), ps
    ),
    "hold": lambda ps: mx.trajectory_setup(mx.TrajectorySettings(hold=True), ps),
    "hybrid_force": lambda ps: mx.hybrid_setup(mx.HybridSettings(force_n=80.0, table_slip_m_s=0.02), ps),
}


@pytest.mark.parametrize("name", SETUPS)
def test_compiled_tick_equals_the_python_tick(name):
    ps = ex.PLANTS["bench"]
    (rc, sc, wc), (rp, sp, wp) = both_paths(SETUPS[name](ps), ps, seed=11)
    np.testing.assert_array_equal(rc, rp)
    np.testing.assert_array_equal(sc, sp)
    assert wc == wp
    assert np.ptp(rc[:, 10:13]) > 0, "the currents moved: the test compares a controlled run"


def test_a_run_past_a_noise_block_equals_the_python_tick():
    """More ticks than one noise block (4096) on the ideal plant: the compiled tick asks for the next block."""
    ps = replace(ex.PLANTS["ideal"], rate_hz=2000.0)
    setup = ex.torque_sine_setup(ex.TorqueSineSettings(duration_s=2.2), ps)
    result, _ = setup.run(ps, 4)
    sim = setup.start(ps, 4)
    python = Simulation(sim.plant, sim.sensors, sim.rate_hz, setup.x0, python_policy(setup.law), sim.n_substeps)
    rows, states = np.zeros((4400, 20)), np.zeros((4400, 12))
    python.advance(4400, rows, states)
    np.testing.assert_array_equal(result.columns["pa1"], rows[:, 4])
    np.testing.assert_array_equal(result.columns["i1"], rows[:, 10])


def test_a_huge_gain_diverges_through_the_compiled_tick():
    ps = ex.PLANTS["bench"]
    setup = mx.trajectory_setup(mx.TrajectorySettings(outer="computed_torque", omega_rad_s=1.0e4), ps)
    sim = setup.start(ps, 0)
    assert isinstance(sim, CompiledSimulation)
    with pytest.raises(SimulationDiverged, match=r"diverged at t = \d+\.\d+ s: .*state: q = \["):
        sim.advance(2000, np.zeros((2000, 23)), np.zeros((2000, len(setup.x0))))


def test_a_non_finite_current_is_reported_by_the_compiled_tick():
    ps = ex.PLANTS["ideal"]
    setup = ex.torque_sine_setup(ex.TorqueSineSettings(), ps)
    setup.law.update(reference=replace(setup.law.reference, amplitude_nm=float("nan")))
    with pytest.raises(SimulationDiverged, match=r"non-finite .* at t = 0\.0000 s; state: q = \["):
        setup.run(ps, 0)


def test_disabled_jit_still_runs_an_experiment():
    """NUMBA_DISABLE_JIT=1: the very same functions as Python, a short run gives the compiled rows."""
    code = (
        "import numpy as np; from lab.sim import experiments as ex, motion_experiments as mx; "
        "r, _ = mx.run_trajectory(mx.TrajectorySettings(duration_s=0.02), ex.PLANTS['bench'], 3); "
        "print(repr(float(r.columns['pa2'][-1])), repr(float(r.columns['i3'][-1])))"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    result, _ = mx.run_trajectory(mx.TrajectorySettings(duration_s=0.02), ex.PLANTS["bench"], 3)
    pa2, i3 = (float(v) for v in out.stdout.split())
    assert pa2 == pytest.approx(result.columns["pa2"][-1], rel=1e-9)
    assert i3 == pytest.approx(result.columns["i3"][-1], abs=1e-9)
