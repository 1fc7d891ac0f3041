"""Dashboard load: N headless sessions on one ``server.py``, real time, CPU and memory.

Starts ``python server.py --port P --max-sessions N+2`` as a subprocess and connects N
websocket clients that behave like the page: the ``viser-v<version>`` subprotocol, a
``ViewerCameraMessage`` first (viser only creates a session, ``on_client_connect``, after the
first camera message), every frame read and decoded as the browser's worker does (zstd
msgpack head plus raw binary buffers), and a fresh camera message when the server moves the
camera. ``--mode`` switches sessions through the protocol, as a student would: the client
sends the ``GuiUpdateMessage`` of the "Experiment" dropdown, whose uuid and options it learnt
from the ``GuiDropdownMessage``.

Per N it measures, over ``--seconds`` after all sessions run and a ``--warmup``:

- each session's simulated time over wall time, from the pressure plot, which every mode
  updates: when its x column is the run's time, its last value; when x is "seconds before
  now" (0 at the newest row), the rows that each update adds (where the end of the previous
  P_a1/P_b1 columns reappears in the new ones) times the row spacing. A rebuild (mode change,
  divergence) restarts the display and is accounted for. Reported: min and median over the
  sessions, the worst 5 s window of any session, the same ratio over the sampling intervals
  in which the rest of the machine was quiet, the plot updates per second a page receives
  (the server draws them at most ``render.PLOT_HZ``, 15 Hz) and how often an update came more
  than 0.1 s of simulated time after the previous one;
- the slider -> plot latency: every PROBE_EVERY_S each torque-sine and hybrid-force session
  moves a slider (amplitude, force) and times the first plot update whose new rows show it;
- the server process's CPU (``/proc/PID/stat``, % of one core: 200 % is both cores of a
  2-core machine), per thread where ``py-spy dump`` can name the threads (``lab-sim``: the
  stepping + rendering loop; "viser loop": viser's event loop, serialisation and sends),
  this script's clients and the rest of the machine (``/proc/stat``), and the RSS
  (``/proc/PID/status`` VmRSS) sampled every ``--sample`` s, with its growth in MB/min: a
  least-squares line through the samples taken from 30 s after the last session started and
  after every session has run 25 s of simulated time (its 20 s record buffer full).

``--profile`` runs ``py-spy record --gil`` for ``--profile-seconds`` after each measurement
window (the sessions still running, the figures above unperturbed) and prints where the
GIL goes: the server is one Python process, so one core's worth of GIL bounds it.
``--gc-stats`` runs server.py under a bootstrap that times its garbage collections.
``--wait-quiet`` waits (up to that long) for other processes to go idle before each N: on a
shared machine their load shows in the "other" column and makes the figures pessimistic.

    python benchmarks/bench_dashboard.py [--sessions 1,5,10,12] [--seconds 60] [--mode torque_sine]
    python benchmarks/bench_dashboard.py --mode trajectory            # every session on the arm
    python benchmarks/bench_dashboard.py --mode torque_sine,trajectory  # alternate sessions
    python benchmarks/bench_dashboard.py --soak 600 [--soak-sessions 10]  # the 10-minute soak
    python benchmarks/bench_dashboard.py --sessions 10 --profile      # where the time goes
    python benchmarks/bench_dashboard.py --quick                      # smoke test: N=2, 10 s
    python benchmarks/bench_dashboard.py --sessions 30 --mix torque,trajectory,hybrid --seconds 60

Goals (issue 10, the last command): 30 sessions (10 of each mode) on a 2-core machine, every
one >= 0.98x real time, plots >= 10 Hz, slider -> plot latency <= 200 ms, RSS <= 1.5 GB; no
memory growth over the 10-minute soak. The clients share the machine with the server (a real
classroom's browsers would not); their CPU is reported so that it can be discounted.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import re
import shutil
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path

import msgspec
import numpy as np
import websockets
import zstandard

REPO = Path(__file__).resolve().parents[1]
VISER_VERSION = version("viser")
#: Settings.mode values in the order of the "Experiment" dropdown's options (lab/dashboard/app.py).
MODES = ("torque_sine", "trajectory", "hybrid_force", "hold")
#: how each mode's option in the "Experiment" dropdown starts (lower case), checked before the position
MODE_OPTION = {"torque_sine": "torque sine", "trajectory": "five-pose", "hybrid_force": "hybrid force", "hold": "free hold"}
#: the plot that the server shows in each mode (its title's start): the switch is confirmed when it turns visible
MODE_PLOT = {"torque_sine": "Torque", "trajectory": "Joint tracking", "hybrid_force": "Normal force", "hold": "Joint tracking"}
PRESSURE_PLOT = "Chamber pressures"
DISPLAY_DT_S = 0.01  #: the plots' row spacing (engine.DISPLAY_EVERY ticks at 500 Hz), when a plot has one row
CLK_TCK = os.sysconf("SC_CLK_TCK")
RT_OK = 0.99  #: a session keeps real time when its sim/wall ratio is at least this
GROWTH_SKIP_S = 30.0  #: the RSS fit ignores the first 30 s after the last session started ...
FULL_BUFFERS_S = 25.0  #: ... and the time before each session's 20 s record buffer is full (engine.RECORD_SECONDS)
WINDOW_S = 5.0  #: the worst-window ratio is over windows this long
CLEAN_PCT = 25.0  #: a sampling interval is "clean" when other processes used less than this (% of a core)
STALL_S = 0.1  #: sim time between two renders beyond this means a loop pass near the server's 0.1 s catch-up limit
#: ``--mix`` names -> modes
MIX = {"torque": "torque_sine", "trajectory": "trajectory", "hybrid": "hybrid_force", "hold": "hold"}
PROBE_EVERY_S = 4.0  #: a latency probe (a slider moved) every this many seconds per session
#: the slider each mode's probe moves (its label's start), its two values, the plot that shows it (title's start) and the
#: column: in torque_sine the amplitude 10 <-> 0 N m (the desired torque's new rows are exactly 0 or not), in hybrid_force
#: the force 50 <-> 60 N (the command column's new rows equal it after the ramp); the trajectory has no plotted value that
#: follows a slider at once
PROBES = {
    "torque_sine": ("Sine amplitude", (0.0, 10.0), "Torque", 1),
    "hybrid_force": ("Normal force", (60.0, 50.0), "Normal force", 1),
}
PROBE_LOST_S = 5.0  #: a probe not seen on the plot within this long counts as lost


# --- the page ------------------------------------------------------------------------------


def camera_message(position=(1.25, -1.05, 0.85), look_at=(0.25, 0.0, 0.3)) -> bytes:
    """What the page sends when its camera is set (viser's ``ViewerCameraMessage``)."""
    return msgspec.msgpack.encode(
        {
            "type": "ViewerCameraMessage",
            "wxyz": [0.85, 0.35, 0.15, 0.36],
            "position": list(position),
            "fov": 0.87,
            "near": 0.01,
            "far": 1000.0,
            "image_height": 900,
            "image_width": 1600,
            "look_at": list(look_at),
            "up_direction": [0.0, 0.0, 1.0],
        }
    )


@dataclass
class PageClient:
    """One headless tab: reads and decodes every frame, answers like the page."""

    index: int
    url: str
    mode: str
    progress: float = 0.0  #: simulated seconds seen, summed across rebuilds
    last_t: float | None = None  #: simulated time since the last rebuild [s]
    samples: list[tuple[float, float]] = field(default_factory=list)  #: (wall, progress)
    plot_updates: list[float] = field(default_factory=list)  #: wall time of each pressure-plot update
    frames: int = 0
    bytes: int = 0
    resets: int = 0
    full: bool = False
    error: str | None = None
    closed: bool = False
    mode_sent: bool = False
    mode_confirmed: bool = False
    experiment: tuple[str, tuple[str, ...]] | None = None  #: (uuid, options) of the "Experiment" dropdown
    plots: dict[str, str] = field(default_factory=dict)  #: uplot uuid -> title
    pressure_uuid: str | None = None
    full_at: float | None = None  #: wall time at which the session had run FULL_BUFFERS_S since its last rebuild
    lost_track: int = 0  #: updates that shared no row with the previous one (the sim advance then counts as a window)
    _sig: np.ndarray | None = None
    _resets_seen: int = 0
    _max_span: float = 0.0  #: the longest plot window seen [s]
    camera: list = field(default_factory=lambda: [(1.25, -1.05, 0.85), (0.25, 0.0, 0.3)])
    sliders: dict[str, str] = field(default_factory=dict)  #: slider label -> uuid
    probe: tuple[float, float] | None = None  #: (wall time sent, value) of the latency probe in flight
    probe_next: float | None = None  #: when to send the next probe
    probes_sent: int = 0
    probes_lost: int = 0
    latencies: list[tuple[float, float]] = field(default_factory=list)  #: (wall time seen, slider -> plot latency [s])
    ws: object = None
    _zstd: zstandard.ZstdDecompressor = field(default_factory=zstandard.ZstdDecompressor)

    def option(self, options: tuple[str, ...]) -> str:
        """The dropdown option of this client's mode: by its label, else by its position."""
        for o in options:
            if o.lower().startswith(MODE_OPTION[self.mode]):
                return o
        return options[MODES.index(self.mode)]

    @property
    def started(self) -> bool:
        return self.last_t is not None

    async def run(self, stop: asyncio.Event) -> None:
        try:
            async with websockets.connect(
                self.url,
                subprotocols=[f"viser-v{VISER_VERSION}"],
                max_size=None,
                compression=None,
                open_timeout=60,
                ping_interval=None,
            ) as ws:
                self.ws = ws
                await ws.send(camera_message(*self.camera))
                while not stop.is_set():
                    try:
                        raw = await asyncio.wait_for(ws.recv(), timeout=0.5)
                    except TimeoutError:
                        continue
                    now = time.perf_counter()
                    reply = self.handle_frame(raw, now)
                    if reply:
                        await ws.send(reply)
                    probe = self.next_probe(now)
                    if probe:
                        await ws.send(probe)
                    if self.experiment and not self.mode_sent and self.started:
                        self.mode_sent = True
                        if self.mode != "torque_sine":
                            uuid, options = self.experiment
                            await ws.send(
                                msgspec.msgpack.encode(
                                    {
                                        "type": "GuiUpdateMessage",
                                        "uuid": uuid,
                                        "updates": {"value": self.option(options)},
                                    }
                                )
                            )
                        else:
                            self.mode_confirmed = True
        except websockets.exceptions.ConnectionClosed as e:
            if not stop.is_set():
                self.error = f"connection closed: {e}"
        except Exception as e:  # a benchmark client never takes the others down
            self.error = f"{type(e).__name__}: {e}"
        finally:
            self.closed = True

    def handle_frame(self, raw: bytes, now: float) -> bytes | None:
        """Decode one frame as the browser's worker does; returns a message to send back, if any."""
        self.frames += 1
        self.bytes += len(raw)
        size, csize = struct.unpack_from("<QQ", raw, 0)
        inner = msgspec.msgpack.decode(self._zstd.decompress(raw[16 : 16 + csize], max_output_size=size))
        offsets, off = [], 16 + csize
        for n in inner.get("binaryBufferLengths") or ():
            off += (8 - off % 8) % 8
            offsets.append(off)
            off += n
        camera_moved = False
        for m in inner["messages"]:
            kind = m.get("type")
            if kind == "GuiUpdateMessage":
                upd = m["updates"]
                if m["uuid"] == self.pressure_uuid and "data" in upd:
                    lengths = inner["binaryBufferLengths"]
                    cols = [_array(raw, ph, offsets, lengths) for ph in upd["data"][:3]]
                    if len(cols) == 3 and all(c is not None and len(c) == len(cols[0]) for c in cols) and len(cols[0]):
                        self._see_plot(cols[0], np.stack(cols[1:]), now)
                elif upd.get("visible") is True and self.mode_sent and not self.mode_confirmed:
                    if self.plots.get(m["uuid"], "").startswith(MODE_PLOT[self.mode]):
                        self.mode_confirmed = True
                elif self.probe is not None and "data" in upd and self.plots.get(m["uuid"], "").startswith(PROBES[self.mode][2]):
                    col = _array(raw, upd["data"][PROBES[self.mode][3]], offsets, inner["binaryBufferLengths"])
                    if col is not None and len(col) and self._probe_seen(float(col[-1])):
                        self.latencies.append((now, now - self.probe[0]))
                        self.probe = None
            elif kind == "GuiSliderMessage":
                self.sliders[m["props"].get("label") or ""] = m["uuid"]
            elif kind == "GuiUplotMessage":
                title = m["props"].get("title") or ""
                self.plots[m["uuid"]] = title
                if title.startswith(PRESSURE_PLOT):
                    self.pressure_uuid = m["uuid"]
            elif kind == "GuiDropdownMessage" and m["props"].get("label") == "Experiment":
                self.experiment = (m["uuid"], tuple(m["props"]["options"]))
            elif kind == "GuiMarkdownMessage" and "lab is full" in (
                m["props"].get("_markdown") or m["props"].get("markdown") or ""
            ):
                self.full = True
            elif kind == "SetCameraPositionMessage":
                self.camera[0], camera_moved = tuple(m["position"]), True
            elif kind == "SetCameraLookAtMessage":
                self.camera[1], camera_moved = tuple(m["look_at"]), True
        return camera_message(*self.camera) if camera_moved else None

    def next_probe(self, now: float) -> bytes | None:
        """A slider move when this session's next latency probe is due (after its mode runs)."""
        if self.probe is not None and now - self.probe[0] > PROBE_LOST_S:
            self.probes_lost, self.probe = self.probes_lost + 1, None
        if self.mode not in PROBES or not self.mode_confirmed or self.probe is not None:
            return None
        if self.probe_next is None:  # sessions' probes spread over the period
            self.probe_next = now + PROBE_EVERY_S * (1.0 + (0.618034 * self.index) % 1.0)
            return None
        if now < self.probe_next:
            return None
        label, values, _, _ = PROBES[self.mode]
        uuid = next((u for lab, u in self.sliders.items() if lab.startswith(label)), None)
        if uuid is None:
            return None
        value = values[self.probes_sent % 2]
        self.probes_sent += 1
        self.probe, self.probe_next = (now, value), now + PROBE_EVERY_S
        return msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})

    def _probe_seen(self, newest: float) -> bool:
        """Whether the newest plotted value shows the probe's slider value."""
        value = self.probe[1]
        if self.mode == "torque_sine":  # amplitude 0: the desired torque is exactly 0, else (almost surely) not
            return (newest == 0.0) == (value == 0.0)
        return abs(newest - value) < 1e-6  # the hybrid's command [N], after its 1 s ramp

    def _see_plot(self, t: np.ndarray, sig: np.ndarray, now: float) -> None:
        """One pressure-plot update: x column t and the P_a1, P_b1 columns as the signature."""
        if abs(t[-1]) > 1e-9:  # x is the run's time: read it
            if self.last_t is not None and t[-1] < self.last_t - 1e-9:  # rebuilt (mode change, divergence)
                self.resets += 1
                self.progress += t[-1]
            elif self.last_t is not None:
                self.progress += t[-1] - self.last_t
            self.last_t = float(t[-1])
        else:  # x is "seconds before now" (0 at the newest sample): count the new display rows
            dt = float(t[-1] - t[0]) / (len(t) - 1) if len(t) > 1 else DISPLAY_DT_S
            if self._sig is None:
                self.last_t = float(-t[0])
            else:
                k = _new_rows(self._sig, sig)
                span = float(-t[0])
                if k is None:  # no overlap with the previous update
                    if span < max(self._max_span - 1e-6, 1.0):  # a rebuild restarted the display
                        self.resets += 1
                        self.last_t = 0.0
                    else:  # a full window that shares nothing: more than a window went by (or a flat signal)
                        self.lost_track += 1
                    k = sig.shape[1] - 1
                self._max_span = max(self._max_span, span)
                self.progress += k * dt
                self.last_t += k * dt
            self._sig = sig.copy()
        t = self.last_t
        if self.resets != self._resets_seen:
            self._resets_seen = self.resets
            self.full_at = None
        self.samples.append((now, self.progress))
        if self.full_at is None and t >= FULL_BUFFERS_S:
            self.full_at = now
        self.plot_updates.append(now)

    def ratio(self, w0: float, w1: float) -> float | None:
        """Simulated over wall time from the first update at or after w0 to the last at or before w1
        (None when those cover less than half of the interval)."""
        if len(self.samples) < 2:
            return None
        w, p = np.array(self.samples).T
        i, j = int(np.searchsorted(w, w0)), int(np.searchsorted(w, w1, side="right")) - 1
        if j <= i or w[j] - w[i] < 0.5 * (w1 - w0):
            return None
        return float((p[j] - p[i]) / (w[j] - w[i]))

    def sim_jumps(self, w0: float, w1: float, limit_s: float) -> int:
        """How often the simulated time between two consecutive plot updates exceeded limit_s."""
        w, p = np.array(self.samples).T if self.samples else (np.zeros(0), np.zeros(0))
        m = (w >= w0) & (w <= w1)
        return int((np.diff(p[m]) > limit_s).sum())


#: ``--gc-stats``: server.py run under this bootstrap, which times every garbage collection and
#: prints one "GCSTATS {json}" line at exit (server.py's own code is untouched)
GC_BOOT = """
import atexit, gc, json, runpy, sys, time
_t0, _p = [0.0], []
def _cb(phase, info):
    if phase == "start":
        _t0[0] = time.perf_counter()
    else:
        _p.append((info["generation"], time.perf_counter() - _t0[0], time.perf_counter()))
gc.callbacks.append(_cb)
def _dump():
    print("GCSTATS " + json.dumps(_p), flush=True)
atexit.register(_dump)
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def gc_summary(log_text: str, w0: float, w1: float) -> dict | None:
    """Collections inside the window: {generation: (count, max ms, total ms)} (perf_counter is
    CLOCK_MONOTONIC on Linux, shared by the two processes)."""
    for line in log_text.splitlines():
        if line.startswith("GCSTATS "):
            pauses = [(g, d) for g, d, t in json.loads(line[8:]) if w0 <= t <= w1]
            out = {}
            for gen in (0, 1, 2):
                ds = [d for g, d in pauses if g == gen]
                out[gen] = (len(ds), 1e3 * max(ds) if ds else 0.0, 1e3 * sum(ds))
            return out
    return None


def _array(raw: bytes, ph, offsets: list[int], lengths: list[int]) -> np.ndarray | None:
    """A zero-copy view of one binary buffer of a frame, as the page's typed arrays are."""
    if not isinstance(ph, dict) or "__binary_index" not in ph:
        return None
    k = ph["__binary_index"]
    dt = np.dtype(ph["dtype"])
    return np.frombuffer(raw, dtype=dt, count=lengths[k] // dt.itemsize, offset=offsets[k])


def _new_rows(old: np.ndarray, new: np.ndarray, check: int = 20) -> int | None:
    """How many rows ``new`` (columns x rows) has beyond ``old``: the shift at which the end of
    ``old`` reappears in ``new`` (verified over ``check`` rows); None when they do not overlap."""
    n_old, n_new = old.shape[1], new.shape[1]
    hits = np.nonzero((new[0] == old[0, -1]) & (new[1] == old[1, -1]))[0]
    for i in hits[::-1]:
        n = min(i + 1, n_old, check)
        if np.array_equal(new[:, i + 1 - n : i + 1], old[:, n_old - n :]):
            return n_new - 1 - int(i)
    return None


# --- the server and /proc --------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_server(log_path: str, proc: subprocess.Popen, timeout_s: float = 90.0) -> None:
    """Wait for server.py's "dashboard at" line (a bare TCP probe would log a failed handshake)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise RuntimeError(f"server.py exited with {proc.returncode} before listening; see {log_path}")
        with open(log_path) as f:
            if "dashboard at" in f.read():
                return
        time.sleep(0.2)
    raise RuntimeError(f"server.py did not start within {timeout_s:.0f} s; see {log_path}")


@contextlib.contextmanager
def server_process(cmd: list[str], log_path: str, cwd, env=None, stop=signal.SIGINT, stop_wait_s: float = 15.0):
    """Start ``cmd`` (a server.py) with its output in ``log_path``, wait until it listens, yield
    it; on leaving, ``stop`` it (SIGKILL if it outlives ``stop_wait_s``)."""
    with open(log_path, "w") as out:
        proc = subprocess.Popen(cmd, cwd=cwd, stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    try:
        wait_for_server(log_path, proc)
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(stop)
            try:
                proc.wait(timeout=stop_wait_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def cpu_ticks(path: str) -> int:
    """utime + stime of a /proc/.../stat file [clock ticks]."""
    with open(path) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])


def thread_ticks(pid: int) -> dict[int, int]:
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out[int(tid)] = cpu_ticks(f"/proc/{pid}/task/{tid}/stat")
        except OSError:
            pass
    return out


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def machine_ticks() -> tuple[int, int]:
    """(busy, total) jiffies of all CPUs from /proc/stat."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    idle = v[3] + v[4]
    total = sum(v[:8])
    return total - idle, total


def own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def py_spy() -> str | None:
    here = Path(sys.executable).with_name("py-spy")
    return str(here) if here.exists() else shutil.which("py-spy")


def thread_names(pid: int) -> dict[int, str]:
    """OS thread id -> Python thread name, from ``py-spy dump`` (empty without py-spy)."""
    exe = py_spy()
    if exe is None:
        return {}
    try:
        out = subprocess.run([exe, "dump", "--pid", str(pid)], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return {}
    return {int(m.group(1)): m.group(2) for m in re.finditer(r'^Thread (\d+) \([^)]*\): "(.*)"', out, re.M)}


def thread_label(name: str) -> str:
    if name == "lab-sim":
        return "lab-sim"
    if "<lambda>" in name:
        return "viser loop"
    if name.startswith("ThreadPoolExecutor"):
        return "viser pool"
    return name or "?"


# --- the profile ---------------------------------------------------------------------------


def profile(pid: int, seconds: float, rate: int = 100) -> dict | None:
    """py-spy record --gil: where the GIL goes, by bucket, thread and function."""
    exe = py_spy()
    if exe is None:
        print("  (no py-spy: pip install py-spy for --profile)")
        return None
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "raw.txt"
        cmd = [exe, "record", "--pid", str(pid), "--duration", str(int(seconds)), "--rate", str(rate)]
        cmd += ["--format", "raw", "--threads", "--gil", "--nonblocking", "--nolineno", "--output", str(out)]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 60)
        if not out.exists():
            print(f"  (py-spy failed: {r.stderr.strip()[-300:]})")
            return None
        lines = out.read_text().splitlines()
    buckets: dict[str, int] = {}
    self_c: dict[str, int] = {}
    incl: dict[str, int] = {}
    threads: dict[str, int] = {}
    total = 0
    for line in lines:
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue
        c = int(count)
        frames = stack.split(";")
        head, frames = frames[0], frames[1:]
        tname = head.split(": ", 1)[1] if ": " in head else head
        total += c
        threads[tname] = threads.get(tname, 0) + c
        if frames:
            self_c[frames[-1]] = self_c.get(frames[-1], 0) + c
        for f in set(frames):
            incl[f] = incl.get(f, 0) + c
        buckets[bucket(tname, frames)] = buckets.get(bucket(tname, frames), 0) + c
    return {
        "samples": total,
        "expected": int(seconds * rate),
        "buckets": buckets,
        "threads": threads,
        "self": self_c,
        "incl": incl,
    }


def bucket(thread: str, frames: list[str]) -> str:
    """Which part of the server a GIL sample belongs to."""
    names = [f.split(" (", 1)[0] for f in frames]
    files = [f.rsplit("(", 1)[-1] for f in frames]
    if "SessionView.tick" in names:
        return "sim: SessionView.tick (Engine.advance)"
    if "SessionView.render" in names:
        k = names.index("SessionView.render")
        if any(f.startswith("viser/") for f in files[k + 1 :]):
            return "render: viser handle setters (queue messages)"
        return "render: lab + numpy (series, errors)"
    if "_message_producer" in names:
        deeper = names[names.index("_message_producer") + 1 :]
        if any("send" in n.lower() or "write" in n.lower() for n in deeper):
            return "viser loop: websocket send"
        return "viser loop: serialise (as_serializable_dict, msgpack, zstd)"
    if "_message_consumer" in names or "_handle_incoming_message" in names:
        return "viser loop: incoming messages"
    if thread_label(thread) == "viser loop":
        return "viser loop: asyncio / other"
    if thread == "lab-sim":
        return "lab-sim: loop / other"
    return f"{thread_label(thread)}: other"


def print_profile(p: dict, top: int = 18) -> None:
    s, e = p["samples"], max(p["expected"], 1)
    print(f"  GIL held in {s} of {e} samples ({100 * s / e:.0f} % of the time); shares of the GIL-holding samples:")
    for name, c in sorted(p["buckets"].items(), key=lambda kv: -kv[1]):
        print(f"    {100 * c / max(s, 1):5.1f} %  {name}")
    print(
        "  by thread: "
        + ", ".join(f"{k} {100 * v / max(s, 1):.0f} %" for k, v in sorted(p["threads"].items(), key=lambda kv: -kv[1]))
    )
    print(f"  top {top} functions by own time (self %, inclusive %):")
    for f, c in sorted(p["self"].items(), key=lambda kv: -kv[1])[:top]:
        print(f"    {100 * c / max(s, 1):5.1f} %  {100 * p['incl'].get(f, 0) / max(s, 1):5.1f} %  {f}")
    print(f"  top {top} by inclusive time:")
    skip = ("Thread.", "_bootstrap", "BaseEventLoop.run", "_run_once", "Handle._run", "run_until_complete", "_background_worker")
    rows = [(f, c) for f, c in p["incl"].items() if not any(k in f for k in skip)]
    for f, c in sorted(rows, key=lambda kv: -kv[1])[:top]:
        print(f"    {100 * c / max(s, 1):5.1f} %  {f}")


# --- one case ------------------------------------------------------------------------------


def wait_quiet(timeout_s: float, limit_pct: float = 30.0) -> None:
    """Wait (up to timeout_s) until the rest of the machine uses less than limit_pct of a core."""
    if timeout_s <= 0:
        return
    t_end = time.monotonic() + timeout_s
    while True:
        b0, t0 = machine_ticks()
        time.sleep(2.0)
        b1, t1 = machine_ticks()
        busy = 100.0 * os.cpu_count() * (b1 - b0) / max(t1 - t0, 1)
        if busy < limit_pct:
            return
        if time.monotonic() > t_end:
            print(f"  (the machine is still busy: {busy:.0f} % of a core used by other processes; measuring anyway)")
            return
        time.sleep(3.0)


def run_case(n: int, args: argparse.Namespace, modes: list[str]) -> dict:
    port = args.port or free_port()
    log = tempfile.NamedTemporaryFile("w+", prefix="bench_dashboard_", suffix=".log", delete=False)
    wait_quiet(args.wait_quiet)
    cmd = [sys.executable, "server.py", "--port", str(port), "--max-sessions", str(n + 2)]
    if args.gc_stats:
        cmd[1:1] = ["-c", GC_BOOT]
    result = None
    try:
        with server_process(cmd, log.name, args.server_dir) as proc:
            result = asyncio.run(drive(n, port, proc.pid, args, modes))
        return result
    finally:
        log.seek(0)
        text = log.read()
        if result is not None and args.gc_stats:
            result["gc"] = gc_summary(text, *result["window"])
        errors = [ln for ln in text.splitlines() if "Traceback" in ln or "Error" in ln]
        for line in [ln for ln in text.splitlines() if ln.startswith("lab: ") and "session" in ln][-2:]:
            print(f"  server: {line}")  # its 30 s summaries: display rate, a loop pass's time and drawing
        log.close()
        if errors:
            print(f"  server log {log.name}: {len(errors)} error lines, first: {errors[0][:200]}")
        else:
            os.unlink(log.name)


async def drive(n: int, port: int, pid: int, args: argparse.Namespace, modes: list[str]) -> dict:
    stop = asyncio.Event()
    clients = [PageClient(i, f"ws://127.0.0.1:{port}", modes[i % len(modes)]) for i in range(n)]
    tasks = []
    t_connect = time.perf_counter()
    for c in clients:  # students arrive one after the other; each waits for its page
        tasks.append(asyncio.create_task(c.run(stop)))
        t_end = time.perf_counter() + 60.0
        while not (c.started or c.full or c.closed) and time.perf_counter() < t_end:
            await asyncio.sleep(0.05)
    t_end = time.perf_counter() + 60.0
    while not all(c.mode_confirmed or c.full or c.closed for c in clients) and time.perf_counter() < t_end:
        await asyncio.sleep(0.05)
    t_all = time.perf_counter()
    names = thread_names(pid)
    await asyncio.sleep(args.warmup)

    samples = []  # (wall, server ticks, {tid: ticks}, rss MB, machine busy, machine total, own cpu s)

    def sample() -> None:
        samples.append(
            (time.perf_counter(), cpu_ticks(f"/proc/{pid}/stat"), thread_ticks(pid), rss_mb(pid), *machine_ticks(), own_cpu_s())
        )

    sample()
    w0 = samples[0][0]
    while time.perf_counter() < w0 + args.seconds:
        await asyncio.sleep(min(args.sample, w0 + args.seconds - time.perf_counter()))
        sample()
    w1 = samples[-1][0]
    prof = None
    if args.profile:
        print(f"  N={n}: py-spy record --gil for {args.profile_seconds:.0f} s ...", flush=True)
        prof = await asyncio.to_thread(profile, pid, args.profile_seconds)
    stop.set()
    for c in clients:
        if c.ws is not None:
            try:
                await c.ws.close()
            except Exception:
                pass
    await asyncio.gather(*tasks, return_exceptions=True)
    return summarise(n, clients, samples, names, w0, w1, t_all - t_connect, t_all, modes, prof)


def summarise(n, clients, samples, names, w0, w1, connect_s, t_all, modes, prof) -> dict:
    dur = w1 - w0
    ratios = [c.ratio(w0, w1) for c in clients]
    ok = [r for r in ratios if r is not None]
    worst = []
    for c in clients:
        k = w0
        while k + WINDOW_S <= w1 + 1e-9:
            r = c.ratio(k, k + WINDOW_S)
            if r is not None:
                worst.append(r)
            k += WINDOW_S
    hz = [sum(w0 <= t <= w1 for t in c.plot_updates) / dur for c in clients]
    lat = [[d for t, d in c.latencies if w0 <= t <= w1] for c in clients]
    all_lat = np.array([d for ls in lat for d in ls])
    per_session = [
        {
            "index": c.index,
            "mode": c.mode,
            "ratio": r,
            "plot_hz": h,
            "latency_ms": (1e3 * float(np.median(ls)), 1e3 * max(ls)) if ls else None,
            "probes": len(ls),
            "lost": c.probes_lost,
        }
        for c, r, h, ls in zip(clients, ratios, hz, lat)
    ]
    intervals = np.concatenate([np.diff([t for t in c.plot_updates if w0 <= t <= w1]) for c in clients] + [np.zeros(0)])
    jumps = sum(c.sim_jumps(w0, w1, STALL_S) for c in clients)
    a, b = samples[0], samples[-1]
    server_cpu = 100.0 * (b[1] - a[1]) / CLK_TCK / dur
    per_thread: dict[str, float] = {}
    for tid, ticks in b[2].items():
        label = thread_label(names.get(tid, f"tid {tid}")) if names else f"tid {tid}"
        d = 100.0 * (ticks - a[2].get(tid, 0)) / CLK_TCK / dur
        per_thread[label] = per_thread.get(label, 0.0) + d
    client_cpu = 100.0 * (b[6] - a[6]) / dur
    machine_cpu = 100.0 * os.cpu_count() * (b[4] - a[4]) / max(b[5] - a[5], 1)
    other_cpu = machine_cpu - server_cpu - client_cpu
    ts = np.array([s[0] for s in samples])
    rss = np.array([s[3] for s in samples])
    # the rest of the machine per sampling interval; "clean" intervals are those where it was quiet
    other = np.array(
        [
            100.0 * os.cpu_count() * (q[4] - p[4]) / max(q[5] - p[5], 1)
            - 100.0 * (q[1] - p[1]) / CLK_TCK / (q[0] - p[0])
            - 100.0 * (q[6] - p[6]) / (q[0] - p[0])
            for p, q in zip(samples[:-1], samples[1:])
        ]
    )
    clean = other < CLEAN_PCT
    clean_ratios = []
    if clean.any():
        for c in clients:
            if c.ratio(w0, w1) is None:
                continue
            w, pr = np.array(c.samples).T
            dp = np.interp(ts[1:], w, pr) - np.interp(ts[:-1], w, pr)
            clean_ratios.append(float(dp[clean].sum() / np.diff(ts)[clean].sum()))
    # the fit starts GROWTH_SKIP_S after the last session started, and not before every session has run
    # FULL_BUFFERS_S of simulated time (its record and display buffers full)
    fit_from = max([t_all + GROWTH_SKIP_S] + [c.full_at if c.full_at is not None else np.inf for c in clients])
    fit = ts >= fit_from
    growth = float(np.polyfit((ts[fit] - ts[fit][0]) / 60.0, rss[fit], 1)[0]) if fit.sum() >= 3 else float("nan")
    timeline = []
    if dur >= 120:
        for k in range(int(dur // 60)):
            m0, m1 = w0 + 60 * k, w0 + 60 * (k + 1)
            rs = [r for r in (c.ratio(m0, m1) for c in clients) if r is not None]
            i0, i1 = int(np.searchsorted(ts, m0)), min(int(np.searchsorted(ts, m1)), len(samples) - 1)
            cpu = 100.0 * (samples[i1][1] - samples[i0][1]) / CLK_TCK / max(ts[i1] - ts[i0], 1e-9)
            oth = float(other[i0:i1].mean()) if i1 > i0 else float("nan")
            timeline.append((k + 1, min(rs) if rs else None, statistics.median(rs) if rs else None, cpu, float(rss[i1]), oth))
    return {
        "n": n,
        "modes": ",".join(sorted(set(modes[i % len(modes)] for i in range(n)))),
        "sessions": sum(r is not None for r in ratios),
        "refused": sum(c.full for c in clients),
        "errors": [c.error for c in clients if c.error],
        "unconfirmed": sum(not c.mode_confirmed for c in clients),
        "resets": sum(c.resets for c in clients) - sum(c.mode != "torque_sine" for c in clients),
        "lost_track": sum(c.lost_track for c in clients),
        "connect_s": connect_s,
        "window_s": dur,
        "ratio_min": min(ok) if ok else None,
        "ratio_median": statistics.median(ok) if ok else None,
        "ratio_worst_5s": min(worst) if worst else None,
        "ratio_clean_min": min(clean_ratios) if clean_ratios else None,
        "ratio_clean_median": statistics.median(clean_ratios) if clean_ratios else None,
        "clean_s": float(np.diff(ts)[clean].sum()),
        "realtime": bool(ok) and len(ok) == n and min(ok) >= RT_OK,
        "plot_hz_median": statistics.median(hz) if hz else 0.0,
        "plot_hz_min": min(hz) if hz else 0.0,
        "gap_p99_ms": float(1e3 * np.percentile(intervals, 99)) if len(intervals) else None,
        "latency_ms": (
            (float(1e3 * np.median(all_lat)), float(1e3 * np.percentile(all_lat, 95)), float(1e3 * all_lat.max()), len(all_lat))
            if len(all_lat)
            else None
        ),
        "probes_lost": sum(c.probes_lost for c in clients),
        "per_session": per_session,
        "gap_max_ms": float(1e3 * intervals.max()) if len(intervals) else None,
        "sim_jumps": jumps,
        "rx_kb_s": sum(c.bytes for c in clients) / 1e3 / max(time.perf_counter() - t_all, 1e-9) / max(n, 1),
        "server_cpu": server_cpu,
        "threads": per_thread,
        "client_cpu": client_cpu,
        "other_cpu": other_cpu,
        "rss_start": float(rss[0]),
        "rss_end": float(rss[-1]),
        "rss_max": float(rss.max()),
        "rss_growth_mb_min": growth,
        "rss_fit_s": float(ts[fit][-1] - ts[fit][0]) if fit.sum() >= 3 else 0.0,
        "rss_fit_from_s": float(ts[fit][0] - w0) if fit.any() else None,
        "rss_fit_mb": (float(rss[fit][0]), float(rss[fit][-1])) if fit.any() else None,
        "timeline": timeline,
        "window": (w0, w1),
        "gc": None,
        "profile": prof,
    }


def fmt(v, spec: str = ".3f") -> str:
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def print_table(rows: list[dict]) -> None:
    print()
    print(f"CPU in % of one core (this machine has {os.cpu_count()}); sim/wall over the window, worst 5 s window of any session.")
    head = (
        f"{'N':>3} {'mode':<22} {'sim/wall min':>12} {'median':>7} {'worst 5s':>8} {'plot Hz':>11} {'RT':>3} "
        f"{'server CPU':>10} {'lab-sim':>7} {'viser':>6} {'clients':>7} {'other':>6} {'RSS MB':>13} {'MB/min':>7}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        th = r["threads"]
        sim = th.get("lab-sim")
        viser = sum(v for k, v in th.items() if k.startswith("viser")) if "lab-sim" in th else None
        print(
            f"{r['n']:>3} {r['modes']:<22} {fmt(r['ratio_min']):>12} {fmt(r['ratio_median']):>7} {fmt(r['ratio_worst_5s']):>8} "
            f"{r['plot_hz_median']:>5.1f}/{r['plot_hz_min']:<5.1f} {'yes' if r['realtime'] else 'NO':>3} "
            f"{r['server_cpu']:>9.0f}% {fmt(sim, '.0f'):>6}% {fmt(viser, '.0f'):>5}% "
            f"{r['client_cpu']:>6.0f}% {r['other_cpu']:>5.0f}% "
            f"{r['rss_start']:>6.0f}->{r['rss_end']:<6.0f} {fmt(r['rss_growth_mb_min'], '+.2f'):>7}"
        )
    for r in rows:
        notes = []
        if r["sessions"] < r["n"]:
            notes.append(f"only {r['sessions']} of {r['n']} sessions measured")
        if r["refused"]:
            notes.append(f"{r['refused']} refused (lab full)")
        if r["unconfirmed"]:
            notes.append(f"{r['unconfirmed']} mode switches unconfirmed")
        if r["resets"] > 0:
            notes.append(f"{r['resets']} session resets (divergence)")
        if r["lost_track"]:
            notes.append(f"{r['lost_track']} plot updates shared no row with the previous one (counted as one window)")
        if r["errors"]:
            notes.append(f"client errors: {r['errors'][:2]}")
        notes.append(
            f"sim/wall over the {r['clean_s']:.0f} s in which other processes used < {CLEAN_PCT:.0f} % of a core: "
            f"min {fmt(r['ratio_clean_min'])}, median {fmt(r['ratio_clean_median'])}"
        )
        notes.append(
            f"interval between plot updates p99 {fmt(r['gap_p99_ms'], '.0f')} ms, max {fmt(r['gap_max_ms'], '.0f')} ms; "
            f"{r['sim_jumps']} renders more than {1e3 * STALL_S:.0f} ms of sim time after the previous one"
        )
        notes.append(f"all connected in {r['connect_s']:.1f} s, window {r['window_s']:.0f} s, {r['rx_kb_s']:.0f} kB/s per page")
        if r["latency_ms"]:
            med, p95, mx, k = r["latency_ms"]
            notes.append(
                f"slider -> plot latency over {k} probes: median {med:.0f} ms, p95 {p95:.0f} ms, max {mx:.0f} ms"
                + (f" ({r['probes_lost']} probes never seen)" if r["probes_lost"] else "")
            )
        if r["rss_fit_mb"]:
            notes.append(
                f"RSS max {r['rss_max']:.0f} MB; growth fitted over {r['rss_fit_s']:.0f} s from {r['rss_fit_from_s']:.0f} s "
                f"into the window ({r['rss_fit_mb'][0]:.0f} -> {r['rss_fit_mb'][1]:.0f} MB)"
            )
        else:
            notes.append(f"RSS max {r['rss_max']:.0f} MB; too short for a growth fit (buffers still filling)")
        notes.append(
            "threads: " + ", ".join(f"{k} {v:.0f}%" for k, v in sorted(r["threads"].items(), key=lambda kv: -kv[1]) if v >= 0.5)
        )
        print(f"  N={r['n']}: " + "; ".join(notes))
        if r["other_cpu"] > 25:
            print(
                f"    WARNING: other processes used {r['other_cpu']:.0f} % of a core during this run; its figures are pessimistic"
            )
        if r.get("gc"):
            g = r["gc"]
            print(
                "    GC in the window: "
                + ", ".join(f"gen{k} {c} x (max {mx:.0f} ms, {tot / r['window_s']:.1f} ms/s)" for k, (c, mx, tot) in g.items())
            )
        if r["timeline"]:
            print("    minute  sim/wall min  median  server CPU  RSS MB  other CPU")
            for k, rmin, rmed, cpu, mb, oth in r["timeline"]:
                print(f"    {k:>6}  {fmt(rmin):>12}  {fmt(rmed):>6}  {cpu:>9.0f}%  {mb:>6.0f}  {oth:>8.0f}%")
        if r["per_session"]:
            print("    session  mode          sim/wall  plot Hz  latency median/max [ms]  probes")
            for p in r["per_session"]:
                lat = f"{p['latency_ms'][0]:.0f} / {p['latency_ms'][1]:.0f}" if p["latency_ms"] else "-"
                lost = f" ({p['lost']} lost)" if p["lost"] else ""
                print(
                    f"    {p['index']:>7}  {p['mode']:<12}  {fmt(p['ratio']):>8}  {p['plot_hz']:>7.1f}  {lat:>23}  "
                    f"{p['probes']:>3}{lost}"
                )
        if r["profile"]:
            print(f"  N={r['n']} profile (py-spy --gil):")
            print_profile(r["profile"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", default="1,5,10,12", help="comma-separated session counts (default 1,5,10,12)")
    ap.add_argument("--seconds", type=float, default=60.0, help="measurement window per N [s] (default 60)")
    ap.add_argument("--warmup", type=float, default=5.0, help="after the last session started, before measuring [s]")
    ap.add_argument("--sample", type=float, default=2.0, help="CPU / RSS sampling period [s]")
    ap.add_argument(
        "--mode",
        default="torque_sine",
        help="mode of the sessions, or a comma-separated list cycled over them (torque_sine, trajectory, hybrid_force, hold)",
    )
    ap.add_argument(
        "--mix",
        default=None,
        help="like --mode with short names cycled over the sessions: torque, trajectory, hybrid, hold "
        "(--sessions 30 --mix torque,trajectory,hybrid: 10 of each)",
    )
    ap.add_argument("--soak", type=float, default=None, metavar="SECONDS", help="one long run (600 for the 10-minute soak)")
    ap.add_argument("--soak-sessions", type=int, default=10, help="sessions in the soak (default 10)")
    ap.add_argument("--quick", action="store_true", help="smoke test: N=2 for 10 s")
    ap.add_argument("--profile", action="store_true", help="py-spy record --gil after each window, top functions")
    ap.add_argument("--profile-seconds", type=float, default=20.0)
    ap.add_argument("--gc-stats", action="store_true", help="time the server's garbage collections (a bootstrap, no code change)")
    ap.add_argument(
        "--wait-quiet", type=float, default=120.0, help="wait up to this long for other processes to go idle before each N [s]"
    )
    ap.add_argument("--port", type=int, default=0, help="server port (default: a free one)")
    ap.add_argument("--server-dir", default=str(REPO), help="where server.py is (default: this checkout)")
    ap.add_argument("--json", default=None, help="also write the results to this file")
    args = ap.parse_args(argv)
    if args.mix:
        bad = [m for m in args.mix.split(",") if m.strip() not in MIX]
        if bad:
            ap.error(f"--mix {args.mix}: each one of {', '.join(MIX)}")
        args.mode = ",".join(MIX[m.strip()] for m in args.mix.split(","))
    modes = [m.strip() for m in args.mode.split(",") if m.strip()]
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        ap.error(f"--mode {args.mode}: each one of {', '.join(MODES)}")
    if args.quick:
        counts, args.seconds, args.warmup = [2], 10.0, 2.0
    elif args.soak:
        counts, args.seconds = [args.soak_sessions], args.soak
    else:
        counts = [int(x) for x in args.sessions.split(",") if x.strip()]
    print(
        f"bench_dashboard: viser {VISER_VERSION}, {os.cpu_count()} CPUs, server {Path(args.server_dir) / 'server.py'}, "
        f"mode {args.mode}, {args.seconds:.0f} s per N"
    )
    rows = []
    for n in counts:
        t0 = time.perf_counter()
        r = run_case(n, args, modes)
        rows.append(r)
        print(
            f"  N={n}: sim/wall min {fmt(r['ratio_min'])} median {fmt(r['ratio_median'])}, server CPU {r['server_cpu']:.0f} %, "
            f"RSS {r['rss_end']:.0f} MB ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    print_table(rows)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
