"""Reference motions of the paper's experiments (MODEL.md §6): E2's torque sine, the five-pose
joint trajectory (E3) and the tip circle pressed on the table (E4). Each ``sample(t)`` returns
position, velocity and acceleration (SI), continuous in acceleration.

Each reference is a frozen dataclass whose ``pack()`` gives the compiled core its numbers; the
compiled functions below are the one implementation (the classes' methods call them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lab.jit import kernel

#: E3's poses (a)-(e) [deg] (Figs. 5-8 of the paper, MODEL.md §6), then back to (a).
FIVE_POSES_DEG = ((0.0, 20.0, -90.0), (60.0, 50.0, -120.0), (-45.0, 10.0, -40.0), (30.0, 80.0, -60.0), (-30.0, 40.0, -110.0))


@kernel
def quintic(u):
    """s(u) = 10u^3 - 15u^4 + 6u^5 on [0, 1] and its first two derivatives (rest to rest)."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    u2 = u * u
    return u2 * u * (10.0 + u * (-15.0 + 6.0 * u)), 30.0 * u2 * (1.0 - u) ** 2, 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)


@kernel
def clip_reference(lower, upper, q, qd, qdd):
    """In place: a joint reference held inside [lower, upper]; a clipped joint stands still there."""
    for j in range(q.shape[0]):
        if q[j] < lower[j] or q[j] > upper[j]:
            q[j] = lower[j] if q[j] < lower[j] else upper[j]
            qd[j], qdd[j] = 0.0, 0.0


def clip_to_limits(q_d, qd_d, qdd_d, lower, upper) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A joint reference held inside [lower, upper]: where a joint is clipped, it stands still
    there (zero velocity and acceleration), so no outer loop pushes on past the limit."""
    q, qd, qdd = (np.array(v, dtype=float) for v in (q_d, qd_d, qdd_d))
    clip_reference(np.asarray(lower, dtype=float), np.asarray(upper, dtype=float), q, qd, qdd)
    return q, qd, qdd


# --- E2: a sine torque on one joint ------------------------------------------------------------
SINE_SIZE = 4  #: joint (0-based), offset [N m], amplitude [N m], frequency [Hz]


@kernel
def torque_sine(p, t, tau, dtau):
    """tau_d = offset + A sin(2 pi f t) on joint ``p[0]``, zero on the others, and its rate."""
    w = 2.0 * math.pi * p[3]
    for j in range(3):
        tau[j], dtau[j] = 0.0, 0.0
    jt = int(p[0])
    tau[jt] = p[1] + p[2] * math.sin(w * t)
    dtau[jt] = p[2] * w * math.cos(w * t)


@dataclass(frozen=True)
class TorqueSine:
    """E2's reference: tau_d = offset + A sin(2 pi f t) on ``joint`` (1..3)."""

    joint: int = 1
    amplitude_nm: float = 10.0
    frequency_hz: float = 1.0
    offset_nm: float = 0.0

    def pack(self) -> np.ndarray:
        return np.array([self.joint - 1, self.offset_nm, self.amplitude_nm, self.frequency_hz], dtype=float)

    def sample(self, t: float) -> tuple[list[float], list[float]]:
        """(tau_d [N m], dtau_d/dt [N m/s]) at ``t`` [s]."""
        tau, dtau = np.zeros(3), np.zeros(3)
        torque_sine(self.pack(), float(t), tau, dtau)
        return tau.tolist(), dtau.tolist()


# --- E3: the five poses ------------------------------------------------------------------------
TOUR_HEAD = 4  #: segment [s], dwell [s], repeat (1: the tour loops), hold (1: stay at the first pose); then the poses [deg]


@kernel
def five_pose(p, t, q, qd, qdd):
    """(q_d, qd_d, qdd_d) of the tour ``p`` (see :class:`FivePoseTrajectory`) at ``t`` [s], into the arrays."""
    n = (p.shape[0] - TOUR_HEAD) // 3
    seg, dwell = p[0], p[1]
    period = seg + dwell
    if p[3] != 0.0:
        t = 0.0
    elif p[2] != 0.0:
        t = t % (n * period)
    k = min(int(t // period), n - 1) if t > 0 else 0
    k2 = (k + 1) % n
    s, ds, dds = quintic((t - k * period - dwell) / seg)
    for j in range(3):
        ja, jb = p[TOUR_HEAD + 3 * k + j], p[TOUR_HEAD + 3 * k2 + j]
        d = math.radians(jb - ja)
        q[j] = math.radians(ja) + d * s
        qd[j] = d * ds / seg
        qdd[j] = d * dds / (seg * seg)


@dataclass(frozen=True)
class FivePoseTrajectory:
    """A dwell at each pose, then a quintic segment to the next, through (a)..(e) and back to (a).

    ``repeat``: the tour starts again after its last segment (the dashboard); ``hold``: the
    reference stays at the first pose (the dashboard's free hold).
    """

    poses_deg: tuple[tuple[float, float, float], ...] = FIVE_POSES_DEG
    segment_s: float = 2.0  #: duration of each quintic move [s]
    dwell_s: float = 0.5  #: rest at each pose before moving on [s]
    repeat: bool = False
    hold: bool = False

    @property
    def duration_s(self) -> float:
        return len(self.poses_deg) * (self.segment_s + self.dwell_s)

    def start_rad(self) -> list[float]:
        return [math.radians(v) for v in self.poses_deg[0]]

    def pack(self) -> np.ndarray:
        head = [self.segment_s, self.dwell_s, float(self.repeat), float(self.hold)]
        return np.array(head + [v for pose in self.poses_deg for v in pose], dtype=float)

    def sample(self, t: float) -> tuple[list[float], list[float], list[float]]:
        """(q_d [rad], qd_d [rad/s], qdd_d [rad/s^2]) at time ``t`` [s]."""
        q, qd, qdd = np.zeros(3), np.zeros(3), np.zeros(3)
        five_pose(self.pack(), float(t), q, qd, qdd)
        return q.tolist(), qd.tolist(), qdd.tolist()


# --- E4: the circle on the table ---------------------------------------------------------------
CIRCLE_SIZE = 8  #: centre x, y [m], radius [m], period [s], plane z [m], force [N], force ramp [s], speed ramp [s]


@kernel
def circle_phase(p, t):
    """(phi, dphi/dt, d2phi/dt2) of the tip on the circle ``p`` [rad, rad/s, rad/s^2]."""
    w = 2.0 * math.pi / p[3]
    tau = t - p[6]
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    tr = p[7]
    if tau < tr:  # speed (1 - cos)/2 ramp: C^1 in speed
        c = math.pi / tr
        return (
            w * (0.5 * tau - math.sin(c * tau) / (2.0 * c)),
            w * 0.5 * (1.0 - math.cos(c * tau)),
            w * 0.5 * c * math.sin(c * tau),
        )
    return w * (0.5 * tr + tau - tr), w, 0.0


@kernel
def table_circle(p, t, x, xd, xdd):
    """The tip reference of the circle ``p`` at ``t`` into x, xd, xdd (base frame); returns the
    commanded normal force [N], ramped in by a quintic over the force ramp."""
    phi, dphi, ddphi = circle_phase(p, t)
    r = p[2]
    c, s = math.cos(phi), math.sin(phi)
    x[0], x[1], x[2] = p[0] + r * c, p[1] + r * s, p[4]
    xd[0], xd[1], xd[2] = -r * s * dphi, r * c * dphi, 0.0
    xdd[0], xdd[1], xdd[2] = -r * (c * dphi * dphi + s * ddphi), r * (-s * dphi * dphi + c * ddphi), 0.0
    return p[5] * quintic(t / p[6])[0]


@dataclass(frozen=True)
class TableCircle:
    """E4: the tip on the table (z = plane), a circle in the plane, the normal force ramped in.

    The force ramps from 0 to ``force_n`` over ``force_ramp_s`` while the tip rests at the
    circle's start (angle 0); then the angular speed rises smoothly over ``speed_ramp_s`` to
    one lap per ``period_s`` and the tip runs ``laps`` laps.
    """

    center_m: tuple[float, float] = (0.42, 0.0)
    radius_m: float = 0.10
    period_s: float = 4.0
    laps: float = 3.0
    plane_z_m: float = 0.0
    force_n: float = 50.0  #: normal force pushed into the table [N]
    force_ramp_s: float = 1.0
    speed_ramp_s: float = 1.0

    @property
    def duration_s(self) -> float:
        return self.force_ramp_s + 0.5 * self.speed_ramp_s + self.laps * self.period_s

    def start_m(self) -> list[float]:
        return [self.center_m[0] + self.radius_m, self.center_m[1], self.plane_z_m]

    def pack(self) -> np.ndarray:
        c = self.center_m
        return np.array(
            [c[0], c[1], self.radius_m, self.period_s, self.plane_z_m, self.force_n, self.force_ramp_s, self.speed_ramp_s]
        )

    def phase(self, t: float) -> tuple[float, float, float]:
        """(phi, dphi/dt, d2phi/dt2) of the tip on the circle [rad, rad/s, rad/s^2]."""
        return circle_phase(self.pack(), float(t))

    def force_ramp(self, t: float) -> float:
        """The fraction of the normal force commanded at ``t`` [s]: a quintic from 0 to 1."""
        return quintic(t / self.force_ramp_s)[0]

    def normal_force_n(self, t: float) -> float:
        """Commanded normal force [N], ramped in smoothly (quintic)."""
        x = np.zeros(3)
        return table_circle(self.pack(), float(t), x, x.copy(), x.copy())

    def sample(self, t: float) -> tuple[list[float], list[float], list[float]]:
        """(x_d [m], xd_d [m/s], xdd_d [m/s^2]) of the tip in the base frame at ``t`` [s]."""
        x, v, a = np.zeros(3), np.zeros(3), np.zeros(3)
        table_circle(self.pack(), float(t), x, v, a)
        return x.tolist(), v.tolist(), a.tolist()
