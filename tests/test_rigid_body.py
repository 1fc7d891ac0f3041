"""The compiled core's rigid body against Pinocchio, the oracle (issue 10 item 1).

M(q), C(q, qd) qd + G(q), the tip position and its Jacobian of :mod:`lab.model.rigid_body`
must equal Pinocchio's at random states, for the shipped URDF and for one whose masses,
centres of mass and inertias are perturbed (so nothing of the shipped arm is built in).
And with ``NUMBA_DISABLE_JIT=1`` the same code runs as Python: a short simulate works.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lab.model.arm import DEFAULT_URDF, ArmModel
from lab.model.rigid_body import (
    coriolis_times,
    dynamics_terms,
    gravity_torques,
    rigid_body_coefficients,
    tip_bias_acceleration,
    tip_kinematics,
)

REPO = Path(__file__).resolve().parents[1]


def perturbed_urdf(tmp_path: Path, seed: int = 3) -> Path:
    """The shipped URDF with every mass and diagonal inertia scaled by 0.6..1.6, every centre of mass moved by up to 5 cm."""
    rng = np.random.default_rng(seed)
    text = DEFAULT_URDF.read_text()

    def scale(m: re.Match) -> str:
        return f'{m.group(1)}="{float(m.group(2)) * rng.uniform(0.6, 1.6):.6g}"'

    inertial = re.compile(r"<inertial>.*?</inertial>", re.S)

    def shift(m: re.Match) -> str:
        xyz = [float(v) + rng.uniform(-0.05, 0.05) for v in m.group(1).split()]
        return 'xyz="' + " ".join(f"{v:.6g}" for v in xyz) + '"'

    def perturb(block: re.Match) -> str:
        b = re.sub(r'(value|ixx|iyy|izz)="([-0-9.e]+)"', scale, block.group(0))
        return re.sub(r'xyz="([^"]*)"', shift, b)

    out = tmp_path / "perturbed.urdf"
    out.write_text(inertial.sub(perturb, text))
    return out


@pytest.fixture(scope="module", params=["shipped", "perturbed"])
def arm(request, tmp_path_factory):
    if request.param == "shipped":
        return ArmModel()
    return ArmModel(perturbed_urdf(tmp_path_factory.mktemp("urdf")), tip_mass_extra_kg=0.7)


def test_the_perturbed_arm_differs(tmp_path):
    a, b = ArmModel(), ArmModel(perturbed_urdf(tmp_path))
    q = [0.3, 0.5, -1.0]
    assert np.max(np.abs(a.mass_matrix(q) - b.mass_matrix(q))) > 0.02


def test_kernel_equals_pinocchio_at_random_states(arm):
    rng = np.random.default_rng(11)
    rb = rigid_body_coefficients(arm.model, arm._tip_id)
    np.testing.assert_array_equal(rb, arm.coefficients)
    for _ in range(200):
        q, qd = rng.uniform(-3.0, 3.0, 3), rng.uniform(-5.0, 5.0, 3)
        mass, bias = np.zeros((3, 3)), np.zeros(3)
        dynamics_terms(rb, q, qd, mass, bias)
        pos, jac = np.zeros(3), np.zeros((3, 3))
        tip_kinematics(rb, q, pos, jac)
        np.testing.assert_allclose(mass, arm.mass_matrix(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(bias, arm.nonlinear_effects(q, qd), rtol=0, atol=1e-11)
        np.testing.assert_allclose(bias - arm.gravity(q), arm.coriolis_matrix(q, qd) @ qd, rtol=0, atol=1e-11)
        np.testing.assert_allclose(pos, arm.tip_position(q), rtol=0, atol=1e-14)
        np.testing.assert_allclose(jac, arm.tip_jacobian(q), rtol=0, atol=1e-14)
        v, cv, g, bias_acc = rng.uniform(-5.0, 5.0, 3), np.zeros(3), np.zeros(3), np.zeros(3)
        coriolis_times(rb, q, qd, v, cv)
        np.testing.assert_allclose(cv, arm.coriolis_matrix(q, qd) @ v, rtol=0, atol=1e-11)
        gravity_torques(rb, q, g)
        np.testing.assert_allclose(g, arm.gravity(q), rtol=0, atol=1e-12)
        tip_bias_acceleration(rb, q, qd, bias_acc)
        np.testing.assert_allclose(bias_acc, arm.tip_jacobian_dot_qd(q, qd), rtol=0, atol=1e-12)


def test_plant_acceleration_is_pinocchios_forward_dynamics(arm):
    """The plant's q'' (kernel: M and C qd + G, Gaussian elimination) equals Pinocchio's ABA."""
    from lab.params import load_params
    from lab.sim.plant import Plant, PlantOptions

    plant = Plant(load_params(), arm, PlantOptions(end_stop_n_m=0.0, end_stop_n_s_m=0.0))
    rng = np.random.default_rng(5)
    for _ in range(50):
        q, qd = rng.uniform(-1.0, 1.0, 3), rng.uniform(-2.0, 2.0, 3)
        pa, pb = rng.uniform(2e5, 7e5, 3), rng.uniform(2e5, 7e5, 3)
        dx = plant.derivative(0.0, [*q, *qd, *pa, *pb], [0.0, 0.0, 0.0])
        tau = [c.pulley_radius_m * c.area_m2 * (a - b) for c, a, b in zip(plant.params.cylinders, pa, pb)]
        np.testing.assert_allclose(dx[3:6], arm.forward_dynamics(q, qd, tau), rtol=1e-10, atol=1e-9)


def test_everything_runs_with_the_compiler_off(tmp_path):
    """NUMBA_DISABLE_JIT=1: the same functions run as Python (for debugging), results unchanged."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    runs = {}
    for jit in ("0", "1"):
        out = tmp_path / f"run{jit}.csv"
        env["NUMBA_DISABLE_JIT"] = jit
        args = ["simulate", "trajectory", "--duration", "0.1", "--effect", "leakage", "--out", str(out)]
        cmd = [sys.executable, "-m", "lab", *args]
        proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        runs[jit] = np.loadtxt(out, delimiter=",", skiprows=1)
    np.testing.assert_allclose(runs["1"], runs["0"], rtol=1e-9, atol=1e-6)
