"""The torque hierarchy (MODEL.md §5.3) and E3 through it (§6, §8.4 check 9).

TorqueHierarchy is checked with a recording stand-in for the torque loop (the clip to the
joint efforts, the backward difference for dtau_d of §5.7, a non-finite outer torque). The
five-pose runs are checked from their logged columns: on the ideal plant (the controllers' own
model) both outer loops track to below 0.05 deg RMS per joint; on the bench plant (40 Hz spool,
+-10 mA, seal friction) the paper's "about 1-3 deg" becomes the issue's 0.3..3 deg band.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial

import numpy as np
import pytest

from lab.control.hierarchy import TorqueHierarchy
from lab.control.measurement import Measurement
from lab.control.references import FivePoseTrajectory
from lab.control.torque import NonlinearTorque, ProportionalTorque
from lab.control.tracking import ComputedTorque, SlotineLi
from lab.errors import SimulationDiverged
from lab.model.arm import ArmModel
from lab.params import load_params
from lab.sim import experiments as ex
from lab.sim import motion_experiments as mx
from lab.sim.effects import Effect
from lab.sim.experiments import PLANTS
from lab.sim.motion_experiments import OUTER_LOOPS, HybridSettings, TrajectorySettings, run_hybrid_force, run_trajectory
from lab.sim.plant import Plant

EFFORT = np.array([101.2, 101.2, 44.7])  # URDF effort limits [N m] (ROBOT_SPEC.md)


class Recorder:
    """A torque loop that records what the hierarchy hands it and returns fixed currents."""

    name = "recorder"

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def current_ma(self, m, tau_ref, dtau_ref, qd=None):
        self.calls.append((m.t, list(tau_ref), list(dtau_ref), qd))
        return [1.0, 2.0, 3.0]


def meas(t: float, q=(0.0, 0.3, -1.5)) -> Measurement:
    return Measurement(t, list(q), [4e5] * 3, [4e5] * 3, 790825.0, [0.0] * 3)


def rms_deg(cols, j: int) -> float:
    return float(np.degrees(np.sqrt(np.mean((cols[f"q{j}"] - cols[f"q_ref{j}"]) ** 2))))


# ------------------------------------------------------------------------- TorqueHierarchy


def test_effort_limits_are_the_urdf_ones():
    assert np.allclose(ArmModel().effort_nm, EFFORT)


def test_dtau_is_the_backward_difference():
    rec = Recorder()
    h = TorqueHierarchy(rec, EFFORT)
    taus = [np.array([1.0, -2.0, 3.0]), np.array([1.5, -2.5, 2.0]), np.array([0.5, 0.0, 2.0])]
    times = [0.0, 0.002, 0.006]  # an uneven tick: the difference divides by the actual interval
    for t, tau in zip(times, taus):
        currents, tau_out = h.currents(meas(t), [0.1, 0.2, 0.3], tau)
        assert currents == [1.0, 2.0, 3.0]
        assert tau_out == pytest.approx(tau.tolist())
    (_, _, d0, qd0), (_, _, d1, _), (_, _, d2, _) = rec.calls
    assert d0 == [0.0, 0.0, 0.0]  # first tick: no previous reference
    assert d1 == pytest.approx(((taus[1] - taus[0]) / 0.002).tolist())
    assert d2 == pytest.approx(((taus[2] - taus[1]) / 0.004).tolist())
    assert qd0 == [0.1, 0.2, 0.3]  # the hierarchy's velocity is passed down to the torque loop


def test_tau_d_clipped_to_the_efforts_and_dtau_of_the_clipped_value():
    rec = Recorder()
    h = TorqueHierarchy(rec, EFFORT)
    h.currents(meas(0.0), [0.0] * 3, [0.0, 0.0, 0.0])
    _, tau = h.currents(meas(0.002), [0.0] * 3, [500.0, -500.0, 44.0])
    assert tau == pytest.approx([101.2, -101.2, 44.0])
    assert rec.calls[-1][1] == pytest.approx([101.2, -101.2, 44.0])
    assert rec.calls[-1][2] == pytest.approx([101.2 / 0.002, -101.2 / 0.002, 44.0 / 0.002])


def test_joint_velocity_is_the_encoder_difference():
    h = TorqueHierarchy(Recorder(), EFFORT)
    assert h.joint_velocity(meas(0.0, (0.0, 0.0, 0.0))) == [0.0, 0.0, 0.0]
    qd = h.joint_velocity(meas(0.002, (0.002, -0.004, 0.001)))
    assert qd == pytest.approx([1.0, -2.0, 0.5])


def test_nan_outer_torque_raises():
    h = TorqueHierarchy(Recorder(), EFFORT)
    with pytest.raises(SimulationDiverged, match="non-finite"):
        h.currents(meas(0.1), [0.0] * 3, [0.0, float("nan"), 0.0])


@pytest.mark.parametrize("bad", [float("inf"), float("-inf")])
def test_infinite_outer_torque_raises(bad):
    h = TorqueHierarchy(Recorder(), EFFORT)
    with pytest.raises(SimulationDiverged, match="non-finite"):
        h.currents(meas(0.1), [0.0] * 3, [bad, 0.0, 0.0])


# ------------------------------------------------------------------------- E3 runs


@pytest.fixture(scope="module", params=[(o, p) for o in OUTER_LOOPS for p in ("ideal", "bench")], ids=lambda x: f"{x[0]}-{x[1]}")
def run(request):
    outer, plant = request.param
    result, meta = run_trajectory(TrajectorySettings(outer=outer), PLANTS[plant])
    return outer, plant, result.columns, meta


def test_run_covers_the_trajectory(run):
    _, _, cols, meta = run
    traj = FivePoseTrajectory()
    rate = meta["sample_rate_hz"]
    assert len(cols["t"]) == round(traj.duration_s * rate)
    # the logged reference is the five-pose trajectory itself (every pose is inside the limits)
    for k in range(0, len(cols["t"]), 250):
        q_d, _, _ = traj.sample(cols["t"][k])
        assert [cols[f"q_ref{j}"][k] for j in (1, 2, 3)] == pytest.approx(q_d, abs=1e-12)
    for name, col in cols.items():
        assert np.all(np.isfinite(col)), name


def test_rms_tracking_error(run):
    outer, plant, cols, _ = run
    rms = [rms_deg(cols, j) for j in (1, 2, 3)]
    if plant == "ideal":
        assert max(rms) < 0.05, (outer, rms)  # MODEL.md §8.4 check 9 (prototype: < 0.01 deg)
    else:
        assert all(0.3 <= v <= 3.0 for v in rms), (outer, rms)  # paper: "about 1-3 deg"


def test_logged_tau_ref_within_the_efforts(run):
    _, _, cols, _ = run
    for j in (1, 2, 3):
        assert np.max(np.abs(cols[f"tau_ref{j}"])) <= EFFORT[j - 1] + 1e-9


def test_tau_ref_holds_gravity_during_the_first_dwell(run):
    """At rest on pose (a) the outer loops ask for G(q) (plus the small feedback on the error)."""
    _, plant, cols, _ = run
    if plant != "ideal":
        pytest.skip("friction and the spool lag leave a larger feedback share on the bench")
    arm = ArmModel()
    sel = (cols["t"] > 0.1) & (cols["t"] < 0.45)
    g = arm.gravity(FivePoseTrajectory().start_rad())
    for j in (1, 2, 3):
        assert np.mean(cols[f"tau_ref{j}"][sel]) == pytest.approx(g[j - 1], abs=0.05 * np.abs(g).max() + 0.2)


# ------------------------------------------------------------------------- safe behaviour
#
# The issue: "each controller's behaviour at the joint limits and at supply loss: a clear error
# or a safe hold, never NaN". The supply is cut by a plant effect; the runners build their plants
# through make_plant, which the tests wrap to add it.

LOSS_S = 0.2
P_ATM = 101325.0


class SupplyLostAt(Effect):
    """The regulated supply falls to atmospheric at LOSS_S (a burst hose, a closed main valve)."""

    name = "supply_lost"

    def supply(self, sig, e, de):
        sig.ps = sig.ps if sig.t < LOSS_S else P_ATM


@pytest.fixture
def supply_loss(monkeypatch):
    original = ex.make_plant

    def make(ps, locked, params=None, arm=None, table=None):
        p = original(ps, locked, params, arm, table)
        options = replace(p.options, effects=p.options.effects + (SupplyLostAt(),))
        return Plant(p.params, p.arm, options)

    monkeypatch.setattr(ex, "make_plant", make)
    monkeypatch.setattr(mx, "make_plant", make)


def check_safe_hold(cols, rate_hz: float, duration_s: float, moving: bool) -> None:
    t = cols["t"]
    assert len(t) == round(duration_s * rate_hz)  # the run finished
    for name, col in cols.items():
        assert np.all(np.isfinite(col)), name
    after = t >= LOSS_S
    assert np.all(cols["ps"][after] < P_ATM + 5e3)  # the loss is what the controller measured
    assert np.all(cols["ps"][~after] > 7e5)
    for j in (1, 2, 3):
        assert np.all(cols[f"i{j}"][after] == 0.0), j  # valves closed: the air stays trapped
        p = np.concatenate([cols[f"pa{j}"], cols[f"pb{j}"]])
        assert np.all(p > 0.9 * P_ATM) and np.all(p < 8.2e5)
    if moving:  # the trapped air holds the arm where it was
        k = int(np.searchsorted(t, LOSS_S))
        for j in (1, 2, 3):
            assert np.max(np.abs(cols[f"q{j}"][k:] - cols[f"q{j}"][k])) < 0.01, j


@pytest.mark.parametrize("plant", ["ideal", "bench"])
@pytest.mark.parametrize("controller", ["nonlinear", "proportional"])
def test_supply_loss_torque_loop(supply_loss, plant, controller):
    s = ex.TorqueSineSettings(controller=controller, duration_s=1.0)
    result, _ = ex.run_torque_sine(s, PLANTS[plant])
    check_safe_hold(result.columns, PLANTS[plant].rate_hz, 1.0, moving=False)


@pytest.mark.parametrize("plant", ["ideal", "bench"])
@pytest.mark.parametrize("outer", OUTER_LOOPS)
@pytest.mark.parametrize("controller", ["nonlinear", "proportional"])
def test_supply_loss_trajectory(supply_loss, plant, outer, controller):
    s = TrajectorySettings(outer=outer, controller=controller, duration_s=1.5)  # the first move starts at 0.5 s
    result, _ = run_trajectory(s, PLANTS[plant])
    check_safe_hold(result.columns, PLANTS[plant].rate_hz, 1.5, moving=True)


@pytest.mark.parametrize("plant", ["ideal", "bench"])
@pytest.mark.parametrize("controller", ["nonlinear", "proportional"])
def test_supply_loss_hybrid(supply_loss, plant, controller):
    s = HybridSettings(force_n=50.0, controller=controller, duration_s=1.5)
    result, _ = run_hybrid_force(s, PLANTS[plant])
    check_safe_hold(result.columns, PLANTS[plant].rate_hz, 1.5, moving=True)


def test_trajectory_reference_beyond_the_limits_is_clipped(monkeypatch):
    """Poses (b) and (c) lie beyond every joint's limits: the logged reference stays inside them."""
    poses = ((0.0, 20.0, -90.0), (160.0, 140.0, -170.0), (-160.0, -60.0, 170.0), (0.0, 20.0, -90.0), (0.0, 20.0, -90.0))
    monkeypatch.setattr(mx, "FivePoseTrajectory", partial(FivePoseTrajectory, poses_deg=poses))
    arm = ArmModel()
    lo, hi = arm.q_lower_rad, arm.q_upper_rad
    b, c = np.radians(poses[1]), np.radians(poses[2])
    assert np.all(np.maximum(b, c) > hi) and np.all(np.minimum(b, c) < lo)  # each joint beyond both limits
    for outer in OUTER_LOOPS:
        try:
            result, _ = run_trajectory(TrajectorySettings(outer=outer, duration_s=5.5), PLANTS["bench"])
        except SimulationDiverged as exc:  # a clear error is acceptable, NaN is not
            assert "diverged at t =" in str(exc)
            continue
        c = result.columns
        for j in (1, 2, 3):
            ref = c[f"q_ref{j}"]
            assert np.all((ref >= lo[j - 1]) & (ref <= hi[j - 1])), j
            assert ref.max() == hi[j - 1] and ref.min() == lo[j - 1], j  # it did saturate on both sides
        for name, col in c.items():
            assert np.all(np.isfinite(col)), name


def ends_of_strokes():
    cyl = load_params().cylinders
    return [(c.q_a_end_rad, c.q_b_end_rad) for c in cyl]


@pytest.mark.parametrize("controller", ["nonlinear", "proportional"])
@pytest.mark.parametrize("joint", [1, 2, 3])
@pytest.mark.parametrize("stroke", [0.0, 1.0])
def test_torque_loop_at_an_end_stop(controller, joint, stroke):
    """E2 with the driven piston on its end stop (a chamber at its dead volume, largest 1/V gain)."""
    s = ex.TorqueSineSettings(joint=joint, stroke_fraction=stroke, controller=controller, duration_s=1.0)
    try:
        result, _ = ex.run_torque_sine(s, PLANTS["bench"])
    except SimulationDiverged as exc:
        assert "diverged at t =" in str(exc)
        return
    for name, col in result.columns.items():
        assert np.all(np.isfinite(col)), name
    for j in (1, 2, 3):
        assert np.all(result.columns[f"pa{j}"] > 0.0) and np.all(result.columns[f"pb{j}"] > 0.0)


def hold_at(q0, outer_name: str, controller: str, tau_override=None, duration_s: float = 1.0):
    """A hand-built hierarchy on the bench plant started at q0, holding the clipped q0."""
    ps = PLANTS["bench"]
    plant = ex.make_plant(ps, ())
    arm, params = plant.arm, plant.params
    x0 = plant.initial_state(q0, *ex.balanced_pressures(plant, q0, arm.gravity(q0)))
    outer = ComputedTorque(arm) if outer_name == "computed_torque" else SlotineLi(arm)
    loop = NonlinearTorque(params) if controller == "nonlinear" else ProportionalTorque(params)
    level1 = TorqueHierarchy(loop, arm.effort_nm)
    q_d = np.clip(q0, arm.q_lower_rad, arm.q_upper_rad)
    zero = np.zeros(3)

    def policy(m):
        qd = level1.joint_velocity(m)
        tau = outer.torque_ref(m.q, qd, q_d, zero, zero) if tau_override is None else tau_override
        currents, tau_l = level1.currents(m, qd, tau)
        return currents, tau_l

    names = ("tau_ref1", "tau_ref2", "tau_ref3")
    return ex.make_simulator(plant, ps, seed=0).run(x0, duration_s, policy, names), plant


@pytest.mark.parametrize("outer", OUTER_LOOPS)
@pytest.mark.parametrize("controller", ["nonlinear", "proportional"])
def test_hierarchy_started_on_the_end_stops(outer, controller):
    """Every piston starts on an end stop, beyond the joint limits; the loop pulls it back in."""
    (a1, b1), (a2, _), (a3, _) = ends_of_strokes()
    q0 = [b1, a2, a3]
    try:
        result, _ = hold_at(q0, outer, controller)
    except SimulationDiverged as exc:
        assert "diverged at t =" in str(exc)
        return
    c = result.columns
    for name, col in c.items():
        assert np.all(np.isfinite(col)), name
    assert np.all(np.isfinite(result.states))
    for j in (1, 2, 3):
        assert np.all(c[f"pa{j}"] > 0.0) and np.all(c[f"pb{j}"] > 0.0)
    # and the loop pulls every joint off its stop, towards the reference at the limit
    arm = ArmModel()
    q_d = np.clip(q0, arm.q_lower_rad, arm.q_upper_rad)
    start, end = np.abs(np.asarray(q0) - q_d), np.abs(result.states[-1, :3] - q_d)
    assert np.all(end < start), (start, end)


@pytest.mark.parametrize("controller", ["nonlinear", "proportional"])
def test_full_effort_into_an_end_stop(controller):
    """tau_d = -effort on joint 2 presses its piston into the A-end stop: a hold or a clear error."""
    (_, _), (a2, _), _ = ends_of_strokes()
    q0 = [0.0, a2 + 0.05, -1.5]
    arm = ArmModel()
    tau = arm.gravity(q0)
    tau[1] = -arm.effort_nm[1]
    try:
        result, _ = hold_at(q0, "slotine_li", controller, tau_override=tau, duration_s=1.0)
    except SimulationDiverged as exc:
        msg = str(exc)
        assert "diverged at t =" in msg and "state:" in msg
        return
    for name, col in result.columns.items():
        assert np.all(np.isfinite(col)), name
    assert np.all(np.isfinite(result.states))
