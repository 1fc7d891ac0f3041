"""The cheap frame (lab/dashboard/render.py, ring.py) and the status line and summary it carries.

The ring's views, the directly set joint rotations (against ViserUrdf.update_cfg through
yourdfpy, the oracle), the bar heights, the real-time ratio, the frame clock's staggering and its
back-off under load; then the status line as a real websocket client receives it, and the
server's summary line on a running ``server.py``'s stdout.
"""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import viser
import yourdfpy
from viser.extras import ViserUrdf

from lab.dashboard.render import (
    BAR_FULL_M,
    BAR_MIN_M,
    MIN_HZ,
    PLOT_HZ,
    FrameClock,
    JointPoser,
    Pace,
    PressureBars,
)
from lab.dashboard.ring import Ring
from lab.model.arm import DEFAULT_URDF

try:
    from tests.page_client import PageClient
except ImportError:  # run from inside tests/
    from page_client import PageClient

REPO = Path(__file__).resolve().parents[1]
STATUS = re.compile(r"sim (\d+\.\d) s\*\* · (\d+\.\d\d)× real time")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --- the ring ----------------------------------------------------------------------------------


def test_the_ring_views_the_last_rows_in_order():
    r = Ring(7, 3)
    for k in range(30):
        r.append((k, 2 * k, -k))
        v = r.view()
        expected = np.arange(max(0, k - 6), k + 1)
        assert np.array_equal(v[:, 0], expected) and np.array_equal(v[:, 1], 2 * expected)
    with pytest.raises(ValueError):
        r.view()[0, 0] = 1.0  # a read-only view: the page cannot corrupt the buffer


def test_the_decimated_rows_stay_the_same_from_frame_to_frame():
    r = Ring(500, 1)
    seen = None
    for k in range(1234):
        r.append(k)
        rows = r.every(2)[:, 0]
        assert len(rows) <= 250 and np.all(rows % 2 == 0)
        if seen is not None and len(rows) > 10:
            common = np.intersect1d(seen, rows)
            assert len(common) >= len(rows) - 1  # the plots' points do not shift between frames
        seen = rows


# --- the scene ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene_server():
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    yield server
    server.stop()


def test_joint_rotations_set_directly_equal_yourdfpy_forward_kinematics(scene_server):
    urdf = yourdfpy.URDF.load(DEFAULT_URDF)
    vu = ViserUrdf(scene_server, urdf, root_node_name="/arm")
    poser = JointPoser(vu, urdf)
    frames = dict(zip(urdf.joint_map, vu._joint_frames))
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-2.5, 2.5, 3)
        vu.update_cfg(q)  # the oracle: yourdfpy's transforms
        want = {n: (np.array(f.wxyz), np.array(f.position)) for n, f in frames.items()}
        vu.update_cfg(np.zeros(3))
        poser.set(q)
        for name, f in frames.items():
            w, p = want[name]
            assert min(np.abs(np.array(f.wxyz) - w).max(), np.abs(np.array(f.wxyz) + w).max()) < 1e-6, name
            assert np.allclose(f.position, p, atol=1e-9), name  # positions never change with q


def test_a_joint_at_its_last_angle_is_not_posed_again(scene_server):
    urdf = yourdfpy.URDF.load(DEFAULT_URDF)
    vu = ViserUrdf(scene_server, urdf, root_node_name="/arm_still")
    poser = JointPoser(vu, urdf)
    frames = [dict(zip(urdf.joint_map, vu._joint_frames))[n] for n in urdf.actuated_joint_names]
    poser.set([0.1, 0.2, 0.3])
    marker = (1.0, 0.0, 0.0, 0.0)
    for f in frames:
        f.wxyz = marker
    poser.set([0.1, 0.2, 0.5])  # joints 1 and 2 as last set: left alone; joint 3 moved: posed
    assert [tuple(f.wxyz) for f in frames[:2]] == [marker, marker]
    assert tuple(frames[2].wxyz) != marker


def test_the_bars_are_one_mesh_scaled_by_pressure(scene_server):
    bars = PressureBars(scene_server.scene, "/test_bars")
    p = np.array([101325.0, 790825.0, 446075.0, 200000.0, 50000.0, 900000.0])
    bars.show(p)
    h = np.asarray(bars.handle.batched_scales)[:, 2]
    assert h[0] == pytest.approx(BAR_MIN_M) and h[4] == pytest.approx(BAR_MIN_M)  # at or below atmosphere
    assert h[1] == pytest.approx(BAR_FULL_M, rel=1e-6) and h[2] == pytest.approx(0.5 * BAR_FULL_M, rel=1e-6)
    assert h[5] > h[1] > h[2] > h[3] > h[0]


# --- pacing ------------------------------------------------------------------------------------


def test_the_pace_is_sim_over_wall_and_restarts_with_the_run():
    pace, run = Pace(window_s=3.0), object()
    assert pace.ratio() is None and "starting" in pace.line(0.0)
    for k in range(50):
        pace.sample(0.1 * k, 0.05 * k, run)  # half speed
    assert pace.ratio() == pytest.approx(0.5)
    assert pace.line(2.45) == "**sim 2.5 s** · 0.50× real time"
    assert "speed set to 0.5×" in pace.line(2.45, speed=0.5)
    assert "paused" in pace.line(2.45, paused=True)
    pace.sample(5.0, 0.0, object())  # rebuilt: a new run from t = 0
    assert pace.ratio() is None
    for k in range(1, 20):
        pace.sample(5.0 + 0.1 * k, 0.1 * k, pace._run)
    assert pace.ratio() == pytest.approx(1.0)


def test_the_frame_clock_staggers_sessions_and_caps_the_plots():
    clock = FrameClock()
    keys = list(range(30))
    per_pass, plots_drawn = [], {k: 0 for k in keys}
    t = 0.0
    while t < 10.0:
        due = clock.due(keys, t)
        per_pass.append(len(due))
        for k, plots, late in due:
            assert not late  # an idle loop draws every frame on time
            plots_drawn[k] += plots
            clock.drawn(k, t, plots)
        clock.account(0.001, 0.005)  # an idle loop: the rate stays at its top
        t += 0.005
    frames = sum(per_pass)
    assert frames == pytest.approx(30 * clock.max_hz * 10.0, rel=0.05)
    assert max(per_pass) <= 4  # spread over the passes, not 30 at once
    assert all(0.9 * PLOT_HZ * 10 <= n <= PLOT_HZ * 10 + 1 for n in plots_drawn.values()), plots_drawn


def test_a_frame_late_by_more_than_the_floor_period_is_flagged():
    clock = FrameClock()
    clock.due([1, 2], 0.0)
    assert [k for k, _, late in clock.due([1, 2], 0.2) if late] == []
    late = clock.due([1, 2], 1.0 / MIN_HZ + 0.1)  # a loop pass that took half a second and more
    assert sorted(k for k, _, is_late in late if is_late) == [1, 2]


def test_the_frame_clock_backs_off_under_load_and_recovers():
    clock = FrameClock()
    for _ in range(20 * 200):  # 20 s of passes that leave no slack
        clock.account(0.0049, 0.005)
    assert clock.hz == MIN_HZ
    for _ in range(20 * 200):
        clock.account(0.001, 0.005)
    assert clock.hz == clock.max_hz
    clock.account(0.2, 0.2)  # one pass that made the simulations step in a lump
    assert clock.hz == 0.75 * clock.max_hz


# --- the status line and the summary, over real sockets ------------------------------------------


def test_the_status_line_reaches_the_page_every_second():
    from lab.dashboard.app import LabServer

    lab = LabServer(port=_free_port(), max_sessions=2)
    client = PageClient(f"ws://127.0.0.1:{lab.server.get_port()}")
    try:
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end:
            seen = [(t, m) for t, text in client.markdown_updates() if (m := STATUS.search(text))]
            if len(seen) >= 2 and seen[-1][0] - seen[0][0] >= 4.0:
                break
            time.sleep(0.1)
        assert seen, "no status line 'sim <s> s · <ratio>× real time' reached the page"
        times = [t for t, _ in seen]
        sims = [float(m.group(1)) for _, m in seen]
        assert np.all(np.diff(sims) >= 0) and sims[-1] > sims[0]  # simulated seconds since the reset
        # at least once a second (the line carries 0.1 s, so it changes with every update); the frame rate's
        # floor is 2 Hz, so only a machine too loaded to run the server would leave a gap of 2.5 s
        gaps = np.diff(times)
        assert len(seen) - 1 >= times[-1] - times[0] and np.median(gaps) <= 0.5 and gaps.max() <= 2.5, gaps
        ratios = [float(m.group(2)) for _, m in seen[-5:]]
        assert all(0.3 < r < 1.5 for r in ratios), ratios  # a lone session keeps about real time
        # the simulated seconds follow the wall clock (one session: about real time)
        assert (sims[-1] - sims[0]) / (times[-1] - times[0]) == pytest.approx(1.0, abs=0.5)
        # a reset starts the count again
        view = next(iter(lab.sessions.values()))
        view.reset()
        t_reset = time.monotonic()
        t_end = t_reset + 10.0
        while time.monotonic() < t_end:
            after = [
                (t, float(m.group(1)))
                for t, text in client.markdown_updates()
                if t > t_reset + 0.2 and (m := STATUS.search(text))
            ]
            if after:
                break
            time.sleep(0.1)
        # counted from 0 again: no more simulated seconds than wall seconds since the reset (at most real time)
        assert after and after[0][1] < sims[-1] and after[0][1] <= after[0][0] - t_reset + 0.3, (after, sims[-1])
    finally:
        client.close()
        lab.stop()


def test_the_server_prints_a_summary_line():
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-u", "server.py", "--port", str(port), "--summary-every", "1"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    client = None
    try:
        t_end = time.monotonic() + 60.0
        while time.monotonic() < t_end:
            line = proc.stdout.readline()
            assert line, f"server.py exited: {''.join(lines)}"
            lines.append(line)
            if "dashboard at" in line and client is None:
                client = PageClient(f"ws://127.0.0.1:{port}")
            if client is not None and re.search(r"lab: 1 session \(torque_sine 1\), worst \d\.\d{3}× real time", line):
                break
        summary = lines[-1]
        assert re.search(
            r"^lab: 1 session \(torque_sine 1\), worst \d\.\d{3}× real time, display \d+ Hz, "
            r"a pass [\d.]+ ms \(stepping [\d.]+ ms, [\d.]+ ms of drawing CPU\), CPU \d+ % of a core, RSS \d+ MB$",
            summary.strip(),
        ), summary
    finally:
        if client is not None:
            client.close()
        proc.terminate()
        proc.wait(timeout=15)


def _plot_rate_hz(plot_hz: float) -> tuple[float, float]:
    """(plot updates a second, kB a second) one page of a server with ``plot_hz`` receives, over 4 s."""
    from lab.dashboard.app import LabServer

    lab = LabServer(port=_free_port(), max_sessions=1, plot_hz=plot_hz)
    client = PageClient(f"ws://127.0.0.1:{lab.server.get_port()}")
    try:
        t_end = time.monotonic() + 60.0
        while (uuid := client.uuid_of("GuiUplotMessage", title="Torque [N·m]: nonlinear (17) vs proportional")) is None:
            assert time.monotonic() < t_end, "no torque plot"
            time.sleep(0.1)
        time.sleep(2.0)
        t0, b0 = time.monotonic(), client.bytes
        time.sleep(4.0)
        with client._lock:
            n = sum(1 for t, m in client.received if t >= t0 and m.get("uuid") == uuid and "data" in m.get("updates", {}))
            kb = (client.bytes - b0) / 1e3
        return n / 4.0, kb / 4.0
    finally:
        client.close()
        lab.stop()


def test_plot_hz_caps_a_pages_plots_and_its_bytes():
    """server.py --plot-hz: a lecturer on a slow classroom network trades the plots' rate for bytes."""
    slow_hz, slow_kb = _plot_rate_hz(3.0)
    fast_hz, fast_kb = _plot_rate_hz(PLOT_HZ)
    assert 1.5 <= slow_hz <= 3.0 + 0.5 and fast_hz >= 2.5 * slow_hz, (slow_hz, fast_hz)
    assert slow_kb < 0.6 * fast_kb, (slow_kb, fast_kb)
