"""Reference motions of the paper's experiments (MODEL.md §6): the five-pose joint trajectory
(E3) and the tip circle pressed on the table (E4). Each ``sample(t)`` returns position,
velocity and acceleration (SI), continuous in acceleration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: E3's poses (a)-(e) [deg] (Figs. 5-8 of the paper, MODEL.md §6), then back to (a).
FIVE_POSES_DEG = ((0.0, 20.0, -90.0), (60.0, 50.0, -120.0), (-45.0, 10.0, -40.0), (30.0, 80.0, -60.0), (-30.0, 40.0, -110.0))


def quintic(u: float) -> tuple[float, float, float]:
    """s(u) = 10u^3 - 15u^4 + 6u^5 on [0, 1] and its first two derivatives (rest to rest)."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    u2 = u * u
    return u2 * u * (10.0 + u * (-15.0 + 6.0 * u)), 30.0 * u2 * (1.0 - u) ** 2, 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)


def clip_to_limits(q_d, qd_d, qdd_d, lower, upper) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A joint reference held inside [lower, upper]: where a joint is clipped, it stands still
    there (zero velocity and acceleration), so no outer loop pushes on past the limit."""
    q = np.asarray(q_d, dtype=float)
    inside = (q >= lower) & (q <= upper)
    return np.clip(q, lower, upper), np.where(inside, qd_d, 0.0), np.where(inside, qdd_d, 0.0)


@dataclass(frozen=True)
class FivePoseTrajectory:
    """A dwell at each pose, then a quintic segment to the next, through (a)..(e) and back to (a)."""

    poses_deg: tuple[tuple[float, float, float], ...] = FIVE_POSES_DEG
    segment_s: float = 2.0  #: duration of each quintic move [s]
    dwell_s: float = 0.5  #: rest at each pose before moving on [s]

    @property
    def duration_s(self) -> float:
        return len(self.poses_deg) * (self.segment_s + self.dwell_s)

    def start_rad(self) -> list[float]:
        return [math.radians(v) for v in self.poses_deg[0]]

    def sample(self, t: float) -> tuple[list[float], list[float], list[float]]:
        """(q_d [rad], qd_d [rad/s], qdd_d [rad/s^2]) at time ``t`` [s]."""
        n = len(self.poses_deg)
        period = self.segment_s + self.dwell_s
        k = min(int(t // period), n - 1) if t > 0 else 0
        a = self.poses_deg[k]
        b = self.poses_deg[(k + 1) % n]
        s, ds, dds = quintic((t - k * period - self.dwell_s) / self.segment_s)
        T = self.segment_s
        q, qd, qdd = [], [], []
        for ja, jb in zip(a, b):
            d = math.radians(jb - ja)
            q.append(math.radians(ja) + d * s)
            qd.append(d * ds / T)
            qdd.append(d * dds / (T * T))
        return q, qd, qdd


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

    def phase(self, t: float) -> tuple[float, float, float]:
        """(phi, dphi/dt, d2phi/dt2) of the tip on the circle [rad, rad/s, rad/s^2]."""
        w = 2.0 * math.pi / self.period_s
        tau = t - self.force_ramp_s
        if tau <= 0.0:
            return 0.0, 0.0, 0.0
        tr = self.speed_ramp_s
        if tau < tr:  # speed (1 - cos)/2 ramp: C^1 in speed
            c = math.pi / tr
            return (
                w * (0.5 * tau - math.sin(c * tau) / (2.0 * c)),
                w * 0.5 * (1.0 - math.cos(c * tau)),
                w * 0.5 * c * math.sin(c * tau),
            )
        return w * (0.5 * tr + tau - tr), w, 0.0

    def force_ramp(self, t: float) -> float:
        """The fraction of the normal force commanded at ``t`` [s]: a quintic from 0 to 1."""
        return quintic(t / self.force_ramp_s)[0]

    def normal_force_n(self, t: float) -> float:
        """Commanded normal force [N], ramped in smoothly (quintic)."""
        return self.force_n * self.force_ramp(t)

    def sample(self, t: float) -> tuple[list[float], list[float], list[float]]:
        """(x_d [m], xd_d [m/s], xdd_d [m/s^2]) of the tip in the base frame at ``t`` [s]."""
        phi, dphi, ddphi = self.phase(t)
        r = self.radius_m
        c, s = math.cos(phi), math.sin(phi)
        x = [self.center_m[0] + r * c, self.center_m[1] + r * s, self.plane_z_m]
        v = [-r * s * dphi, r * c * dphi, 0.0]
        a = [-r * (c * dphi * dphi + s * ddphi), r * (-s * dphi * dphi + c * ddphi), 0.0]
        return x, v, a
