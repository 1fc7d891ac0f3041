"""The teacher's page: every seat's lesson, step, objectives passed, tuning-challenge score and
sim/real-time ratio; a notice broadcast to all seats; the same mystery plant started on every
seat (lesson 5, so the class can compare diagnoses).

It is a small HTTP endpoint of its own (the standard library's ``http.server``, one thread) on
a port beside the dashboard's, not a viser page: a viser tab would take a seat with its own
simulations, and viser does not tell the server the address a tab opened, so a token in it
could not be checked. The token is drawn with :mod:`secrets` at start and printed only in the
teacher's terminal; every request without it gets 403.
"""

from __future__ import annotations

import html
import json
import re
import secrets
import threading
import time
from dataclasses import asdict
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlsplit

from lab.sim.mystery import SEEDS, draw_mystery, seed_among

SAMPLE_S = 2.0  #: how often each seat's simulated time is sampled for its sim/real ratio
MAX_NOTICE_CHARS = 500
#: the environment variable that gives a process its teacher's token (deploy/launch.py: one for all)
TEACHER_TOKEN_ENV = "LAB_TEACHER_TOKEN"


def valid_token(token: str) -> bool:
    """A token given by the environment: at least 16 URL-safe characters."""
    return re.fullmatch(r"[A-Za-z0-9_-]{16,}", token) is not None


class Teacher:
    """Serves ``/teacher?token=...`` for a :class:`~lab.dashboard.app.LabServer`'s seats."""

    def __init__(self, lab, host: str, port: int, token: str | None = None) -> None:
        self.lab = lab
        self.token = token or secrets.token_urlsafe(18)  #: deploy/launch.py gives its processes one token
        self._ratio: dict[int, float | None] = {}
        self._last: dict[int, tuple[float, float]] = {}
        self._running = True
        self._sending = threading.Lock()  #: one notice or mystery at a time (the HTTP server is threaded)
        self.sent: tuple[str, str] | None = None  #: the last thing sent and its answer ("" for a notice), confirmed on the page
        handler = type("Handler", (_Handler,), {"teacher": self})
        self.http = ThreadingHTTPServer((host, port), handler)
        self.http.daemon_threads = True
        self.port = self.http.server_address[1]
        self._threads = [
            threading.Thread(target=self.http.serve_forever, name="lab-teacher", daemon=True),
            threading.Thread(target=self._sample, name="lab-teacher-sample", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def url(self, host: str) -> str:
        return f"http://{host}:{self.port}/teacher?token={self.token}"

    def authorised(self, token: str | None) -> bool:
        return token is not None and secrets.compare_digest(token.encode(), self.token.encode())

    # --- what it shows ---------------------------------------------------------------------

    def _sample(self) -> None:
        """Each seat's simulated seconds per wall second over the last sample (a restart shows as -)."""
        while self._running:
            now = time.monotonic()
            for cid, view in self.lab.seats():
                t = view.engine.t
                if cid in self._last:
                    t0, w0 = self._last[cid]
                    self._ratio[cid] = (t - t0) / (now - w0) if t >= t0 and now > w0 else None
                self._last[cid] = (t, now)
            time.sleep(SAMPLE_S)

    def seats(self) -> list[dict]:
        out = []
        for cid, view in self.lab.seats():
            lp = view.lesson
            summary = lp.summary()
            scores = {}
            for r in lp.results:
                if r.passed and r.score is not None:
                    key = f"lesson {r.lesson}, {r.mode}"
                    scores[key] = min(scores.get(key, r.score), r.score)
            ratio = self._ratio.get(cid)
            out.append(
                {
                    "seat": view.seat,  # the number its tab shows
                    **summary,
                    "challenge": scores,
                    "mode": view.engine.settings.mode,
                    "sim_time_s": round(view.engine.t, 3),
                    "paused": view.paused,
                    "sim_real_ratio": None if ratio is None else round(ratio, 3),
                    "settings": asdict(view.engine.settings),
                    "last_checks": {
                        r.lesson: {"passed": r.passed, "feedback": r.feedback, "settings": r.settings} for r in lp.results
                    },
                }
            )
        return out

    def broadcast(self, text: str) -> int:
        """Show ``text`` on every seat; returns how many seats got it."""
        with self._sending:
            n, trouble = self._deliver("notice", text)
            self.sent = (f"{time.strftime('%H:%M:%S')}: notice sent to {_seats(n)}{trouble}: \u201c{text}\u201d", "")
        return n

    def start_mystery(self, seed: int) -> int:
        """The same hidden effect in every seat's plants, and in tabs that open later; returns the
        seats. It is the first seed from ``seed`` on that hides an effect lesson 5 can show
        (:func:`seed_among`): 0 would hide a delay."""
        effects = next((les.mystery_effects for les in self.lab.lessons if les.mystery_effects), ())
        used = seed_among(seed, effects) if effects else seed
        with self._sending:
            n, trouble = self._deliver("mystery", used)
            moved = "" if used == seed else f" (seed {seed} hides an effect lesson 5 cannot show, so the next that can)"
            said = f"{time.strftime('%H:%M:%S')}: mystery seed {used} started on {_seats(n)}{trouble}{moved}"
            self.sent = (said, draw_mystery(used).reveal())
        return n

    def stop_mystery(self) -> int:
        """End the class's mystery on the seats that run it (not a mystery a student started);
        tabs opened later get the plain plant; returns the seats."""
        with self._sending:
            n, trouble = self._deliver("end", None)
            self.sent = (f"{time.strftime('%H:%M:%S')}: the class's mystery plant ended on {_seats(n)}{trouble}", "")
        return n

    def _deliver(self, what: str, value) -> tuple[int, str]:
        """Deliver a notice ("notice", its text), a mystery ("mystery", its seed) or its end ("end")
        to this process's seats: (how many seats, "" or what went wrong)."""
        views = [view for _, view in self.lab.seats()]
        if what == "notice":
            for view in views:
                view.notice(value)
            return len(views), ""
        old, self.lab.class_mystery = self.lab.class_mystery, value  # a tab connecting now reads it (LabServer._connect)
        if what == "end":
            views = [view for view in views if old is not None and view.engine.settings.mystery_seed == old]
        for view in views:
            view.start_mystery(-1 if value is None else value)
        return len(views), ""

    def page(self) -> str:
        e = html.escape
        rows = []
        for s in self.seats():
            challenge = "; ".join(f"{k}: {v:g} change(s)" for k, v in s["challenge"].items()) or "-"
            ratio = "-" if s["sim_real_ratio"] is None else f"{s['sim_real_ratio']:.2f}"
            rows.append(
                f"<tr><td>{s['seat']}</td><td>{e(s['lesson'])}</td><td>{e(s['step'])}</td>"
                f"<td>{', '.join(map(str, s['passed'])) or '-'}</td><td>{e(challenge)}</td><td>{e(s['mode'])}"
                f"{' (paused)' if s['paused'] else ''}</td><td>{ratio}</td></tr>"
            )
        body = "".join(rows) or '<tr><td colspan="7">No seat taken.</td></tr>'
        token = e(self.token)
        sent = ""
        if self.sent is not None:
            said, answer = self.sent
            partly = "no answer from" in said  # a process of the class did not answer (deploy/launch.py)
            colour, done = ("#fbe3c4", "Partly done") if partly else ("#e6f4e6", "Done")
            sent = f'<p id="sent" role="status" style="background:{colour};padding:.4em">{done}, {e(said)}.</p>'
            if answer:
                why = "for you: a seat shows it only when its student presses Reveal"
                sent += f"<details><summary>The answer ({why})</summary>{e(answer)}</details>"
        return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>pneumatic-lab: teacher</title>
<style>body{{font-family:sans-serif;margin:2em}} table{{border-collapse:collapse}}
td,th{{border:1px solid #bbb;padding:.25em .7em;text-align:left}}</style></head><body>
<h1>pneumatic-lab: the class</h1>
{sent}<p>{len(rows)} seat(s) of {self.lab.max_sessions}. Refreshes every 5 s.</p>
<table id="seats"><tr><th>seat</th><th>lesson</th><th>step</th><th>objectives passed</th>
<th>tuning challenge (fewest changes)</th><th>experiment</th><th>sim / real time</th></tr>{body}</table>
<h2>Notice to every seat</h2>
<form method="post" action="/teacher/notice"><input type="hidden" name="token" value="{token}">
<input name="message" size="60" maxlength="{MAX_NOTICE_CHARS}" placeholder="e.g. Five minutes left: download your lab report">
<button type="submit">Send to all seats</button></form>
<h2>Lesson 5: the same mystery plant on every seat</h2>
<form method="post" action="/teacher/mystery"><input type="hidden" name="token" value="{token}">
<input name="seed" type="number" min="0" max="2147483646" required placeholder="a seed">
<button type="submit">Start it on all seats</button></form>
<p>Tabs that open (or reload) later get it too, until you end it.</p>
<form method="post" action="/teacher/mystery"><input type="hidden" name="token" value="{token}">
<input type="hidden" name="seed" value="end"><button type="submit">End the mystery on all seats</button></form>
<script>/* refresh the list every 5 s, unless the teacher is typing a notice or a seed or reading what was sent */
setInterval(() => {{ if (!Array.from(document.querySelectorAll("input:not([type=hidden])")).some(i => i.value)
  && document.activeElement.tagName !== "INPUT" && !document.querySelector("details[open]"))
  location.reload(); }}, 5000);</script>
</body></html>
"""

    def stop(self) -> None:
        self._running = False
        self.http.shutdown()
        self.http.server_close()


def _seats(n: int) -> str:
    return f"{n} seat{'' if n == 1 else 's'}"


class _Handler(BaseHTTPRequestHandler):
    teacher: Teacher

    def log_message(self, format, *args) -> None:  # noqa: A002 - the base class's name
        pass  # the teacher's terminal shows the dashboard's own log, not every refresh

    def _send(self, code: int, body: str, kind: str = "text/html; charset=utf-8", headers: dict | None = None) -> None:
        data = body.encode()
        try:
            self.send_response(code)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            for k, v in (headers or {}).items():
                self.send_header(k, v)
            self.end_headers()
            self.wfile.write(data)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the asker gave up (a class page's timeout): what it asked for was done

    def _refuse(self) -> None:
        self._send(403, "<p>Wrong or missing teacher token.</p>")

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        url = urlsplit(self.path)
        token = parse_qs(url.query).get("token", [None])[0]
        if url.path not in ("/teacher", "/teacher/seats.json"):
            return self._send(404, "<p>Not found.</p>")
        if not self.teacher.authorised(token):
            return self._refuse()
        if url.path == "/teacher/seats.json":
            return self._send(200, json.dumps(self.teacher.seats()), "application/json")
        self._send(200, self.teacher.page())

    def do_POST(self) -> None:  # noqa: N802
        path = urlsplit(self.path).path
        if path not in ("/teacher/notice", "/teacher/mystery"):
            return self._send(404, "<p>Not found.</p>")
        try:
            n = min(int(self.headers.get("Content-Length") or 0), 10_000)
        except ValueError:
            return self._send(400, "<p>Bad Content-Length.</p>")
        form = parse_qs(self.rfile.read(n).decode("utf-8", "replace"))
        token = form.get("token", [None])[0]
        if not self.teacher.authorised(token):
            return self._refuse()
        if path == "/teacher/notice":
            message = form.get("message", [""])[0].strip()[:MAX_NOTICE_CHARS]
            if message:
                self.teacher.broadcast(message)
        else:
            seed = form.get("seed", [""])[0].strip()
            if seed == "end":
                self.teacher.stop_mystery()
            elif not (seed.isdigit() and int(seed) < SEEDS):
                return self._send(400, f"<p>seed {html.escape(seed)!r}: a whole number 0..2147483646.</p>")
            else:
                self.teacher.start_mystery(int(seed))
        self._send(303, "", headers={"Location": f"/teacher?token={token}"})
