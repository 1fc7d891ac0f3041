"""What makes a page's frame cheap, and how the server paces them (issue 10, items 3-4).

- :class:`JointPoser`: the arm's three joint rotations set directly on viser's joint frames
  (one quaternion each), not through yourdfpy's forward kinematics every frame;
- :class:`PressureBars`: the six chamber-pressure bars as one batched mesh, one message a frame;
- :class:`Pace`: a session's simulated time over wall time, and its status line;
- :class:`FrameClock`: when each session draws: frames staggered across sessions, plots at most
  :data:`PLOT_HZ`, the rate lowered when the loop has no slack left (the display gives way, the
  simulations keep real time) and raised again when it has;
- :func:`process_usage`: this process's CPU time and resident memory, for the server's summary.
"""

from __future__ import annotations

import math
import os
import time
from collections import deque

import numpy as np
import trimesh
import viser
import yourdfpy
from viser.extras import ViserUrdf

MAX_HZ = 24.0  #: the scene's frame rate when there is room [Hz]
MIN_HZ = 2.0  #: the lowest it goes under load (the status line still changes every 0.5 s) [Hz]
PLOT_HZ = 15.0  #: plots are redrawn at most this often [Hz]
PLOT_POINTS = 250  #: at most this many points a plotted series carries (every 2nd display row of the 5 s window)
BUSY_HIGH, BUSY_LOW = 0.8, 0.65  #: the loop's busy fraction above which the rate drops, below which it climbs
LAG_S = 0.1  #: a loop pass that works longer than this lowers the rate at once (the simulations step in lumps)
P_ATM_PA, P_FULL_PA = 101325.0, 790825.0  #: a bar is empty at atmosphere and BAR_FULL_M tall at the supply (100 psig)
BAR_FULL_M, BAR_MIN_M, BAR_SIDE_M = 0.3, 0.002, 0.03


def _quat_mul(a, b) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


class JointPoser:
    """The revolute joints of a :class:`ViserUrdf`, posed by setting their frames' ``wxyz``.

    A revolute joint's frame is its fixed origin times a rotation about its axis, so its position
    never changes and its orientation is ``q_origin * (cos q/2, sin q/2 axis)``: three small
    messages a frame, skipped by viser when a joint has not moved.
    """

    def __init__(self, viser_urdf: ViserUrdf, urdf: yourdfpy.URDF) -> None:
        viser_urdf.update_cfg(np.zeros(len(urdf.actuated_joint_names)))  # every frame's position, once
        # ViserUrdf keeps one frame per joint of urdf.joint_map, in that order (viser 0.2-1.x)
        frames = dict(zip(urdf.joint_map, viser_urdf._joint_frames))
        self._joints = []
        for name in urdf.actuated_joint_names:
            joint = urdf.joint_map[name]
            if joint.type not in ("revolute", "continuous"):
                raise ValueError(f"JointPoser: joint {name} is {joint.type}; only revolute joints are posed directly")
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin)
            axis = np.asarray(joint.axis, dtype=float)
            axis = axis / np.linalg.norm(axis)
            wxyz0 = tuple(float(v) for v in viser.transforms.SO3.from_matrix(origin[:3, :3]).wxyz)
            self._joints.append((frames[name], wxyz0, tuple(float(v) for v in axis)))
        self._last = [math.nan] * len(self._joints)  #: the angles last set [rad] (NaN: not yet)

    def set(self, q) -> None:
        """Pose the joints at ``q`` [rad]; a joint at the angle it was last set to is not touched
        (viser's own check of an unchanged pose, ``np.allclose``, cost more than the pose)."""
        for k, ((frame, wxyz0, (ax, ay, az)), qj) in enumerate(zip(self._joints, q)):
            qj = float(qj)
            if qj == self._last[k]:
                continue
            self._last[k] = qj
            s = math.sin(0.5 * qj)
            frame.wxyz = _quat_mul(wxyz0, (math.cos(0.5 * qj), s * ax, s * ay, s * az))


def _box(side_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A box ``side_m`` square and 1 m tall standing on z = 0 (vertices, outward-wound faces)."""
    box = trimesh.creation.box(extents=(side_m, side_m, 1.0))
    return (box.vertices + (0.0, 0.0, 0.5)).astype(np.float32), box.faces.astype(np.uint32)


class PressureBars:
    """Six bars by the base, one per chamber (A blue, B red, joint by joint), as one batched mesh
    whose instance heights are the chamber pressures above atmosphere (BAR_FULL_M at 100 psig)."""

    COLOURS = ((40, 90, 220), (220, 60, 50))

    def __init__(self, scene, name: str = "/pressure", origin_xy=(-0.35, -0.25)) -> None:
        x0, y0 = origin_xy
        positions = np.array([(x0, y0 + 0.1 * (k // 2) + 0.035 * (k % 2), 0.0) for k in range(6)], dtype=np.float32)
        vertices, faces = _box(BAR_SIDE_M)
        self.handle = scene.add_batched_meshes_simple(
            name,
            vertices,
            faces,
            batched_wxyzs=np.tile(np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32), (6, 1)),
            batched_positions=positions,
            batched_scales=self.scales(np.full(6, P_ATM_PA)),
            batched_colors=np.array([self.COLOURS[k % 2] for k in range(6)], dtype=np.uint8),
            flat_shading=True,
        )

    @staticmethod
    def heights_m(p_pa, p_supply_pa: float = P_FULL_PA) -> np.ndarray:
        return np.maximum(BAR_MIN_M, BAR_FULL_M * (np.asarray(p_pa, dtype=float) - P_ATM_PA) / (p_supply_pa - P_ATM_PA))

    @classmethod
    def scales(cls, p_pa, p_supply_pa: float = P_FULL_PA) -> np.ndarray:
        """Per-instance (x, y, z) scales for pressures ordered (pa1, pb1, pa2, pb2, pa3, pb3) [Pa abs]."""
        s = np.ones((6, 3), dtype=np.float32)
        s[:, 2] = cls.heights_m(p_pa, p_supply_pa)
        return s

    def show(self, p_pa, p_supply_pa: float = P_FULL_PA) -> None:
        self.handle.batched_scales = self.scales(p_pa, p_supply_pa)


class Pace:
    """A session's simulated seconds against wall seconds over the last ``window_s``."""

    def __init__(self, window_s: float = 3.0) -> None:
        self.window_s = window_s
        self._run = None
        self._samples: deque[tuple[float, float]] = deque()

    def sample(self, wall_s: float, sim_s: float, run=None) -> None:
        """One observation; a new ``run`` (a rebuilt simulation) or time going back restarts it."""
        if run is not self._run or (self._samples and sim_s < self._samples[-1][1]):
            self._samples.clear()
            self._run = run
        self._samples.append((wall_s, sim_s))
        while len(self._samples) > 2 and self._samples[1][0] <= wall_s - self.window_s:
            self._samples.popleft()

    def ratio(self) -> float | None:
        """Simulated over wall time over the window; None before 0.5 s of samples."""
        if len(self._samples) < 2:
            return None
        (w0, s0), (w1, s1) = self._samples[0], self._samples[-1]
        return (s1 - s0) / (w1 - w0) if w1 - w0 >= 0.5 else None

    def line(self, sim_s: float, paused: bool = False, speed: float = 1.0) -> str:
        """The status line: ``sim 12.3 s · 1.00× real time`` (with the speed when it is not 1)."""
        if paused:
            return f"**sim {sim_s:.1f} s** · paused"
        r = self.ratio()
        pace = "starting" if r is None else f"{r:.2f}× real time"
        if abs(speed - 1.0) > 1e-9:
            pace += f" (speed set to {speed:g}×)"
        return f"**sim {sim_s:.1f} s** · {pace}"


class FrameClock:
    """Which sessions draw now: staggered frames at ``hz``, plots at most at PLOT_HZ.

    A session whose frame is late by more than 1 / min_hz is drawn whatever the loop's budget, so that
    even when the simulations cannot keep up (too many for the machine) every page still moves at
    about min_hz. The loop reports each pass's busy time (stepping + drawing) with :meth:`account`; once a second
    the rate falls by a quarter if the loop was busy more than BUSY_HIGH of the time, and climbs by
    a fifth below BUSY_LOW. A pass that worked longer than LAG_S lowers it at once. So under load the display
    slows down first and the simulations keep their time.
    """

    def __init__(self, max_hz: float = MAX_HZ, min_hz: float = MIN_HZ, plot_hz: float = PLOT_HZ) -> None:
        self.max_hz, self.min_hz, self.plot_hz = max_hz, min_hz, plot_hz
        self.hz = max_hz
        self._next: dict[int, float] = {}
        self._next_plot: dict[int, float] = {}
        self._added = 0
        self._busy_s = self._wall_s = 0.0

    def due(self, keys, now: float) -> list[tuple[int, bool, bool]]:
        """(key, with plots, late) of the sessions whose frame is due, most overdue first; late: overdue
        by more than 1 / min_hz (to be drawn whatever the loop's budget); forgets gone keys."""
        period = 1.0 / self.hz
        for k in list(self._next):
            if k not in keys:
                del self._next[k], self._next_plot[k]
        for k in keys:
            if k not in self._next:  # spread new sessions over the period (golden-ratio phases)
                self._added += 1
                self._next[k] = now + period * ((0.618034 * self._added) % 1.0)
                self._next_plot[k] = self._next[k]
        due = sorted((t, k) for k, t in self._next.items() if t <= now)
        return [(k, self._next_plot[k] <= now, t <= now - 1.0 / self.min_hz) for t, k in due]

    def drawn(self, key: int, now: float, plots: bool) -> None:
        """Schedule ``key``'s next frame (and its next plots) after drawing one at ``now``."""
        period = 1.0 / self.hz
        nxt = self._next[key] + period
        self._next[key] = nxt if nxt > now else now + period  # fell behind: keep the rate, lose the phase
        if plots:
            plot_period = 1.0 / min(self.plot_hz, self.hz)
            nxt = self._next_plot[key] + plot_period
            self._next_plot[key] = nxt if nxt > now else now + plot_period - 0.5 * period

    def account(self, busy_s: float, wall_s: float) -> None:
        """One loop pass: ``busy_s`` of work in ``wall_s`` of wall time."""
        if busy_s > LAG_S:
            self.hz = max(self.min_hz, 0.75 * self.hz)
            self._busy_s = self._wall_s = 0.0
            return
        self._busy_s += busy_s
        self._wall_s += wall_s
        if self._wall_s >= 1.0:
            busy = self._busy_s / self._wall_s
            if busy > BUSY_HIGH:
                self.hz = max(self.min_hz, 0.75 * self.hz)
            elif busy < BUSY_LOW:
                self.hz = min(self.max_hz, 1.2 * self.hz)
            self._busy_s = self._wall_s = 0.0


def plot_rows(ring, window_rows: int) -> tuple[np.ndarray, int]:
    """(the rows a plot shows, its stride): the last ``window_rows`` display rows of ``ring``,
    every one of them when they are at most PLOT_POINTS (a short window, e.g. three periods of a
    5 Hz sine: 61 rows), else every k-th so that at most PLOT_POINTS are sent; a strided view
    whose rows stay the same from frame to frame."""
    n = max(2, min(len(ring), window_rows))
    stride = max(1, -(-n // PLOT_POINTS))
    shown = -(-n // stride)  # ceil(n / stride) rows
    return ring.every(stride)[-shown:], stride


def process_usage() -> tuple[float, float]:
    """(CPU seconds used by this process so far, all threads; resident memory [MB])."""
    rss_mb = float("nan")
    try:
        with open(f"/proc/{os.getpid()}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    rss_mb = int(line.split()[1]) / 1024.0
                    break
    except OSError:
        import resource

        rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # the peak, where /proc is missing
    return time.process_time(), rss_mb


__all__ = ["FrameClock", "JointPoser", "Pace", "PressureBars", "plot_rows", "process_usage"]
