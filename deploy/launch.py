"""Run the lab for a class: N ``server.py`` processes on consecutive ports and nginx in front.

    python deploy/launch.py --processes 3 --port 8080                 # one machine, one address
    python deploy/launch.py --processes 3 --no-nginx --host 0.0.0.0   # an extra machine's processes
    python deploy/launch.py --processes 3 --remote 10.0.0.12:8101-8103 --port 8080   # and the front

Every process is ``python server.py --host HOST --port P --max-sessions M`` (P = --backend-port,
+1, ...); nginx runs as the calling user from a generated config (deploy/nginx.conf.template)
in ``--prefix`` (default: a temporary directory), listens on --port and spreads new tabs over
the processes with fewest open tabs (least connections; websockets proxied). Each process's
output is echoed with its address in front; Ctrl-C (or SIGTERM) stops everything. Arguments
after ``--`` go to every server.py (e.g. ``-- --summary-every 10``).

The processes' seats are numbered apart (1-30, 31-60, ... from ``--first-seat``) and share one
teacher's token; the launcher serves one teacher's page for all of them (:class:`ClassTeacher`:
every seat's row, a notice or a mystery sent to every process), its link printed once.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))
from lab.dashboard.app import network_address  # noqa: E402  (deploy/ is scripts, not a package)
from lab.dashboard.teacher import TEACHER_TOKEN_ENV, Teacher, valid_token  # noqa: E402
from lab.lessons import discover_lessons  # noqa: E402

TEMPLATE = HERE / "nginx.conf.template"
NGINX_CANDIDATES = ("nginx", "/usr/sbin/nginx")
MAX_RESTARTS = 5  #: a server.py that exits is started again this many times before the launcher gives up


def find_nginx(given: str | None = None) -> str | None:
    for name in (given,) if given else NGINX_CANDIDATES:
        path = shutil.which(name) or (name if os.access(name, os.X_OK) else None)
        if path:
            return path
    return None


def parse_remote(spec: str) -> list[str]:
    """``HOST:PORT`` or ``HOST:FIRST-LAST`` -> ["HOST:PORT", ...]."""
    host, sep, ports = spec.rpartition(":")
    try:
        first, _, last = ports.partition("-")
        lo, hi = int(first), int(last or first)
    except ValueError:
        lo = hi = -1
    if not sep or not host or not 1 <= lo <= hi <= 65535:
        raise ValueError(f"--remote {spec}: expected HOST:PORT or HOST:FIRST-LAST")
    return [f"{host}:{p}" for p in range(lo, hi + 1)]


def render_config(listen: str, upstreams: list[str], prefix: Path) -> str:
    """The nginx config for ``upstreams`` ("host:port") behind ``listen``, writing under ``prefix``."""
    if not upstreams:
        raise ValueError("no server.py process to put behind nginx")
    lines = "\n".join(f"        server {u} max_fails=1 fail_timeout=5s;" for u in upstreams)
    text = TEMPLATE.read_text()
    for key, value in (("@@UPSTREAMS@@", lines), ("@@LISTEN@@", listen), ("@@PREFIX@@", str(prefix))):
        text = text.replace(key, value)
    return text


def wait_http(url: str, proc: subprocess.Popen | None, timeout_s: float, what: str) -> None:
    """Until ``url`` answers 200 (an HTTP GET: a bare TCP probe makes the websocket server log errors)."""
    t_end = time.monotonic() + timeout_s
    while True:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"{what} exited with status {proc.returncode}")
        try:
            with urllib.request.urlopen(url, timeout=2.0) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        if time.monotonic() > t_end:
            raise RuntimeError(f"{what} did not answer on {url} within {timeout_s:.0f} s")
        time.sleep(0.2)


def _echo(proc: subprocess.Popen, tag: str) -> None:
    for line in proc.stdout:
        sys.stdout.write(f"[{tag}] {line}")
        sys.stdout.flush()


class Cluster:
    """The processes this launcher started; ``stop()`` ends them, nginx last."""

    def __init__(self) -> None:
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, tag: str, cmd: list[str], **kw) -> subprocess.Popen:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True, **kw)
        self.procs.append((tag, proc))
        threading.Thread(target=_echo, args=(proc, tag), daemon=True).start()
        return proc

    def stop(self) -> None:
        for _, p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
        for _, p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)


class ClassTeacher(Teacher):
    """One teacher's page for several processes (``backends``: their teacher ports' base URLs,
    one token): the rows are every process's seats, a notice or mystery goes to each process
    (all at once; a process that does not answer is named on the page)."""

    def __init__(self, backends: dict[str, str], token: str, host: str, port: int, seats: int) -> None:
        #: backends: each process's name ("127.0.0.1:8101") -> its teacher port's base URL
        self.names, self.backends = list(backends), list(backends.values())
        self._pool = ThreadPoolExecutor(max_workers=max(len(backends), 1))
        self._class_seed: int | None = None
        super().__init__(SimpleNamespace(seats=list, max_sessions=seats, lessons=discover_lessons()), host, port, token)

    def _ask(self, backend: str, path: str, form: dict | None = None):
        """A GET of one process's seats (or, with ``form``, a POST to it); None if it does not answer."""
        query = urllib.parse.urlencode({"token": self.token, **(form or {})})
        try:
            if form is None:
                with urllib.request.urlopen(f"{backend}{path}?{query}", timeout=3.0) as r:
                    return json.loads(r.read())
            with urllib.request.urlopen(urllib.request.Request(f"{backend}{path}", data=query.encode()), timeout=5.0):
                return True
        except (OSError, ValueError):
            return None

    def _all(self, path: str, form: dict | None = None) -> list:
        """Every backend's answer to the same request, asked at once (None where it did not answer)."""
        return list(self._pool.map(lambda b: self._ask(b, path, form), self.backends))

    def seats(self) -> list[dict]:
        rows = [row for answer in self._all("/teacher/seats.json") for row in (answer or [])]
        return sorted(rows, key=lambda row: row["seat"])

    def _deliver(self, what: str, value) -> tuple[int, str]:
        old = self._class_seed
        if what != "notice":
            self._class_seed = value  # None for "end"
        seats = self._all("/teacher/seats.json")
        form = {"message": value} if what == "notice" else {"seed": str(value) if what == "mystery" else "end"}
        done = self._all(f"/teacher/{'notice' if what == 'notice' else 'mystery'}", form)
        n, lost = 0, []
        for name, rows, ok in zip(self.names, seats, done):
            if rows is None or not ok:
                lost.append(name)
            elif what == "end":
                n += sum(1 for r in rows if old is not None and r["settings"].get("mystery_seed") == old)
            else:
                n += len(rows)
        return n, f" (no answer from {', '.join(lost)}: its seats got nothing)" if lost else ""

    def stop(self) -> None:
        super().stop()
        self._pool.shutdown(wait=False)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    extra: list[str] = []
    if "--" in argv:
        k = argv.index("--")
        argv, extra = argv[:k], argv[k + 1 :]
    ap = argparse.ArgumentParser(prog="python deploy/launch.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--processes", type=int, default=2, help="server.py processes on this machine (default 2)")
    ap.add_argument("--backend-port", type=int, default=8101, help="the first process's port; the others follow (default 8101)")
    ap.add_argument(
        "--host", default="127.0.0.1", help="address the processes bind (0.0.0.0 when another machine's nginx uses them)"
    )
    ap.add_argument("--max-sessions", type=int, default=30, help="seats per process (default 30, as server.py)")
    ap.add_argument("--port", default="8080", help="nginx's listen address: PORT or ADDRESS:PORT (default 8080)")
    ap.add_argument("--remote", action="append", default=[], metavar="HOST:PORT[-LAST]", help="processes on other machines")
    ap.add_argument("--no-nginx", action="store_true", help="only the processes (for a machine behind another's nginx)")
    ap.add_argument("--prefix", default=None, help="nginx's directory (config, logs, temp files); default: a new temp dir")
    ap.add_argument("--nginx", default=None, help="the nginx binary (default: nginx on PATH, else /usr/sbin/nginx)")
    ap.add_argument("--first-seat", type=int, default=1, help="the first process's first seat (another machine's: e.g. 61)")
    ap.add_argument("--teacher-port", type=int, default=0, help="port of the class's teacher page (default 0: a free port)")
    args = ap.parse_args(argv)
    if args.first_seat < 1:
        ap.error(f"--first-seat {args.first_seat}: must be at least 1")
    if not 0 <= args.teacher_port <= 65535:
        ap.error(f"--teacher-port {args.teacher_port}: must be 0..65535")
    given = os.environ.get(TEACHER_TOKEN_ENV)
    if given and not valid_token(given):
        ap.error(f"{TEACHER_TOKEN_ENV}: at least 16 letters, digits, '-' or '_'")
    if args.processes < 0 or (args.processes == 0 and not args.remote):
        ap.error(f"--processes {args.processes}: at least 1 (or 0 with --remote)")
    if not 1 <= args.backend_port <= 65535 - max(args.processes - 1, 0):
        ap.error(f"--backend-port {args.backend_port}: the ports {args.backend_port}.. must lie in 1..65535")
    try:
        remotes = [u for spec in args.remote for u in parse_remote(spec)]
    except ValueError as e:
        ap.error(str(e))
    nginx = None if args.no_nginx else find_nginx(args.nginx)
    if not args.no_nginx and nginx is None:
        ap.error("nginx not found (Debian: apt-get install nginx); --nginx PATH to give it")

    cluster = Cluster()
    signal.signal(signal.SIGTERM, _interrupt)
    token = os.environ.get(TEACHER_TOKEN_ENV) or secrets.token_urlsafe(18)
    teacher = None
    try:
        local, teacher_ports, commands = [], [], {}
        for k in range(args.processes):
            port, teacher_ports = args.backend_port + k, [*teacher_ports, _free_port()]
            cmd = [sys.executable, "-u", str(REPO / "server.py"), "--host", args.host, "--port", str(port)]
            cmd += ["--max-sessions", str(args.max_sessions), "--first-seat", str(args.first_seat + k * args.max_sessions)]
            cmd += ["--teacher-port", str(teacher_ports[-1]), *extra]
            tag = f"{args.host}:{port}"
            commands[tag] = cmd
            local.append((tag, cluster.start(tag, cmd, cwd=REPO, env={**os.environ, TEACHER_TOKEN_ENV: token})))
        near = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
        for tag, proc in local:
            wait_http(f"http://{near}:{tag.rsplit(':', 1)[1]}/", proc, 120.0, f"server.py on {tag}")
        upstreams = [f"{near}:{t.rsplit(':', 1)[1]}" for t, _ in local] + remotes
        listen = args.port if ":" in args.port else f"127.0.0.1:{args.port}"
        # the teacher's page listens where the class does: on the network when nginx or the processes do
        on_network = "0.0.0.0" in (args.host, listen.rsplit(":", 1)[0] if nginx is not None else "")
        if local:
            backends = {tag: f"http://{near}:{p}" for (tag, _), p in zip(local, teacher_ports)}
            teacher_host = "0.0.0.0" if on_network else args.host
            teacher = ClassTeacher(backends, token, teacher_host, args.teacher_port, args.processes * args.max_sessions)
        if nginx is not None:
            prefix = Path(args.prefix) if args.prefix else Path(tempfile.mkdtemp(prefix="pneumatic-lab-nginx-"))
            (prefix / "tmp").mkdir(parents=True, exist_ok=True)
            conf = prefix / "nginx.conf"
            conf.write_text(render_config(args.port, upstreams, prefix.resolve()))
            check = subprocess.run(
                [nginx, "-t", "-q", "-p", str(prefix), "-c", str(conf), "-e", str(prefix / "error.log")],
                capture_output=True,
                text=True,
            )
            if check.returncode != 0:
                raise RuntimeError(f"nginx rejects {conf}: {check.stderr.strip()}")
            front = cluster.start(
                "nginx", [nginx, "-p", str(prefix), "-c", str(conf), "-e", str(prefix / "error.log"), "-g", "daemon off;"]
            )
            wait_http(f"http://{listen}/", front, 30.0, "nginx")
            shown = listen.replace("0.0.0.0", network_address()).replace("127.0.0.1", "localhost")
            print(
                f"pneumatic-lab for a class at http://{shown} : nginx ({conf}) in front of "
                f"{len(upstreams)} processes ({', '.join(upstreams)}), {args.max_sessions} seats each; Ctrl-C stops it",
                flush=True,
            )
        else:
            print(f"pneumatic-lab processes ready: {', '.join(upstreams)}; Ctrl-C stops them", flush=True)
        if teacher is not None:
            where = network_address() if on_network else {"127.0.0.1": "localhost"}.get(args.host, args.host)
            print(f"teacher's page for its {len(local)} processes (keep this link to yourself): {teacher.url(where)}", flush=True)
        restarts = dict.fromkeys(commands, 0)
        while True:
            time.sleep(0.5)
            for k, (tag, p) in enumerate(cluster.procs):
                if p.poll() is None:
                    continue
                if tag not in commands or restarts[tag] >= MAX_RESTARTS:  # nginx itself, or a process that keeps dying
                    print(f"stopping: {tag} exited (status {p.returncode})", file=sys.stderr, flush=True)
                    return 1
                restarts[tag] += 1
                print(
                    f"[{tag}] exited (status {p.returncode}): restarting it ({restarts[tag]} of {MAX_RESTARTS}); "
                    "its students' tabs reconnect to a fresh session, the class goes on",
                    file=sys.stderr,
                    flush=True,
                )
                cluster.procs.pop(k)
                cluster.start(tag, commands[tag], cwd=REPO, env={**os.environ, TEACHER_TOKEN_ENV: token})
                break
    except KeyboardInterrupt:
        return 0
    except (RuntimeError, OSError) as e:  # OSError: e.g. the teacher's port is taken
        print(f"deploy/launch.py: {e}", file=sys.stderr, flush=True)
        return 1
    finally:
        if teacher is not None:
            teacher.stop()
        cluster.stop()


if __name__ == "__main__":
    sys.exit(main())
