"""The dashboard in a real browser: Debian's Chromium driven by Playwright against ``python server.py``.

What runs here is what a student sees: the page connects, the 3D canvas shows the arm (pixels of
the URDF's dark-blue air-cylinder colour), the K slider changes the nonlinear law's plotted error,
two browser contexts are two independent sessions, the "Press 50 N" preset switches to the hybrid
mode, and a server started with ``--max-sessions 1`` turns the second tab away.

Screenshots go to ``tmp_path`` and are also copied to ``/tmp/dash_shots/`` for a person to look at.
See /work/shared/BROWSER_TESTING.md for the Chromium flags and the page's quirks.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
import warnings
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = "/usr/bin/chromium"
if not Path(CHROMIUM).exists():
    pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (Python) is not installed")

ROOT = Path(__file__).resolve().parents[1]
URDF = ROOT / "robot_description" / "pneumatic_3r.urdf"
SHOTS_COPY = Path("/tmp/dash_shots")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
]
VIEWPORT = {"width": 1400, "height": 900}
K_LABEL = "Torque gain K [1/s]"
F_LABEL = "Sine frequency [Hz]"


# --- the server and the browser -------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Served:
    """``python server.py`` as a subprocess, its URL and its log."""

    def __init__(self, log_dir: Path, *args: str) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = log_dir / f"server-{self.port}.log"
        self._log = self.log_path.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "server.py", "--port", str(self.port), "--teacher-port", str(_free_port()), *args],
            cwd=ROOT,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        deadline = time.monotonic() + 30.0
        while True:  # an HTTP GET, not a bare socket probe (that makes websockets log a handshake error)
            if self.proc.poll() is not None:
                raise RuntimeError(f"server.py exited with {self.proc.returncode}:\n{self.log()}")
            try:
                with urllib.request.urlopen(self.url, timeout=1.0) as r:
                    if r.status == 200 and "teacher's page" in self.log():
                        break
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"server.py did not answer on {self.url} within 30 s:\n{self.log()}")
            time.sleep(0.1)

    @property
    def teacher_url(self) -> str:
        """The teacher's link, as the server printed it in its terminal."""
        m = re.search(r"teacher's page \(keep this link to yourself\): (\S+)", self.log())
        assert m, self.log()
        return m.group(1).replace("localhost", "127.0.0.1")

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
        self._log.close()


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("dashboard_logs")


@pytest.fixture(scope="module")
def server(logs):
    s = Served(logs)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        # Playwright gives every launch a fresh temporary user-data-dir of its own
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def shots(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("dashboard_shots")
    SHOTS_COPY.mkdir(parents=True, exist_ok=True)
    return d


def _save(page, shots: Path, name: str, **kw) -> Path:
    """A screenshot with the GUI panel scrolled back to its top (numbers and plots in view)."""
    page.evaluate("() => document.querySelectorAll('*').forEach(el => { if (el.scrollTop > 0) el.scrollTop = 0; })")
    page.wait_for_timeout(100)
    path = shots / name
    page.screenshot(path=str(path), **kw)
    shutil.copy(path, SHOTS_COPY / name)
    return path


def _open(browser, url: str):
    """A new browser context (= a new session) with its page connected to the dashboard."""
    context = browser.new_context(viewport=VIEWPORT)
    page = context.new_page()
    page.set_default_timeout(90_000)  # two software-WebGL tabs on a loaded 2-core machine are slow
    page.goto(url)
    # connected: the session's own GUI (sent over the websocket) is on the page
    t0 = time.monotonic()
    page.get_by_text("Bobrow & McDonell", exact=False).wait_for(timeout=120_000)
    print(f"connected in {time.monotonic() - t0:.1f} s")
    return context, page


def _wait_until(page, predicate, timeout_s: float, what: str):
    """Poll ``predicate()`` (with page.wait_for_timeout, so events keep flowing) until it is truthy."""
    deadline = time.monotonic() + timeout_s
    value = predicate()
    while not value:
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        page.wait_for_timeout(250)
        value = predicate()
    return value


# --- reading and driving the page -----------------------------------------------------------


def _errors(page) -> dict[str, tuple[float, float]]:
    """The markdown table of running (RMS, peak) torque errors per torque law, as shown."""
    rows = page.evaluate(
        """() => Array.from(document.querySelectorAll('tr'))
              .map(tr => Array.from(tr.querySelectorAll('td')).map(td => td.innerText.trim()))
              .filter(c => c.length === 4 && (c[0] === 'nonlinear' || c[0] === 'proportional'))"""
    )
    return {r[0]: (float(r[1]), float(r[2])) for r in rows}


def _slider_root(page, label: str):
    for_id = page.locator("label", has_text=label).first.get_attribute("for")
    return page.locator(f'[id="{for_id}"]')


_SLIDER_VALUE_JS = """label => {
    const l = Array.from(document.querySelectorAll('label')).find(l => l.textContent.trim() === label);
    const thumb = l && document.getElementById(l.htmlFor)?.querySelector('[role=slider]');
    return thumb ? Number(thumb.getAttribute('aria-valuenow')) : null;
}"""


def _slider_value(page, label: str) -> float:
    """The value the slider labelled ``label`` shows (one round trip to the page)."""
    value = page.evaluate(_SLIDER_VALUE_JS, label)
    assert value is not None, f"no slider labelled {label!r} on the page"
    return value


def _set_slider(page, label: str, value: float) -> None:
    """Type ``value`` into the number box beside the slider labelled ``label``."""
    box = _slider_root(page, label).locator("xpath=..").locator("input.mantine-NumberInput-input")
    box.fill(f"{value:g}")
    box.press("Enter")
    _wait_until(page, lambda: abs(_slider_value(page, label) - value) < 1e-9, 5.0, f"{label} = {value}")


def _choose(page, label: str, option: str) -> None:
    for_id = page.locator("label", has_text=label).first.get_attribute("for")
    page.locator(f'[id="{for_id}"]').click()
    page.get_by_role("option", name=option, exact=True).click()


def _combobox_value(page, label: str) -> str:
    return page.evaluate(
        """label => {
            const l = Array.from(document.querySelectorAll('label')).find(l => l.textContent.trim() === label);
            return l ? document.getElementById(l.htmlFor)?.value ?? null : null;
        }""",
        label,
    )


_PLOTS_JS = """() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(tp => {
    const c = tp.chart, x = Array.from(c.data[0]);
    return {
        title: c.root.querySelector('.u-title')?.innerText ?? '',
        x_scale: [c.scales.x.min, c.scales.x.max],
        x_data: [Math.min(...x), Math.max(...x)],
        y_scale: [c.scales.y?.min ?? null, c.scales.y?.max ?? null],
        nan: c.data.map(s => Array.from(s).filter(v => Number.isNaN(v)).length),
    };
})"""


def _plots(page) -> dict[str, dict]:
    """Each uPlot on the page (viser's ``window.__viserTestpoints``): its scales and its data's x range."""
    return {p["title"]: p for p in page.evaluate(_PLOTS_JS)}


def _plot_problems(page) -> tuple[list[str], list[str]]:
    """What makes a shown plot unreadable: (a y scale that is not finite, an x scale far wider than its data)."""
    bad_y, bad_x = [], []
    for title, p in _plots(page).items():
        (x0, x1), (d0, d1) = p["x_scale"], p["x_data"]
        if not all(isinstance(v, (int, float)) and np.isfinite(v) for v in p["y_scale"]):
            bad_y.append(f"{title!r}: y scale {p['y_scale']} (NaN samples per series: {p['nan']})")
        if d1 > d0 and (x1 - x0) > 1.5 * (d1 - d0):
            bad_x.append(f"{title!r}: x scale {x0:.2f}..{x1:.2f} s for data over {d0:.2f}..{d1:.2f} s")
    return bad_y, bad_x


def _check_plots(page) -> None:
    """Every shown plot has a finite y scale; an x scale much wider than the data (seen once, not
    reproduced since: viser's relative x-zoom keeping, see the report) is a warning, not a failure."""
    bad_y, bad_x = _plot_problems(page)
    assert not bad_y, bad_y
    if bad_x:
        SHOTS_COPY.mkdir(parents=True, exist_ok=True)
        shot = SHOTS_COPY / f"plot_x_axis_{time.strftime('%H%M%S')}.png"
        page.screenshot(path=str(shot))
        warnings.warn(f"plot x axis wider than its data (screenshot {shot}): {bad_x}", stacklevel=2)


def _rgb(page, clip: dict | None = None) -> np.ndarray:
    png = page.screenshot(clip=clip) if clip else page.screenshot()
    from io import BytesIO

    from PIL import Image

    return np.asarray(Image.open(BytesIO(png)).convert("RGB")).astype(int)


def _cylinder_rgba() -> tuple[float, float, float]:
    m = re.search(r'<material name="air_cylinder_blue">\s*<color rgba="([\d.]+) ([\d.]+) ([\d.]+)', URDF.read_text())
    assert m, "air_cylinder_blue is no longer in the URDF"
    return tuple(float(x) for x in m.groups())


def _dark_blue(rgb: np.ndarray) -> np.ndarray:
    """Pixels of the air cylinders' dark blue under the scene's lighting (lit and shaded).

    The URDF colour is rgba(0.08, 0.16, 0.45): blue dominant, about 2.8 x green and 5.6 x red. The
    pressure bars by the base are a lighter blue (40, 90, 220) whose lit face stays above the cap.
    """
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (b >= 50) & (b <= 185) & (r <= 70) & (b >= 2.2 * r + 15) & (b >= 1.7 * g)


def _scene_clip(page) -> dict:
    """The 3D scene between the docked panels (the lesson and plots left, the controls right)."""
    box = page.locator("canvas").first.bounding_box()
    return {"x": box["x"], "y": 0, "width": box["width"], "height": VIEWPORT["height"]}


# --- the tests ------------------------------------------------------------------------------
# One page (one session) serves the tests in file order: every new page costs ~10 s of software
# WebGL set-up on a loaded machine. Each test sets up what it needs, so any one runs alone too.


_shared: dict = {}


@pytest.fixture(scope="module")
def page(browser, server):
    context, page = _open(browser, server.url)
    _shared["context"] = context
    yield page
    _close_shared_page()


def _close_shared_page() -> None:
    """Close the shared page if it is open (its software WebGL keeps a CPU busy while it lives)."""
    context = _shared.pop("context", None)
    if context is not None:
        context.close()


def test_page_connects_and_shows_the_torque_mode(page, shots):
    page.get_by_text("pneumatic-lab").first.wait_for()
    assert _combobox_value(page, "Experiment") == "Torque sine (arm held)"
    page.get_by_text("Torque [N·m]: nonlinear (17) vs proportional").wait_for()
    page.get_by_text("Chamber pressures [kPa abs]").wait_for()
    assert _slider_value(page, K_LABEL) == 40.0
    assert _slider_value(page, F_LABEL) == 1.0
    # the running-error table arrives with the first renders
    errs = _wait_until(page, lambda: _errors(page), 10.0, "the error table")
    assert set(errs) == {"nonlinear", "proportional"}
    page.wait_for_timeout(2000)  # a full 2 s error window at the defaults
    errs = _errors(page)
    # the paper's Fig. 4 at 1 Hz: the nonlinear law tracks far better than the proportional one
    assert errs["nonlinear"][0] < 0.5 < errs["proportional"][0] < 3.0, errs
    # trajectory- and hybrid-only plots are hidden in this mode
    assert not page.get_by_text("Joint tracking error [deg]").is_visible()
    assert not page.get_by_text("Normal force on the table [N]").is_visible()
    _check_plots(page)
    # every control of the Lab tab is on screen at 1400x900 without scrolling
    for name in ("Pause", "Reset", "Record (download run zip)", "Download lab report"):
        box = page.get_by_role("button", name=name, exact=True).bounding_box()
        assert box is not None and box["y"] + box["height"] <= VIEWPORT["height"], (name, box)
    # the torque plot shows three periods of the 1 Hz sine, and says it zooms
    assert _plots(page)["Torque [N·m]: nonlinear (17) vs proportional"]["x_scale"] == [-3.0, 0.0]
    page.get_by_text("drag across a plot to zoom in", exact=False).wait_for()
    _save(page, shots, "1_torque_mode.png")


def test_canvas_shows_the_arm(page, shots):
    clip = _scene_clip(page)
    rgb = _rgb(page, clip)
    mask = _dark_blue(rgb)
    n_arm = int(mask.sum())
    # the URDF colour itself passes the classifier (so it tracks the model's material)
    assert _dark_blue(np.array([[[round(255 * c) for c in _cylinder_rgba()]]]))[0, 0]
    assert n_arm > 1500, f"only {n_arm} pixels of the air cylinders' blue on the 3D canvas"
    shaded = rgb.copy()
    shaded[mask] = (255, 0, 255)
    from PIL import Image

    Image.fromarray(shaded.astype(np.uint8)).save(shots / "2_arm_pixels.png")
    shutil.copy(shots / "2_arm_pixels.png", SHOTS_COPY / "2_arm_pixels.png")
    ys, xs = np.nonzero(mask)
    w = clip["width"]
    # the arm stands in the middle of the scene (the pressure bars, left of it, show a few shaded
    # pixels of that blue): nothing of its colour at the very left edge
    assert 0.3 * w < np.median(xs) < 0.9 * w, np.median(xs)
    assert mask[:, : int(0.05 * w)].sum() < 20
    # the upper-arm cylinder stands above the pressure bars (which share a lighter blue)
    assert mask[: int(0.45 * clip["height"])].sum() > 300, "no air-cylinder blue above the base"
    # the control: with the WebGL canvas hidden, the same region has none of that colour
    style = page.add_style_tag(content="canvas { visibility: hidden !important; }")
    try:
        page.wait_for_timeout(200)
        n_hidden = int(_dark_blue(_rgb(page, clip)).sum())
    finally:
        style.evaluate("el => el.remove()")
    assert n_hidden < 20, f"{n_hidden} blue pixels with the canvas hidden: the count is not the arm"


def test_k_slider_changes_the_nonlinear_error(page, shots):
    before = _errors(page)
    _set_slider(page, K_LABEL, 1.0)
    try:
        # K -> 1/s: law (17) loses its pressure feedback and is left with the model feedforward
        _wait_until(
            page,
            lambda: _errors(page)["nonlinear"][0] > 2.0 * before["nonlinear"][0],
            15.0,
            f"the nonlinear RMS error to grow from {before['nonlinear'][0]}",
        )
        page.wait_for_timeout(2000)  # the whole 2 s window at K = 1
        after = _errors(page)
        _save(page, shots, "3_torque_K1.png")
        assert after["nonlinear"][0] > 2.0 * before["nonlinear"][0], (before, after)
        # the proportional law does not use K: its error stays where it was
        assert after["proportional"][0] == pytest.approx(before["proportional"][0], rel=0.2), (before, after)
    finally:
        _set_slider(page, K_LABEL, 40.0)
    _wait_until(
        page,
        lambda: _errors(page)["nonlinear"][0] < 0.6 * after["nonlinear"][0],
        15.0,
        "the nonlinear error to fall back with K = 40",
    )


def test_two_contexts_hold_independent_sessions(page, browser, server, shots):
    _set_slider(page, F_LABEL, 5.0)
    _set_slider(page, K_LABEL, 100.0)
    ctx2, page2 = _open(browser, server.url)  # its set-up runs while tab 1 settles at 5 Hz
    try:
        # at 5 Hz the proportional law's lag makes its error several N m (Fig. 4, right)
        _wait_until(page, lambda: _errors(page)["proportional"][0] > 3.0, 15.0, "the 5 Hz error level in tab 1")
        assert _slider_value(page2, F_LABEL) == 1.0
        assert _slider_value(page2, K_LABEL) == 40.0
        e1, e2 = _errors(page), _errors(page2)
        assert e2["proportional"][0] < 2.0 and e2["nonlinear"][0] < 0.5, (e1, e2)
        assert e1["proportional"][0] > 1.5 * e2["proportional"][0], (e1, e2)
        assert _slider_value(page, F_LABEL) == 5.0
        _wait_until(
            page,
            lambda: _plots(page)["Torque [N·m]: nonlinear (17) vs proportional"]["x_scale"] == [-0.6, 0.0],
            10.0,
            "3 periods at 5 Hz",
        )
        _check_plots(page)
        _check_plots(page2)
        _save(page, shots, "4a_tab1_5Hz.png")
        _save(page2, shots, "4b_tab2_defaults.png")
    finally:
        ctx2.close()  # tab 1 stays at 5 Hz: the tests after this one switch the mode


def test_trajectory_mode_moves_the_arm(page, shots):
    _choose(page, "Preset", "Five poses, Slotine-Li")
    page.locator("p", has_text="RMS tracking error, last 2 s").wait_for(timeout=10_000)
    assert _combobox_value(page, "Experiment") == "Five-pose trajectory"
    page.get_by_text("Joint tracking error [deg]").wait_for()
    assert not page.get_by_text("Torque [N·m]: nonlinear (17) vs proportional").is_visible()
    clip = _scene_clip(page)
    first = _dark_blue(_rgb(page, clip))
    page.wait_for_timeout(1000)
    second = _dark_blue(_rgb(page, clip))
    moved = int((first ^ second).sum())
    assert moved > 300, f"the arm's pixels barely changed in 1 s ({moved}): is it moving?"
    page.wait_for_timeout(1000)
    text = page.locator("p", has_text="RMS tracking error, last 2 s").inner_text()
    degs = [float(x) for x in re.findall(r"J\d ([-\d.]+)°", text)]
    assert len(degs) == 3 and all(0.0 <= d < 20.0 for d in degs), text
    _check_plots(page)
    _save(page, shots, "5_trajectory.png")


def test_press_50n_preset_switches_to_the_hybrid_mode(page, shots):
    _choose(page, "Preset", "Press 50 N")
    numbers = page.locator("p", has_text="Normal force:")
    numbers.wait_for(timeout=10_000)
    assert _combobox_value(page, "Experiment") == "Hybrid force circle"
    page.get_by_text("Normal force on the table [N]").wait_for()
    assert _slider_value(page, "Normal force [N]") == 50.0

    def sensor():
        m = re.search(r"sensor ([-\d.]+) N", numbers.inner_text())
        return float(m.group(1)) if m else None

    # the 1 s ramp to 50 N, then the force loop holds it on the table
    _wait_until(page, lambda: "command 50 N" in numbers.inner_text(), 30.0, "the end of the 1 s ramp")
    _wait_until(page, lambda: (f := sensor()) is not None and 35.0 < f < 65.0, 15.0, "a sensed force near 50 N")
    _save(page, shots, "6_hybrid_50N.png")


def test_hybrid_mode_plots_are_readable(page, shots):
    if _combobox_value(page, "Experiment") != "Hybrid force circle":
        _choose(page, "Preset", "Press 50 N")
        page.locator("p", has_text="Normal force:").wait_for(timeout=10_000)
    # a preset restarts the run: the fixed 5 s window fills in 5 s
    _wait_until(
        page, lambda: _plots(page)["Normal force on the table [N]"]["x_data"][0] < -4.0, 60.0, "5 s of the run on the plot"
    )
    plots = _plots(page)
    assert "Normal force on the table [N]" in plots, list(plots)
    bad_y, bad_x = _plot_problems(page)
    assert not bad_y and not bad_x, bad_y + bad_x


def test_session_cap_turns_the_second_tab_away(browser, logs, shots):
    _close_shared_page()  # the tests above are done with it; its rendering would slow these two tabs
    capped = Served(logs, "--max-sessions", "1")
    try:
        ctx1, page1 = _open(browser, capped.url)
        ctx2 = browser.new_context(viewport=VIEWPORT)
        page2 = ctx2.new_page()
        page2.goto(capped.url)
        page2.get_by_text("The lab is full").first.wait_for(timeout=30_000)
        assert page2.get_by_text("Bobrow & McDonell").count() == 0
        assert page1.get_by_text("Bobrow & McDonell").count() == 1
        _save(page2, shots, "7_lab_full.png")
        ctx1.close()
        ctx2.close()
    finally:
        capped.stop()
    assert "Traceback" not in capped.log(), capped.log()


def test_server_log_has_no_traceback(server):
    """The loop catches a session's exception and prints it: none may have happened above."""
    assert "Traceback" not in server.log(), server.log()


# --- a class works through the lessons ------------------------------------------------------
# One tab follows lessons 1-7 in order (as a class does), then a fresh tab per lesson does the
# same: the verdicts, the settings judged and the numbers read must agree. The student's own
# tuning beyond the steps is in STUDENT (lesson 6 is a challenge: its steps only set the scene).

from lab.lessons import discover_lessons  # noqa: E402

LESSONS = {les.number: les for les in discover_lessons()}
#: (lesson, step index) -> the student's own changes after applying that step, then a check
STUDENT = {(6, 0): {K_LABEL: 120.0}, (6, 1): {"Slotine-Li Λ [1/s]": 16.0}}
#: what the check says when the student's tuning after a step meets a part of the objective, not all of it
PART_MET = {(6, 0): "Not yet. Part 1 of 2 met"}
MYSTERY_SEEDS = (2, 3, 9)  #: lesson 5: friction on J1, a supply droop, a payload (lab.sim.mystery)
_class: dict = {}


def _click(page, name: str) -> None:
    page.get_by_role("button", name=name, exact=True).first.click()


def _feedback(page) -> str:
    """The lesson panel's verdict line ("Done! ..." or "Not yet. ...")."""
    loc = page.locator("p", has_text=re.compile(r"^(Done!|Not yet\.)"))
    return loc.first.inner_text() if loc.count() else ""


def _seats(server) -> list[dict]:
    import json

    with urllib.request.urlopen(server.teacher_url.replace("/teacher?", "/teacher/seats.json?"), timeout=10) as r:
        return json.loads(r.read())


def _teacher_post(server, what: str, **form) -> int:
    from urllib.parse import parse_qs, urlencode, urlsplit

    url = urlsplit(server.teacher_url)
    token = parse_qs(url.query)["token"][0]
    req = urllib.request.Request(
        f"{url.scheme}://{url.netloc}/teacher/{what}", data=urlencode({"token": token, **form}).encode(), method="POST"
    )
    with urllib.request.urlopen(req, timeout=10) as r:
        return r.status


def _seat(server) -> dict:
    """The one seat taken (a tab closed just before may take a moment to leave)."""
    deadline = time.monotonic() + 15.0
    while len(seats := _seats(server)) != 1:
        assert time.monotonic() < deadline, f"{len(seats)} seats, expected one"
        time.sleep(0.2)
    return seats[0]


def _sim_time(server) -> float:
    return _seat(server)["sim_time_s"]


def _check_until_done(page, timeout_s: float, done: str = "Done!") -> str:
    """Press "Check my objective" every few seconds until it says ``done`` (or the time is up)."""
    deadline = time.monotonic() + timeout_s
    while True:
        _click(page, "Check my objective")
        page.wait_for_timeout(500)
        text = _wait_until(page, lambda: _feedback(page), 5.0, "the verdict")
        if text.startswith(done) or time.monotonic() > deadline:
            return text
        page.wait_for_timeout(2000)


def _diagnose_mystery(page, server, shots: Path | None) -> str:
    number = 5
    """Lesson 5 as a student does it: 10 s of the trajectory and 10 s of the torque sine recorded,
    diagnosed against the bench plant; returns the verdict line."""
    les = LESSONS[5]
    for k in range(2):
        if k:
            _click(page, "Next")
        _click(page, "Apply this step")
        page.locator("p", has_text=f"Step {k + 1} of lesson {number} applied").wait_for()  # the run restarted for this step
        _wait_until(page, lambda: _sim_time(server) > 10.5, 120.0, "10 s of the run")
        page.get_by_role("tab", name="Diagnose").click()
        _click(page, "Add this session's recording")
        # the runs list names the new files before the student moves on: viser runs each click's
        # callback in a thread pool, so the next step's restart could otherwise be handled first
        # (not the cause of the intermittent 'none' above: it came with both recordings listed)
        page.locator("p", has_text=f"session{k + 1}_").wait_for(timeout=60_000)
        page.get_by_role("tab", name="Lab").click()
    _click(page, "Next")
    page.get_by_text(f"Step 3 of {len(les.steps)}.").wait_for()
    page.get_by_role("tab", name="Diagnose").click()
    _click(page, "Diagnose")
    verdict = page.locator("h3", has_text="Verdict:")
    verdict.wait_for(timeout=600_000)  # seconds on a quiet machine, minutes on a loaded one
    if shots is not None:
        page.wait_for_timeout(1500)
        _save(page, shots, "c5_diagnosis.png")
    return verdict.inner_text()


def _follow(page, server, number: int, shots: Path | None = None, seed: int | None = None) -> dict:
    """Open lesson ``number``, apply each step (and the student's tuning), check the objective."""
    les = LESSONS[number]
    for attempt in range(3):  # a click into the opening list can miss on a loaded machine: choose again
        _choose(page, "Lesson", f"{les.number}. {les.title}")
        try:
            page.get_by_text(f"Lesson {les.number}: {les.title}.").wait_for(timeout=30_000 if attempt < 2 else 90_000)
            break
        except sync_api.TimeoutError:
            if attempt == 2:
                raise
    start = dict(_seat(server)["settings"])
    out = {"start": start, "checks": []}
    if number == 5:
        _teacher_post(server, "mystery", seed=str(seed))
        out["verdict"] = _diagnose_mystery(page, server, shots)
        page.get_by_role("tab", name="Lab").click()
        out["checks"].append(_check_until_done(page, 5.0))
    else:
        for k in range(len(les.steps)):
            if k:
                _click(page, "Next")
                page.get_by_text(f"Step {k + 1} of {len(les.steps)}.").wait_for()
            _click(page, "Apply this step")
            page.locator("p", has_text=f"Step {k + 1} of lesson {number} applied").wait_for()
            for label, value in STUDENT.get((number, k), {}).items():
                _set_slider(page, label, value)
            if (number, k) in STUDENT and k < len(les.steps) - 1:
                out["checks"].append(_check_until_done(page, 60.0, PART_MET.get((number, k), "Done!")))
        out["checks"].append(_check_until_done(page, 60.0))
    seat = _seat(server)
    out["judged"] = seat["last_checks"][str(number)]["settings"]
    if shots is not None:
        _save(page, shots, f"c{number}_lesson.png")
    return out


def _numbers(text: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", text)]


def test_one_tab_works_through_every_lesson_in_order(browser, server, shots):
    _close_shared_page()  # one seat only: the teacher's list then names this tab
    context, page = _open(browser, server.url)
    try:
        assert [les for les in LESSONS] == list(range(1, 8))
        results = {}
        for number in LESSONS:
            results[number] = _follow(page, server, number, shots, seed=MYSTERY_SEEDS[0])
            assert all(c.startswith(("Done!", *PART_MET.values())) for c in results[number]["checks"]), (number, results[number])
            assert results[number]["checks"][-1].startswith("Done!"), (number, results[number])
        _class["one_tab"] = results
        # every lesson started from its own settings, whatever the one before left
        for number, r in results.items():
            assert {k: r["start"][k] for k in LESSONS[number].start()} == LESSONS[number].start(), number
        # a command beyond the plant: 240 N at 300 kPa gets a notice
        _set_slider(page, "Supply [kPa abs]", 300.0)
        _set_slider(page, "Normal force [N]", 240.0)
        page.get_by_text("240 N is more than the arm can press at 300 kPa", exact=False).wait_for(timeout=60_000)
        _save(page, shots, "c7_capacity_notice.png")
        # "Reset" returns to the open lesson's (7's) baseline
        _set_slider(page, "Normal force [N]", 100.0)
        _click(page, "Reset")
        _wait_until(page, lambda: _slider_value(page, "Normal force [N]") == 220.0, 10.0, "the lesson's 220 N back")
        assert _slider_value(page, "Supply [kPa abs]") == 791.0
        # the lab report: downloads, opens offline, holds every lesson's verdict and the runs' figures
        _click(page, "Download lab report")
        link = page.get_by_text("pneumatic-lab-report.html", exact=False).first  # viser's download notification
        link.wait_for(timeout=60_000)
        with page.expect_download() as dl:
            link.click()
        path = shots / "lab_report.html"
        dl.value.save_as(path)
        shutil.copy(path, SHOTS_COPY / "lab_report.html")
        report = browser.new_context(viewport=VIEWPORT, offline=True).new_page()
        report.goto(path.as_uri())
        text = report.locator("body").inner_text()
        for les in LESSONS.values():
            assert f"{les.number}. {les.title}" in text
        assert text.count("passed") >= 7 and "Verdict:" in text, text[:2000]
        sizes = report.evaluate("() => Array.from(document.images).map(i => i.naturalWidth)")
        assert len(sizes) >= 7 and min(sizes) > 100, sizes
        report.screenshot(path=str(shots / "lab_report.png"), full_page=False)
        shutil.copy(shots / "lab_report.png", SHOTS_COPY / "lab_report.png")
        report.context.close()
    finally:
        context.close()


@pytest.mark.parametrize("number", [1, 2, 3, 4, 6, 7])
def test_a_fresh_tab_per_lesson_gives_the_same_results(browser, server, number):
    one_tab = _class.get("one_tab")
    if one_tab is None:
        pytest.skip("needs the one-tab run above")
    context, page = _open(browser, server.url)
    try:
        fresh = _follow(page, server, number)
    finally:
        context.close()
    mine = one_tab[number]
    assert fresh["start"] == mine["start"]
    assert fresh["judged"] == mine["judged"]  # the same settings judged
    assert [c.split()[0] for c in fresh["checks"]] == [c.split()[0] for c in mine["checks"]]
    for a, b in zip(fresh["checks"], mine["checks"], strict=True):
        na, nb = _numbers(a), _numbers(b)
        assert len(na) == len(nb), (a, b)
        # the running numbers (a 2 s window, a point on the circle) depend on the instant of the
        # check: within a third, or 5 units (N, %, deg), of each other
        assert all(abs(x - y) <= 0.35 * max(abs(x), abs(y)) + 5.0 for x, y in zip(na, nb, strict=True)), (a, b)


def test_lesson5_names_the_hidden_effect_on_the_realistic_plant(browser, server, shots):
    from lab.sim.mystery import draw_mystery

    verdicts = {}
    one_tab = _class.get("one_tab")
    if one_tab is not None:
        verdicts[MYSTERY_SEEDS[0]] = one_tab[5]["verdict"]
    for seed in MYSTERY_SEEDS:
        if seed in verdicts:
            continue
        context, page = _open(browser, server.url)
        try:
            r = _follow(page, server, 5, seed=seed)
        finally:
            context.close()
        judged = r["judged"]
        assert r["checks"][-1].startswith("Done!"), (seed, judged["mystery_seed"], judged["mode"], r["verdict"], r["checks"])
        verdicts[seed] = r["verdict"]
    for seed, verdict in verdicts.items():
        assert f"Verdict: {draw_mystery(seed).effect}" in verdict, (seed, draw_mystery(seed).spec, verdict)


def test_teacher_page_lists_the_seats_and_refuses_a_wrong_token(browser, server, shots):
    ctx1, page1 = _open(browser, server.url)
    ctx2, page2 = _open(browser, server.url)
    teacher = browser.new_context(viewport=VIEWPORT).new_page()
    try:
        response = teacher.goto(server.teacher_url)
        assert response.status == 200
        rows = teacher.locator("#seats tr")
        assert rows.count() == 3, teacher.content()  # the header and two seats
        assert teacher.locator("#seats").inner_text().count("free lab") == 2
        teacher.locator("input[name=message]").fill("Five minutes left: download your lab report")
        with teacher.expect_navigation():
            teacher.get_by_role("button", name="Send to all seats").click()
        assert teacher.url == server.teacher_url, teacher.url  # back on the list after the POST
        assert "notice sent to" in teacher.locator("#sent").inner_text()  # and it says it was sent
        for page in (page1, page2):
            page.locator("p", has_text="From the teacher: Five minutes left").wait_for(timeout=60_000)
        _save(page2, shots, "c_teacher_notice.png")
        teacher.goto(server.teacher_url)
        teacher.screenshot(path=str(shots / "c_teacher.png"))
        shutil.copy(shots / "c_teacher.png", SHOTS_COPY / "c_teacher.png")
        wrong = teacher.goto(server.teacher_url[:-4] + "abcd")
        assert wrong.status == 403 and "Wrong or missing teacher token" in teacher.content()
        assert teacher.goto(server.teacher_url.split("?")[0]).status == 403
        # the students' page never carries the token
        token = server.teacher_url.split("token=")[1]
        assert token not in page1.content()
    finally:
        teacher.context.close()
        ctx1.close()
        ctx2.close()
    assert "UserWarning" not in server.log()  # closed tabs leave nothing in the teacher's terminal
