"""deploy/: nginx in front of two server.py processes, as deploy/launch.py runs them.

Two pages opened on the one address land on different processes (least connections; each
process's summary line counts its own sessions), both receive their live page through nginx's
websocket proxying, and they are isolated: a mode switched on one page shows on that page and its
process only. Skipped only where nginx is missing (.ci/run installs Debian's package).
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

try:
    from tests.page_client import PageClient
except ImportError:  # run from inside tests/
    from page_client import PageClient

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "deploy"))
import launch  # noqa: E402  (deploy/ is scripts, not a package)

NGINX = launch.find_nginx()
pytestmark = pytest.mark.skipif(NGINX is None, reason="nginx is not installed (Debian: apt-get install nginx)")
SUMMARY = re.compile(r"^\[(?P<backend>[\d.]+:\d+)\] lab: (?P<n>\d+) sessions?(?: \((?P<modes>[^)]*)\))?")


def _free_ports(n: int) -> list[int]:
    """n free ports, consecutive (launch.py puts the processes on consecutive ports)."""
    for _ in range(100):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + n > 65535:
            continue
        try:
            socks = []
            for p in range(base, base + n):
                t = socket.socket()
                socks.append(t)
                t.bind(("127.0.0.1", p))
        except OSError:
            continue
        finally:
            for t in socks:
                t.close()
        return list(range(base, base + n))
    raise RuntimeError("no consecutive free ports")


class Launched:
    """deploy/launch.py as a subprocess; its output collected line by line."""

    def __init__(self, tmp: Path) -> None:
        front, b1, b2 = _free_ports(1) + _free_ports(2)
        self.front, self.backends = front, (f"127.0.0.1:{b1}", f"127.0.0.1:{b2}")
        cmd = [sys.executable, "-u", str(REPO / "deploy" / "launch.py"), "--processes", "2", "--backend-port", str(b1)]
        cmd += ["--port", str(front), "--prefix", str(tmp / "nginx"), "--max-sessions", "3", "--", "--summary-every", "1"]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp)
        self.lines: list[str] = []
        self._lock = threading.Lock()
        threading.Thread(target=self._read, daemon=True).start()
        self.wait_line(lambda ln: "pneumatic-lab for a class at" in ln, 180.0, "the launcher's ready line")

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append(line.rstrip("\n"))

    def wait_line(self, predicate, timeout_s: float, what: str, after: int = 0) -> str:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            with self._lock:
                for ln in self.lines[after:]:
                    if predicate(ln):
                        return ln
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        raise AssertionError(f"no {what} in the launcher's output:\n" + "\n".join(self.lines[-40:]))

    def summaries(self, after: int) -> dict[str, tuple[int, str]]:
        """The newest summary of each backend after line ``after``: (sessions, modes)."""
        out = {}
        with self._lock:
            for ln in self.lines[after:]:
                if m := SUMMARY.match(ln):
                    out[m["backend"]] = (int(m["n"]), m["modes"] or "")
        return out

    def settled(self, predicate, timeout_s: float = 30.0) -> dict[str, tuple[int, str]]:
        """The backends' newest summaries once every backend has printed one since now and
        ``predicate(summaries)`` holds (or the timeout passed: the caller asserts)."""
        mark = len(self.lines)
        t_end = time.monotonic() + timeout_s
        while True:
            got = self.summaries(mark)
            if (set(got) == set(self.backends) and predicate(got)) or time.monotonic() > t_end:
                return got
            time.sleep(0.2)

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(timeout=10)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _pid_of(args: list[str]) -> int:
    """The pid of the server.py whose command line contains ``args`` in a row (read from /proc)."""
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            parts = [a.decode() for a in cmdline.read_bytes().split(b"\0")]
        except OSError:
            continue
        if any(parts[k : k + len(args)] == args for k in range(len(parts))) and any(a.endswith("server.py") for a in parts):
            return int(cmdline.parent.name)
    raise AssertionError(f"no process runs {' '.join(args)}")


def _wait(predicate, timeout_s: float, what: str):
    t_end = time.monotonic() + timeout_s
    while not (v := predicate()):
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.1)
    return v


def test_the_config_template_fills_in_and_nginx_accepts_it(tmp_path):
    conf = launch.render_config("127.0.0.1:18080", ["127.0.0.1:18101", "10.0.0.12:8101"], tmp_path)
    assert "@@" not in conf and "least_conn;" in conf and "proxy_set_header Upgrade $http_upgrade;" in conf
    assert "server 127.0.0.1:18101 " in conf and "server 10.0.0.12:8101 " in conf
    (tmp_path / "tmp").mkdir()
    (tmp_path / "nginx.conf").write_text(conf)
    r = subprocess.run(
        [NGINX, "-t", "-p", str(tmp_path), "-c", str(tmp_path / "nginx.conf"), "-e", str(tmp_path / "error.log")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert launch.parse_remote("10.0.0.12:8101-8103") == ["10.0.0.12:8101", "10.0.0.12:8102", "10.0.0.12:8103"]
    for bad in ("10.0.0.12", "10.0.0.12:x", ":8101", "h:9-3", "h:70000"):
        with pytest.raises(ValueError, match="--remote"):
            launch.parse_remote(bad)


def test_two_pages_land_on_different_processes_isolated(tmp_path):
    cluster = Launched(tmp_path)
    pages: list[PageClient] = []
    try:
        url = f"http://127.0.0.1:{cluster.front}"
        with urllib.request.urlopen(url, timeout=10) as r:  # the page itself comes through the proxy
            assert r.status == 200 and b"<html" in r.read().lower()
        for _ in range(2):  # students arrive one after the other
            mark = len(cluster.lines)
            pages.append(PageClient(f"ws://127.0.0.1:{cluster.front}"))
            _wait(lambda p=pages[-1]: p.uuid_of("GuiDropdownMessage", label="Experiment"), 60.0, "the page's controls")
            cluster.wait_line(lambda ln: SUMMARY.match(ln) and " 0 sessions" not in ln, 30.0, "a summary with a session", mark)
        # each process holds exactly one of the two sessions
        counts = cluster.settled(lambda got: sorted(n for n, _ in got.values()) == [1, 1])
        assert set(counts) == set(cluster.backends), counts
        assert [n for n, _ in counts.values()] == [1, 1], counts
        # one teacher's page for the class: both seats, numbered apart (1.., 4..), a notice reaches both
        line = cluster.wait_line(lambda ln: ln.startswith("teacher's page for its 2 processes"), 10.0, "the teacher's link")
        teacher_url = line.rsplit(" ", 1)[1].replace("localhost", "127.0.0.1")
        with urllib.request.urlopen(teacher_url, timeout=20) as r:
            assert re.findall(r"<tr><td>(\d+)</td>", r.read().decode()) == ["1", "4"]
        token = teacher_url.split("token=")[1]
        form = urllib.parse.urlencode({"token": token, "message": "Five minutes left"}).encode()
        with urllib.request.urlopen(urllib.request.Request(teacher_url.split("?")[0] + "/notice", data=form), timeout=20) as r:
            assert "notice sent to 2 seats" in r.read().decode()  # the page it comes back to says so
        for p in pages:
            _wait(
                lambda p=p: any(m["props"]["title"] == "From the teacher" for m in p.messages("NotificationShowMessage")),
                20.0,
                "the teacher's notice on every page",
            )
        # both pages run: their status lines advance, through the proxied websockets
        for p in pages:
            _wait(lambda p=p: len({t for _, t in p.markdown_updates() if "× real time" in t}) >= 3, 30.0, "a live status line")
        # page 0 switches to the trajectory: its process shows it, the other process and page do not
        a, b = pages
        dropdown = a.uuid_of("GuiDropdownMessage", label="Experiment")
        options = next(m for m in a.messages("GuiDropdownMessage") if m["uuid"] == dropdown)["props"]["options"]
        n_b = len(b.messages())
        a.set_value(dropdown, next(o for o in options if o.lower().startswith("five-pose")))
        track = a.uuid_of("GuiUplotMessage", title="Joint tracking error [deg]")
        _wait(
            lambda: any(m["uuid"] == track and m["updates"].get("visible") is True for m in a.messages("GuiUpdateMessage")),
            20.0,
            "page 0's trajectory plot to show",
        )
        both = ["torque_sine 1", "trajectory 1"]
        counts = cluster.settled(lambda got: sorted(modes for _, modes in got.values()) == both)
        assert sorted(modes for _, modes in counts.values()) == both, counts
        track_b = b.uuid_of("GuiUplotMessage", title="Joint tracking error [deg]")
        later = b.messages()[n_b:]
        assert len(later) > 10  # page 1 kept receiving its frames ...
        assert not any(m.get("uuid") == track_b and m["updates"].get("visible") for m in later if m["type"] == "GuiUpdateMessage")
        torque_b = b.uuid_of("GuiUplotMessage", title="Torque [N·m]: nonlinear (17) vs proportional")
        assert None not in (track, track_b, torque_b), "a plot title changed: the test must follow the page"
        assert any(m.get("uuid") == torque_b and "data" in m["updates"] for m in later if m["type"] == "GuiUpdateMessage")
        # a process that dies is started again (the class goes on); the launcher says so
        name = cluster.backends[1]
        mark = len(cluster.lines)
        os.kill(_pid_of(["--host", "127.0.0.1", "--port", name.rsplit(":", 1)[1]]), signal.SIGKILL)
        cluster.wait_line(lambda ln: ln.startswith(f"[{name}] exited") and "restarting it" in ln, 20.0, "the restart", mark)
        cluster.wait_line(lambda ln: ln.startswith(f"[{name}] lab: compiled core ready"), 120.0, "the process back", mark)
        assert cluster.proc.poll() is None
    finally:
        for p in pages:
            p.close()
        pids = (
            [int(m) for m in re.findall(r"(\d+)", open(tmp_path / "nginx" / "nginx.pid").read())]
            if (tmp_path / "nginx" / "nginx.pid").exists()
            else []
        )
        status = cluster.stop()
    assert status == 0, "\n".join(cluster.lines[-30:])
    # everything it started has stopped: nginx (its pid file's master) and the ports
    assert not any(_pid_alive(p) for p in pids), pids
    for port in (cluster.front, *(int(b.rsplit(":", 1)[1]) for b in cluster.backends)):
        with socket.socket() as s:
            assert s.connect_ex(("127.0.0.1", port)) != 0, f"port {port} still open"
