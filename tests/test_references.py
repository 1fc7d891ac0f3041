"""Reference motions of E3 and E4 (MODEL.md §6): the quintic, the five-pose trajectory, the table circle.

Expectations come from the spec: the rest-to-rest quintic's end conditions and its peak slope
15/8, the poses and timing of E3 (2 s moves, 0.5 s dwells, 12.5 s, peak speed about 1.7 rad/s),
and E4's circle (centre (0.42, 0) m, radius 0.1 m, 4 s a lap, F_n ramped over 1 s). Velocities
and accelerations are checked against central differences of the positions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lab.control.references import FIVE_POSES_DEG, FivePoseTrajectory, TableCircle, quintic

H = 1e-5  # central-difference step [s]


def central(f, t: float, h: float = H) -> np.ndarray:
    return (np.asarray(f(t + h)) - np.asarray(f(t - h))) / (2.0 * h)


# ----------------------------------------------------------------------------- quintic


def test_quintic_end_conditions():
    assert quintic(0.0) == (0.0, 0.0, 0.0)
    s, ds, dds = quintic(1.0)
    assert s == pytest.approx(1.0, abs=1e-15) and ds == 0.0 and dds == 0.0
    # the polynomial itself (not only the clamps) meets the end conditions
    for u in (1e-9, 1.0 - 1e-9):
        s, ds, dds = quintic(u)
        assert abs(ds) < 1e-6 and abs(dds) < 1e-6
    assert quintic(1e-9)[0] == pytest.approx(0.0, abs=1e-12)
    assert quintic(1.0 - 1e-9)[0] == pytest.approx(1.0, abs=1e-12)
    # outside [0, 1] it holds the end values
    assert quintic(-0.5) == (0.0, 0.0, 0.0) and quintic(1.5) == (1.0, 0.0, 0.0)


def test_quintic_symmetry_and_peak_slope():
    assert quintic(0.5)[0] == pytest.approx(0.5, abs=1e-15)
    assert quintic(0.5)[1] == pytest.approx(15.0 / 8.0, rel=1e-14)  # 30 u^2 (1-u)^2 at u = 1/2
    assert quintic(0.5)[2] == pytest.approx(0.0, abs=1e-14)
    for u in np.linspace(0.01, 0.99, 25):
        s, ds, dds = quintic(u)
        s2, ds2, dds2 = quintic(1.0 - u)
        assert s + s2 == pytest.approx(1.0, abs=1e-13)
        assert ds == pytest.approx(ds2, abs=1e-12)
        assert dds == pytest.approx(-dds2, abs=1e-10)


@pytest.mark.parametrize("u", np.linspace(0.02, 0.98, 13))
def test_quintic_derivatives_match_finite_differences(u):
    h = 1e-6
    s_p, ds_p, _ = quintic(u + h)
    s_m, ds_m, _ = quintic(u - h)
    _, ds, dds = quintic(u)
    assert ds == pytest.approx((s_p - s_m) / (2 * h), abs=1e-7)
    assert dds == pytest.approx((ds_p - ds_m) / (2 * h), abs=1e-6)


# ----------------------------------------------------------------------------- five poses


@pytest.fixture(scope="module")
def traj() -> FivePoseTrajectory:
    return FivePoseTrajectory()


def test_five_pose_timing_and_poses(traj):
    assert traj.duration_s == pytest.approx(12.5)  # 5 x (2 s move + 0.5 s dwell)
    assert traj.poses_deg == FIVE_POSES_DEG
    assert FIVE_POSES_DEG[0] == (0.0, 20.0, -90.0)  # pose (a) of MODEL.md §6
    assert np.allclose(traj.start_rad(), np.radians(FIVE_POSES_DEG[0]))


def test_five_pose_passes_through_each_pose(traj):
    period = traj.segment_s + traj.dwell_s
    for k, pose in enumerate(FIVE_POSES_DEG):
        want = np.radians(pose)
        # the whole dwell rests on the pose, and the move starts from it at the end of the dwell
        for t in (k * period, k * period + 0.25 * traj.dwell_s, k * period + traj.dwell_s):
            q, qd, qdd = traj.sample(t)
            assert np.allclose(q, want, atol=1e-12), (k, t)
            assert np.allclose(qd, 0.0, atol=1e-12) and np.allclose(qdd, 0.0, atol=1e-12)
        # the end of the move reaches the next pose
        nxt = np.radians(FIVE_POSES_DEG[(k + 1) % len(FIVE_POSES_DEG)])
        q, qd, _ = traj.sample((k + 1) * period - 1e-9)
        assert np.allclose(q, nxt, atol=1e-8) and np.allclose(qd, 0.0, atol=1e-6)


def test_five_pose_ends_back_at_pose_a(traj):
    q, qd, qdd = traj.sample(traj.duration_s)
    assert np.allclose(q, np.radians(FIVE_POSES_DEG[0]), atol=1e-12)
    assert np.allclose(qd, 0.0) and np.allclose(qdd, 0.0)
    q, _, _ = traj.sample(traj.duration_s + 3.0)  # after the end it holds pose (a)
    assert np.allclose(q, np.radians(FIVE_POSES_DEG[0]), atol=1e-12)


def test_five_pose_derivatives_match_finite_differences(traj):
    pos = lambda t: traj.sample(t)[0]  # noqa: E731
    vel = lambda t: traj.sample(t)[1]  # noqa: E731
    # avoid the exact segment boundaries, where one side of the difference is in the dwell
    for t in np.linspace(0.013, traj.duration_s - 0.013, 211):
        _, qd, qdd = traj.sample(t)
        assert np.allclose(qd, central(pos, t), atol=1e-6), t
        assert np.allclose(qdd, central(vel, t), atol=1e-4), t


def test_five_pose_velocity_and_acceleration_are_continuous(traj):
    period = traj.segment_s + traj.dwell_s
    edges = [k * period + d for k in range(len(FIVE_POSES_DEG)) for d in (0.0, traj.dwell_s)] + [traj.duration_s]
    for t in edges:
        for i in range(3):  # q, qd, qdd
            before = np.asarray(traj.sample(t - 1e-7)[i])
            after = np.asarray(traj.sample(t + 1e-7)[i])
            assert np.allclose(before, after, atol=1e-5), (t, i)
    # and no jump anywhere on a fine grid: the step between samples is bounded by the next derivative
    ts = np.arange(0.0, traj.duration_s, 1e-3)
    qdd = np.array([traj.sample(t)[2] for t in ts])
    jerk_bound = 60.0 * math.radians(105.0) / traj.segment_s**3  # |s'''| <= 60 at the ends, largest move 105 deg
    assert np.max(np.abs(np.diff(qdd, axis=0))) <= jerk_bound * 1e-3 * 1.01


def test_five_pose_peak_speed(traj):
    ts = np.arange(0.0, traj.duration_s, 1e-3)
    qd = np.array([traj.sample(t)[1] for t in ts])
    poses = np.radians(np.array(FIVE_POSES_DEG + FIVE_POSES_DEG[:1]))
    largest_move = np.max(np.abs(np.diff(poses, axis=0)))
    expected = largest_move * (15.0 / 8.0) / traj.segment_s  # quintic peak slope 15/8
    peak = float(np.max(np.abs(qd)))
    assert peak == pytest.approx(expected, rel=1e-4)
    assert 1.6 <= peak <= 1.8  # MODEL.md §6 E3: "peak joint speed about 1.7 rad/s"


# ----------------------------------------------------------------------------- table circle


@pytest.fixture(scope="module")
def circle() -> TableCircle:
    return TableCircle(force_n=220.0)


def test_circle_geometry_defaults(circle):
    assert circle.center_m == (0.42, 0.0) and circle.radius_m == pytest.approx(0.10)
    assert circle.plane_z_m == 0.0 and circle.period_s == 4.0
    assert circle.start_m() == pytest.approx([0.52, 0.0, 0.0])
    # 1 s force ramp, then a speed ramp (half its length lost to the ramp), then 3 laps
    assert circle.duration_s == pytest.approx(circle.force_ramp_s + 0.5 * circle.speed_ramp_s + 3 * circle.period_s)


def test_circle_positions_on_the_circle_and_plane(circle):
    for t in np.linspace(0.0, circle.duration_s, 301):
        x, v, a = circle.sample(t)
        assert math.hypot(x[0] - 0.42, x[1] - 0.0) == pytest.approx(0.10, abs=1e-12)
        assert x[2] == 0.0 and v[2] == 0.0 and a[2] == 0.0


def test_circle_rests_at_the_start_during_the_force_ramp(circle):
    for t in np.linspace(0.0, circle.force_ramp_s, 11):
        x, v, a = circle.sample(t)
        assert x == pytest.approx(circle.start_m(), abs=1e-15)
        assert np.allclose(v, 0.0) and np.allclose(a, 0.0)


def test_circle_speed_after_the_ramps(circle):
    speed = 2.0 * math.pi * 0.10 / 4.0  # 2 pi r per 4 s lap
    t_after = circle.force_ramp_s + circle.speed_ramp_s
    for t in np.linspace(t_after + 1e-6, circle.duration_s, 50):
        _, v, a = circle.sample(t)
        assert math.hypot(v[0], v[1]) == pytest.approx(speed, rel=1e-12)
        # uniform circular motion: centripetal v^2 / r
        assert math.hypot(a[0], a[1]) == pytest.approx(speed**2 / 0.10, rel=1e-10)
    # the speed rises monotonically through the ramp, from 0 to the lap speed
    ts = np.linspace(circle.force_ramp_s, t_after, 50)
    sp = [math.hypot(*circle.sample(t)[1][:2]) for t in ts]
    assert sp[0] == pytest.approx(0.0, abs=1e-15) and sp[-1] == pytest.approx(speed, rel=1e-9)
    assert np.all(np.diff(sp) >= -1e-15)


def test_circle_runs_the_requested_laps():
    for laps in (0.5, 1.0, 3.0):
        c = TableCircle(laps=laps)
        phi, dphi, _ = c.phase(c.duration_s)
        assert phi == pytest.approx(2.0 * math.pi * laps, rel=1e-12)
        assert dphi == pytest.approx(2.0 * math.pi / c.period_s)


def test_circle_derivatives_match_finite_differences(circle):
    pos = lambda t: circle.sample(t)[0]  # noqa: E731
    vel = lambda t: circle.sample(t)[1]  # noqa: E731
    for t in np.linspace(0.05, circle.duration_s - 0.05, 157):
        _, v, a = circle.sample(t)
        assert np.allclose(v, central(pos, t), atol=1e-8), t
        assert np.allclose(a, central(vel, t), atol=1e-6), t


def test_circle_acceleration_continuous_at_the_ramp_edges(circle):
    for t in (circle.force_ramp_s, circle.force_ramp_s + circle.speed_ramp_s):
        for i in (1, 2):
            before = np.asarray(circle.sample(t - 1e-8)[i])
            after = np.asarray(circle.sample(t + 1e-8)[i])
            assert np.allclose(before, after, atol=1e-6), (t, i)


def test_circle_normal_force_ramp(circle):
    fn = circle.force_n
    assert circle.normal_force_n(0.0) == 0.0
    assert circle.normal_force_n(circle.force_ramp_s) == pytest.approx(fn)
    assert circle.normal_force_n(0.5 * circle.force_ramp_s) == pytest.approx(0.5 * fn)
    for t in np.linspace(circle.force_ramp_s, circle.duration_s, 20):
        assert circle.normal_force_n(t) == pytest.approx(fn, rel=1e-15)
    ts = np.linspace(0.0, circle.force_ramp_s, 201)
    f = np.array([circle.normal_force_n(t) for t in ts])
    assert np.all(np.diff(f) >= 0.0) and np.all((f >= 0.0) & (f <= fn))
    # smooth: zero slope at both ends of the ramp (a quintic), peak slope 15/8 F_n per ramp time
    slope = np.gradient(f, ts)
    assert abs(slope[0]) < 1e-2 * fn and abs(slope[-1]) < 1e-2 * fn
    assert np.max(slope) == pytest.approx(15.0 / 8.0 * fn / circle.force_ramp_s, rel=1e-3)
