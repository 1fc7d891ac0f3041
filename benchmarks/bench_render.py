"""What one page's frame costs the server: ms per ``SessionView.render()``, messages and bytes.

One in-process ``LabServer`` (of this checkout or of ``--server-dir``), one websocket client
that speaks viser's protocol (tests/page_client.py) and counts what arrives; the server's own loop is stopped after
the session is built, so that the script alone steps (``tick``) and draws (``render``) the
session, frame by frame, ``--frames`` times per mode, 1/30 s apart (wall and simulated). Reported per
mode: render time (median and p90, ms; the websocket serialisation happens in viser's thread and
is not in it), messages and bytes received per frame. With the new render, also the frames
without plots (the scene alone: joints, bars, trace), which the server sends between plot frames.

    python benchmarks/bench_render.py [--frames 300] [--server-dir /work/main]
"""

from __future__ import annotations

import argparse
import inspect
import socket
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from page_client import PageClient  # noqa: E402  (the tests' headless page)

MODES = ("torque_sine", "trajectory", "hybrid_force")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _settle(client: PageClient, quiet_s: float = 0.3, timeout_s: float = 10.0) -> None:
    """Wait until nothing has arrived for ``quiet_s``."""
    last, t_end = client.counts(), time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        time.sleep(quiet_s)
        now = client.counts()
        if now == last:
            return
        last = now


def measure(frames: int) -> list[dict]:
    from lab.dashboard.app import LabServer

    lab = LabServer(port=_free_port(), max_sessions=2)
    client = PageClient(f"ws://127.0.0.1:{lab.server.get_port()}")
    t_end = time.monotonic() + 30.0
    while not lab.sessions and time.monotonic() < t_end:
        time.sleep(0.05)
    (view,) = lab.sessions.values()
    lab._running = False  # the script steps and draws from here on
    lab.thread.join(timeout=5.0)
    has_plots_arg = "plots" in inspect.signature(view.render).parameters
    rows = []
    try:
        for mode in MODES:
            view.set(mode=mode)
            for _ in range(60):  # 2 s of history in the buffers before measuring
                view.tick(1 / 30)
                view.render()
            kinds = [("full frame", True)] + ([("scene only", False)] if has_plots_arg else [])
            for label, plots in kinds:
                _settle(client)
                f0, m0, b0 = client.counts()
                times = []
                next_frame = time.perf_counter()
                for _ in range(frames):
                    # frames 1/30 s apart, so that viser sends each one (it merges updates still queued)
                    next_frame += 1 / 30
                    time.sleep(max(0.0, next_frame - time.perf_counter()))
                    view.tick(1 / 30)
                    t0 = time.perf_counter()
                    view.render(plots) if has_plots_arg else view.render()
                    times.append(1e3 * (time.perf_counter() - t0))
                _settle(client)
                f1, m1, b1 = client.counts()
                times.sort()
                rows.append(
                    {
                        "mode": mode,
                        "kind": label,
                        "ms_median": statistics.median(times),
                        "ms_p90": times[int(0.9 * len(times))],
                        "messages": (m1 - m0) / frames,
                        "websocket_frames": (f1 - f0) / frames,
                        "kb": (b1 - b0) / frames / 1e3,
                    }
                )
    finally:
        client.close()
        lab.server.stop()
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300, help="frames per mode (default 300)")
    ap.add_argument("--server-dir", default=str(REPO), help="the checkout whose lab/ is measured (default: this one)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(args.server_dir).resolve()))
    import lab

    print(f"bench_render: lab from {Path(lab.__file__).parent}, {args.frames} frames per mode")
    rows = measure(args.frames)
    print(f"{'mode':<14} {'frame':<11} {'render ms median':>16} {'p90':>6} {'messages':>9} {'ws frames':>9} {'kB/frame':>9}")
    for r in rows:
        print(
            f"{r['mode']:<14} {r['kind']:<11} {r['ms_median']:>16.2f} {r['ms_p90']:>6.2f} {r['messages']:>9.1f} "
            f"{r['websocket_frames']:>9.2f} {r['kb']:>9.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
