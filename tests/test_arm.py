"""Tests of the URDF and lab.model.arm against ROBOT_SPEC.md and the closed form of MODEL.md 1.5."""

from __future__ import annotations

import math
import shutil
from dataclasses import replace
from xml.etree import ElementTree

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lab.errors import ParameterError
from lab.model.arm import DEFAULT_URDF, ArmModel

try:
    from tests import closed_form_arm as cf
except ImportError:  # tests/ on sys.path instead of the repository root
    import closed_form_arm as cf

N_STATES = 25
RTOL = 1e-9

# ---------------------------------------------------------------- ROBOT_SPEC.md, typed in
D1, A2, A3 = 0.30, 0.4572, 0.4572
SPEC_BODIES = {
    # name: (mass, COM xyz in the link frame or None = not checked, (Ixx, Iyy, Izz) or None)
    "base": (12.1, None, None),
    "link1": (4.5, None, (0.030, 0.030, 0.030)),
    "link2": (4.0, (0.20, 0.0, 0.0), (0.007, 0.080, 0.080)),
    "link3": (1.8, (0.22, 0.0, 0.0), (0.002, 0.032, 0.032)),
    "tool": (0.5, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
}
TOTAL_MASS = 22.9
SPEC_LIMITS = {
    "joint1": (-2.28, 2.28),
    "joint2": (-0.70, 2.27),
    "joint3": (-2.59, 2.59),
}
PULLEY_R = {"joint1": 0.0322, "joint2": 0.0322, "joint3": 0.0142}
BORE, P_S0, P_ATM = 0.0762, 790825.0, 101325.0
VELOCITY_LIMIT = 6.0


def _states(n=N_STATES, seed=1):
    rng = np.random.default_rng(seed)
    lo = np.array([-2.28, -0.70, -2.59])
    hi = np.array([2.28, 2.27, 2.59])
    for _ in range(n):
        yield rng.uniform(lo, hi), rng.uniform(-3.0, 3.0, 3)


@pytest.fixture(scope="module")
def arm():
    return ArmModel()


# ---------------------------------------------------------------- the URDF itself
def _xml():
    return ElementTree.parse(DEFAULT_URDF).getroot()


def _floats(text):
    return [float(v) for v in text.split()]


def test_urdf_numbers_equal_robot_spec():
    root = _xml()
    assert root.get("name") == "pneumatic_3r"
    links = {lk.get("name"): lk for lk in root.findall("link")}
    assert set(links) == {"base", "link1", "link2", "link3", "tool", "tip"}
    assert links["tip"].find("inertial") is None  # massless frame

    total = 0.0
    for name, (mass, com, inertia) in SPEC_BODIES.items():
        inertial = links[name].find("inertial")
        m = float(inertial.find("mass").get("value"))
        assert m == mass, name
        total += m
        origin = inertial.find("origin")
        assert _floats(origin.get("rpy", "0 0 0")) == [0.0, 0.0, 0.0], name
        xyz = _floats(origin.get("xyz"))
        if com is not None:
            assert xyz == list(com), name
        inn = inertial.find("inertia")
        for off in ("ixy", "ixz", "iyz"):
            assert float(inn.get(off)) == 0.0, (name, off)
        if inertia is not None:
            assert tuple(float(inn.get(k)) for k in ("ixx", "iyy", "izz")) == inertia, name
    assert math.isclose(total, TOTAL_MASS, rel_tol=1e-12)
    # link 1's COM on the joint-1 axis
    xyz1 = _floats(links["link1"].find("inertial/origin").get("xyz"))
    assert xyz1[0] == 0.0 and xyz1[1] == 0.0

    joints = {j.get("name"): j for j in root.findall("joint")}
    chain = {
        "joint1": ("revolute", "base", "link1", [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        "joint2": ("revolute", "link1", "link2", [0.0, 0.0, D1], [0.0, -1.0, 0.0]),
        "joint3": ("revolute", "link2", "link3", [A2, 0.0, 0.0], [0.0, -1.0, 0.0]),
        "tip_joint": ("fixed", "link3", "tip", [A3, 0.0, 0.0], None),
        "tool_joint": ("fixed", "tip", "tool", [0.0, 0.0, 0.0], None),
    }
    assert set(joints) == set(chain)
    area = math.pi * BORE**2 / 4.0
    for name, (jtype, parent, child, xyz, axis) in chain.items():
        j = joints[name]
        assert j.get("type") == jtype, name
        assert j.find("parent").get("link") == parent, name
        assert j.find("child").get("link") == child, name
        assert _floats(j.find("origin").get("xyz")) == xyz, name
        assert _floats(j.find("origin").get("rpy", "0 0 0")) == [0.0, 0.0, 0.0], name
        if axis is None:
            continue
        assert _floats(j.find("axis").get("xyz")) == axis, name
        lim = j.find("limit")
        assert (float(lim.get("lower")), float(lim.get("upper"))) == SPEC_LIMITS[name], name
        effort = PULLEY_R[name] * area * (P_S0 - P_ATM)
        assert float(lim.get("effort")) == round(effort, 1), name
        assert float(lim.get("velocity")) == VELOCITY_LIMIT, name
    # MODEL.md 1.3 lists the rounded capacities
    assert [float(joints[n].find("limit").get("effort")) for n in SPEC_LIMITS] == [
        101.2,
        101.2,
        44.7,
    ]


def test_urdf_visuals_are_coloured_primitives():
    root = _xml()
    defined = {m.get("name") for m in root.findall("material") if m.find("color") is not None}
    n_visuals = 0
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            n_visuals += 1
            (geom,) = list(vis.find("geometry"))
            assert geom.tag in {"box", "cylinder", "sphere"}, link.get("name")
            mat = vis.find("material")
            assert mat is not None and (mat.get("name") in defined or mat.find("color") is not None)
    assert n_visuals >= 10


def test_yourdfpy_loads_and_matches_tip_formula():
    yourdfpy = pytest.importorskip("yourdfpy")
    urdf = yourdfpy.URDF.load(str(DEFAULT_URDF))
    assert list(urdf.actuated_joint_names) == ["joint1", "joint2", "joint3"]
    for q, _ in _states(10, seed=2):
        urdf.update_cfg(q)
        tip = urdf.get_transform("tip", "base")[:3, 3]
        np.testing.assert_allclose(tip, cf.tip_position(q), rtol=0, atol=1e-12)


def test_pinocchio_model_and_limits(arm):
    assert arm.nq == 3
    assert list(arm.model.names[1:]) == ["joint1", "joint2", "joint3"]
    np.testing.assert_array_equal(arm.q_lower_rad, [-2.28, -0.70, -2.59])
    np.testing.assert_array_equal(arm.q_upper_rad, [2.28, 2.27, 2.59])
    np.testing.assert_array_equal(arm.effort_nm, [101.2, 101.2, 44.7])
    assert arm.tip_mass_kg == 0.5


# ---------------------------------------------------------------- errors
def test_missing_urdf_raises_with_path(tmp_path):
    missing = tmp_path / "nope.urdf"
    with pytest.raises(ParameterError, match="nope.urdf"):
        ArmModel(missing)


def test_urdf_without_tip_or_joint_raises(tmp_path):
    text = DEFAULT_URDF.read_text()
    no_tip = tmp_path / "no_tip.urdf"
    no_tip.write_text(text.replace('name="tip"', 'name="tip0"').replace('link="tip"', 'link="tip0"'))
    with pytest.raises(ParameterError, match="no_tip.urdf"):
        ArmModel(no_tip)
    renamed = tmp_path / "renamed.urdf"
    renamed.write_text(text.replace('name="joint3"', 'name="elbow"'))
    with pytest.raises(ParameterError, match="renamed.urdf"):
        ArmModel(renamed)
    garbage = tmp_path / "garbage.urdf"
    garbage.write_text("<robot")
    with pytest.raises(ParameterError, match="garbage.urdf"):
        ArmModel(garbage)


def test_copy_of_urdf_elsewhere_loads(tmp_path):
    copy = tmp_path / "arm.urdf"
    shutil.copy(DEFAULT_URDF, copy)
    np.testing.assert_allclose(ArmModel(copy).tip_position([0, 0, 0]), [A2 + A3, 0.0, D1], atol=1e-15)


def test_negative_tip_mass_below_tool_raises():
    with pytest.raises(ParameterError, match="tip_mass_extra_kg"):
        ArmModel(tip_mass_extra_kg=-0.6)


# ---------------------------------------------------------------- closed form (MODEL.md 1.5)
def test_tip_position_matches_formula(arm):
    for q, _ in _states():
        np.testing.assert_allclose(arm.tip_position(q), cf.tip_position(q), rtol=0, atol=1e-14)


def test_mass_coriolis_gravity_match_closed_form(arm):
    for q, qd in _states():
        np.testing.assert_allclose(arm.mass_matrix(q), cf.mass_matrix(q), rtol=RTOL, atol=1e-13)
        c_ref = cf.coriolis_matrix(q, qd)
        np.testing.assert_allclose(arm.coriolis_matrix(q, qd), c_ref, rtol=RTOL, atol=1e-12)
        np.testing.assert_allclose(arm.coriolis_matrix(q, qd) @ qd, c_ref @ qd, rtol=RTOL, atol=1e-12)
        np.testing.assert_allclose(arm.gravity(q), cf.gravity(q), rtol=RTOL, atol=1e-12)
        nle = arm.nonlinear_effects(q, qd)
        np.testing.assert_allclose(nle, c_ref @ qd + cf.gravity(q), rtol=RTOL, atol=1e-11)


def test_extra_tip_mass_and_gravity_value():
    extra = ArmModel(tip_mass_extra_kg=1.25, gravity_m_s2=9.80665)
    p = replace(cf.SPEC, mt=0.5 + 1.25, g=9.80665)
    assert extra.tip_mass_kg == 1.75
    for q, qd in _states(8, seed=3):
        np.testing.assert_allclose(extra.mass_matrix(q), cf.mass_matrix(q, p), rtol=RTOL, atol=1e-13)
        np.testing.assert_allclose(
            extra.coriolis_matrix(q, qd),
            cf.coriolis_matrix(q, qd, p),
            rtol=RTOL,
            atol=1e-12,
        )
        np.testing.assert_allclose(extra.gravity(q), cf.gravity(q, p), rtol=RTOL, atol=1e-12)


def test_forward_dynamics_inverts_equation_27(arm):
    rng = np.random.default_rng(4)
    for q, qd in _states(10, seed=4):
        tau = rng.uniform(-40, 40, 3)
        qdd = arm.forward_dynamics(q, qd, tau)
        ref = np.linalg.solve(cf.mass_matrix(q), tau - cf.coriolis_matrix(q, qd) @ qd - cf.gravity(q))
        np.testing.assert_allclose(qdd, ref, rtol=1e-9, atol=1e-10)


def test_inputs_as_lists_and_outputs_are_copies(arm):
    m1 = arm.mass_matrix([0.1, 0.2, 0.3])
    arm.mass_matrix([1.0, -0.5, 2.0])
    np.testing.assert_allclose(m1, cf.mass_matrix([0.1, 0.2, 0.3]), rtol=RTOL)
    g1 = arm.gravity((0, 0, 0))
    arm.gravity((0, 1, 1))
    np.testing.assert_allclose(g1, cf.gravity((0, 0, 0)), rtol=RTOL)
    assert isinstance(arm.kinetic_energy([0, 0, 0], [1, 0, 0]), float)
    assert isinstance(arm.potential_energy([0, 0, 0]), float)


# ---------------------------------------------------------------- Jacobian (MODEL.md 1.1)
def test_jacobian_matches_formula_and_finite_differences(arm):
    h = 1e-6
    for q, _ in _states():
        jac = arm.tip_jacobian(q)
        np.testing.assert_allclose(jac, cf.jacobian(q), rtol=0, atol=1e-13)
        assert math.isclose(np.linalg.det(jac), cf.jacobian_det(q), rel_tol=1e-9, abs_tol=1e-13)
        fd = np.column_stack([(arm.tip_position(q + h * e) - arm.tip_position(q - h * e)) / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(jac, fd, rtol=0, atol=1e-8)


def test_jacobian_dot_qd_matches_finite_differences(arm):
    h = 1e-6
    for q, qd in _states():
        fd = (cf.jacobian(q + h * qd) - cf.jacobian(q - h * qd)) / (2 * h) @ qd
        np.testing.assert_allclose(
            arm.tip_jacobian_dot_qd(q, qd),
            fd,
            rtol=0,
            atol=1e-6 * (1 + np.abs(fd).max()),
        )
        fd_arm = (arm.tip_jacobian(q + h * qd) - arm.tip_jacobian(q - h * qd)) / (2 * h) @ qd
        np.testing.assert_allclose(
            arm.tip_jacobian_dot_qd(q, qd),
            fd_arm,
            rtol=0,
            atol=1e-6 * (1 + np.abs(fd).max()),
        )


# ---------------------------------------------------------------- MODEL.md typical values
def test_model_md_typical_values_without_tool():
    """MODEL.md 1.5 quotes values for the bare arm (m_t = 0): the 0.5 kg tool is not in them."""
    bare = ArmModel(tip_mass_extra_kg=-0.5)
    q = np.radians([0.0, 20.0, -90.0])
    for m, g in (
        (bare.mass_matrix(q), bare.gravity(q)),
        (cf.mass_matrix(q, replace(cf.SPEC, mt=0.0)), None),
    ):
        np.testing.assert_allclose(np.diag(m), [0.71, 0.74, 0.12], atol=0.005)
        if g is not None:
            np.testing.assert_allclose(g, [0.0, 16.3, 1.3], atol=0.05)
    np.testing.assert_allclose(np.diag(bare.mass_matrix([0, 0, 0])), [1.13, 1.10, 0.12], atol=0.005)


def test_typical_values_with_tool(arm):
    """The same points with the 0.5 kg tool (values of this model, kept to catch regressions)."""
    q = np.radians([0.0, 20.0, -90.0])
    np.testing.assert_allclose(np.diag(arm.mass_matrix(q)), [0.8788, 0.9444, 0.2236], atol=1e-4)
    np.testing.assert_allclose(arm.gravity(q), [0.0, 19.164, 2.0957], atol=1e-3)
    np.testing.assert_allclose(np.diag(arm.mass_matrix([0, 0, 0])), [1.5455, 1.5155, 0.2236], atol=1e-4)
    # MODEL.md 1.4: outstretched static elbow torque of the 1.8 kg link plus tool
    assert math.isclose(arm.gravity([0, 0, 0])[2], 9.81 * (1.8 * 0.22 + 0.5 * A3), rel_tol=1e-12)


# ---------------------------------------------------------------- MODEL.md 8.4 check 8
def test_mass_matrix_symmetric_positive_definite(arm):
    for q, _ in _states(50, seed=5):
        m = arm.mass_matrix(q)
        np.testing.assert_array_equal(m, m.T)
        assert np.linalg.eigvalsh(m).min() > 0.0


def test_mdot_minus_2c_is_skew(arm):
    h = 1e-6
    rng = np.random.default_rng(6)
    for q, qd in _states():
        mdot = (arm.mass_matrix(q + h * qd) - arm.mass_matrix(q - h * qd)) / (2 * h)
        n = mdot - 2.0 * arm.coriolis_matrix(q, qd)
        v = rng.normal(size=3)
        scale = np.abs(mdot).max() + 1e-3
        assert abs(v @ n @ v) < 1e-7 * scale * (v @ v)
        np.testing.assert_allclose(n + n.T, 0.0, atol=1e-7 * scale)


def test_gravity_is_gradient_of_potential_energy(arm):
    h = 1e-6
    for q, _ in _states():
        grad = np.array([(arm.potential_energy(q + h * e) - arm.potential_energy(q - h * e)) / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(arm.gravity(q), grad, rtol=0, atol=1e-7)


def test_energies(arm):
    for q, qd in _states(10, seed=7):
        assert math.isclose(arm.kinetic_energy(q, qd), 0.5 * qd @ cf.mass_matrix(q) @ qd, rel_tol=1e-10)
    # potential: zero reference at base z = 0, moving bodies only (turret COM height from the URDF)
    z1 = _floats(_xml().find("link[@name='link1']/inertial/origin").get("xyz"))[2]
    pe0 = 9.81 * (4.5 * z1 + (4.0 + 1.8 + 0.5) * D1)
    assert math.isclose(arm.potential_energy([0, 0, 0]), pe0, rel_tol=1e-12)
    up = [0.0, math.pi / 2, 0.0]
    pe_up = 9.81 * (4.5 * z1 + 4.0 * (D1 + 0.20) + 1.8 * (D1 + A2 + 0.22) + 0.5 * (D1 + A2 + A3))
    assert math.isclose(arm.potential_energy(up), pe_up, rel_tol=1e-12)


def test_free_fall_conserves_energy(arm):
    ((q0, qd0),) = _states(1, seed=8)
    tau = np.zeros(3)

    def rhs(_t, x):
        return np.concatenate([x[3:], arm.forward_dynamics(x[:3], x[3:], tau)])

    sol = solve_ivp(
        rhs,
        (0.0, 1.0),
        np.concatenate([q0, qd0]),
        method="RK45",
        rtol=1e-10,
        atol=1e-12,
    )
    assert sol.success
    energy = np.array([arm.kinetic_energy(x[:3], x[3:]) + arm.potential_energy(x[:3]) for x in sol.y.T])
    ke = np.array([arm.kinetic_energy(x[:3], x[3:]) for x in sol.y.T])
    drift = np.abs(energy - energy[0]).max()
    assert drift / abs(energy[0]) < 1e-6
    assert drift / (ke.max() - ke.min()) < 1e-6
    # the motion is not trivial: energy moved between kinetic and potential
    assert ke.max() - ke.min() > 1.0
