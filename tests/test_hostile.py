"""A careless or hostile browser against the class server (issue 13): real websocket clients.

Each test drives the server the way a tampered page could, through viser's own protocol
(``FakeBrowser`` of test_dashboard_server.py): uploads are sent as the ``FileTransferStartUpload``
+ ``FileTransferPart`` messages a browser sends, values as ``GuiUpdateMessage``. Each one failed
on the main branch before the hardening and passes after it.
"""

from __future__ import annotations

import io
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import tracemalloc
import types
import zipfile
from pathlib import Path

import numpy as np
import pytest
from test_dashboard_server import FakeBrowser, _free_port, _wait, detached, session

from lab.dashboard import diagnose_panel as dp
from lab.dashboard.app import LabServer
from lab.dashboard.engine import Engine
from lab.dashboard.intake import MAX_SESSION_UPLOAD_BYTES, MAX_UPLOAD_BYTES
from lab.dashboard.settings import RANGES, Settings

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from bench_soak import lying_zip, upload_messages, zipped  # noqa: E402  (the soak's attacks)


@pytest.fixture(scope="module")
def lab():
    server = LabServer(port=_free_port(), max_sessions=8)
    yield server
    server.stop()


def notices(browser: FakeBrowser, title: str) -> list[str]:
    """Bodies of the notifications with this title that the browser received."""
    return [m["props"]["body"] for m in browser.messages("NotificationShowMessage") if m["props"]["title"] == title]


def upload(browser: FakeBrowser, view, name: str, data: bytes, **kw) -> None:
    """What the page sends for a file picked in the upload button (``bench_soak.upload_messages``)."""
    for message in upload_messages(view.diagnose.upload._impl.uuid, name, data, **kw):
        browser.send(message)


def put(browser: FakeBrowser, view, name: str, data: bytes) -> None:
    """Upload one file and wait until the session kept or refused it (the page sends one at a time)."""
    before = len(files_of(view)) + len(notices(browser, "File refused"))
    upload(browser, view, name, data)
    _wait(lambda: len(files_of(view)) + len(notices(browser, "File refused")) > before, 20.0, f"{name} kept or refused")


def files_of(view) -> list[str]:
    """Every file in the session's folder, whatever its name or depth."""
    return sorted(str(p.relative_to(view.diagnose.folder)) for p in view.diagnose.folder.rglob("*") if p.is_file())


def recording(seconds_ticks: int = 600) -> dict[str, bytes]:
    """A session's recording (CSV + JSON of both torque channels), name -> bytes."""
    e = Engine()
    e.advance(seconds_ticks)
    with zipfile.ZipFile(io.BytesIO(e.recording_zip())) as z:
        return {n: z.read(n) for n in z.namelist()}


# --- item 2: a zip's declared sizes ---------------------------------------------------------------


def test_a_zip_that_lies_about_its_size_is_read_as_a_stream_and_refused(lab):
    bomb = lying_zip(120 << 20)  # 120 MB of zeros in a ~120 kB zip that says 1000 bytes
    assert len(bomb) < 1_000_000
    # tracemalloc swaps CPython's raw allocator, which the compiled core's allocations use from the
    # step threads without the GIL: starting or stopping it while a session steps crashed the test
    # process (a segmentation fault in CI). The session is out of the loop while it traces.
    with session(lab) as (browser, view), detached(lab, view):
        with view.lock:
            pass  # a tick that had begun before the view left the loop is over
        tracemalloc.start()
        try:
            upload(browser, view, "bomb.zip", bomb)
            _wait(lambda: notices(browser, "File refused"), 20.0, "the refusal")
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert peak < 40e6, f"unpacking the zip allocated {peak / 1e6:.0f} MB"
        assert files_of(view) == []


# --- item 3: what one session may put on disk ------------------------------------------------------


def test_a_zip_of_ten_thousand_files_is_refused_whole_with_one_notice(lab):
    many = zipped({f"s{k}.json": b"{}" for k in range(10_000)})
    with session(lab) as (browser, view):
        upload(browser, view, "many.zip", many)
        _wait(lambda: notices(browser, "File refused"), 20.0, "the refusal")
        time.sleep(1.0)
        assert files_of(view) == []
        assert len(notices(browser, "File refused")) == 1
        assert "10000 entries" in notices(browser, "File refused")[0]


def test_every_file_counts_whatever_its_name_and_the_recording_too(lab):
    rec = recording(200)
    csv, side = rec["nonlinear.csv"], rec["nonlinear.json"]
    with session(lab) as (browser, view):
        for k in range(dp.MAX_RUNS + 3):  # upper-case suffixes used to escape the run count
            put(browser, view, f"run{k}.CSV", csv)
        assert len(view.diagnose.runs()) == dp.MAX_RUNS and len(files_of(view)) == dp.MAX_RUNS
        # a refused upload's temporary file can satisfy put()'s wait before its notice arrives
        _wait(lambda: len(notices(browser, "File refused")) >= 3, 30.0, "three refusals")  # 10 s was short once in CI
        time.sleep(0.5)
        assert len(notices(browser, "File refused")) == 3
        for k in range(dp.MAX_SESSION_FILES):  # sidecars used not to count at all
            put(browser, view, f"side{k}.json", side)
        assert len(files_of(view)) == dp.MAX_SESSION_FILES
        with view.lock:
            view.engine.advance(100)
        before = len(notices(browser, "File refused"))
        view.diagnose.add_recording()  # used to skip the limits
        assert len(files_of(view)) == dp.MAX_SESSION_FILES
        _wait(lambda: len(notices(browser, "File refused")) > before, 5.0, "the recording's refusal")


def test_a_teachers_mystery_sent_while_a_lesson_opens_is_not_lost(lab):
    """The lesson reads the plant's mystery, then restarts its run: a mystery the teacher starts in
    between used to be overwritten by the lesson's plain plant."""
    with session(lab) as (browser, view):
        one = next(k for k, les in enumerate(view.lesson.lessons) if les.number == 1)
        restart, teacher = view.restart, threading.Thread(target=view.start_mystery, args=(9,))

        def restart_while_the_teacher_sends(*args, **kw):
            teacher.start()
            teacher.join(1.0)  # it waits for the lesson's run (or, before the fix, got in first)
            restart(*args, **kw)

        view.restart = restart_while_the_teacher_sends
        view.lesson.open(one)
        teacher.join(10.0)
        assert not teacher.is_alive() and view.engine.settings.mystery_seed == 9


def test_a_tab_opened_after_the_teachers_mystery_gets_it(lab):
    """A student who reloads (or comes late) used to get the plain plant while the class hunted."""
    lab.class_mystery = 9
    try:
        with session(lab) as (browser, view):
            _wait(  # the seed is set, then the text is written (on the connecting thread): wait for both
                lambda: view.engine.settings.mystery_seed == 9
                and "The teacher started a mystery plant" in view.diagnose.mystery_text.content,
                10.0,
                "the class's mystery",
            )
    finally:
        lab.class_mystery = None
    with session(lab) as (browser, view):
        assert view.engine.settings.mystery_seed == -1


def test_a_page_viser_left_asleep_is_woken(lab, monkeypatch):
    """viser 1.1's push can leave a page's message event set with its sender never woken (a race
    between threads): the page then receives nothing again. The loop re-arms every page's event."""
    import asyncio

    from lab.dashboard import app

    with session(lab) as (browser, view):
        buffer = view.client._websock_connection.get_message_buffer()
        event = buffer.message_event
        stuck = threading.Event()

        def leave_it_set_with_its_waiter_asleep():  # on the loop: the state the race leaves
            if event._waiters and not event.is_set():
                event._value = True
                stuck.set()
            else:
                asyncio.get_running_loop().call_later(0.001, leave_it_set_with_its_waiter_asleep)

        monkeypatch.setattr(app, "wake_stuck_sender", lambda client: None)
        buffer.event_loop.call_soon_threadsafe(leave_it_set_with_its_waiter_asleep)
        assert stuck.wait(5.0)
        time.sleep(0.5)  # what was sent before is read by the test's client meanwhile
        n = len(browser.messages())
        time.sleep(2.5)  # a page gets some 24 frames a second: a stalled one none
        assert len(browser.messages()) - n < 5, "the stuck state did not stall the page: the test reproduces nothing"
        monkeypatch.undo()  # the loop's re-arming again
        _wait(lambda: len(browser.messages()) > n + 10, 2 * app.WAKE_EVERY_S + 3.0, "the page's frames again")


def _bare_panel(folder: str):
    """A DiagnosePanel without a page: its files in ``folder``, refusals collected."""
    panel = dp.DiagnosePanel.__new__(dp.DiagnosePanel)
    panel.folder = Path(folder)
    panel.runs_dir = panel.folder / "runs"
    panel.runs_dir.mkdir()
    panel.refused = []
    panel._refuse, panel._show_files = panel.refused.append, lambda: None
    panel._files_lock = threading.Lock()
    return panel


def test_recordings_are_numbered_one_by_one_whatever_their_channels():
    """The twin-torque recording has two runs; the next recording is session2, not session3."""
    data = zipped(recording(100))
    with tempfile.TemporaryDirectory() as d:
        panel = _bare_panel(d)
        panel.view = types.SimpleNamespace(recording_zip=lambda: data)
        for _ in range(3):
            panel.add_recording()
        assert [p.name for p in panel.runs()] == [
            f"session{n}_{c}.csv" for n in (1, 2, 3) for c in ("nonlinear", "proportional")
        ] and not panel.refused


def test_the_bytes_on_disk_per_session_are_capped():
    big = b"t," + b"0" * (dp.MAX_SESSION_BYTES // 6)
    with tempfile.TemporaryDirectory() as d:
        panel = _bare_panel(d)
        for k in range(8):
            panel.add_file(f"big{k}.csv", big[: MAX_UPLOAD_BYTES - 1])
        total = sum(p.stat().st_size for p in panel.runs_dir.iterdir())
        assert total <= dp.MAX_SESSION_BYTES and panel.refused and "MB" in panel.refused[-1]


# --- item 4: seats ---------------------------------------------------------------------------------


def test_six_tabs_connecting_at_once_get_exactly_the_two_seats():
    capped = LabServer(port=_free_port(), max_sessions=2)
    browsers: list[FakeBrowser] = []
    try:
        threads = [threading.Thread(target=lambda: browsers.append(FakeBrowser(capped.server.get_port()))) for _ in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        _wait(lambda: sum("The lab is full" in b.notifications() for b in browsers) == 4, 30.0, "four tabs told the lab is full")
        time.sleep(1.0)
        assert len(capped.sessions) == 2
    finally:
        for b in browsers:
            b.close()
        capped.stop()


# --- item 5: bytes in flight -----------------------------------------------------------------------


def test_an_upload_is_refused_from_its_declared_size_before_any_part_is_held(lab):
    with session(lab) as (browser, view):
        states = view.client.gui._current_file_upload_states
        upload(browser, view, "huge.zip", b"\0" * (8 << 20), size_bytes=1_500_000_000, part_count=1500)
        _wait(lambda: notices(browser, "File refused"), 10.0, "the refusal")
        time.sleep(0.5)
        assert states == {}, "viser still buffers the refused upload"
        assert "1500.0 MB" in notices(browser, "File refused")[0]


def test_parts_beyond_the_declared_size_drop_the_upload(lab):
    with session(lab) as (browser, view):
        states = view.client.gui._current_file_upload_states
        upload(browser, view, "liar.csv", b"1" * (12 << 20), part_bytes=4 << 20, size_bytes=1 << 20, part_count=3)
        _wait(lambda: notices(browser, "File refused"), 10.0, "the refusal")
        time.sleep(0.5)
        assert states == {}
        assert files_of(view) == []


def test_unfinished_uploads_per_session_are_capped(lab):
    with session(lab) as (browser, view):
        states = view.client.gui._current_file_upload_states
        for k in range(5):  # each declares the largest upload and sends only its first part
            upload(browser, view, f"slow{k}.csv", b"1" * (1 << 20), size_bytes=MAX_UPLOAD_BYTES, part_count=20)
        _wait(lambda: len(notices(browser, "File refused")) >= 3, 10.0, "the refusals")
        held = sum(s["total_bytes"] for s in states.values() if s["client_id"] == view.client.client_id)
        assert held <= MAX_SESSION_UPLOAD_BYTES and len(states) == 2


# --- items 6 and 7: diagnosis, clear, close, shutdown ------------------------------------------------


def _diagnosable(browser, view) -> None:
    for name, data in recording(1500).items():
        put(browser, view, name, data)
    _wait(lambda: len(view.diagnose.runs()) == 2, 20.0, "the runs to arrive")


def test_clear_the_runs_after_a_diagnosis(lab):
    with session(lab) as (browser, view):
        _diagnosable(browser, view)
        view.diagnose.start()
        _wait(lambda: view.diagnose.progress.content == "*done*", 120.0, "the diagnosis")
        _wait(lambda: not view.diagnose.busy, 10.0, "the diagnosis to end")
        view.diagnose.clear()
        assert view.diagnose.runs() == [] and files_of(view) == []
        assert view.diagnose.files.content == "*No runs yet.*"
        _diagnosable(browser, view)  # and the session carries on
        assert len(files_of(view)) == 4


def test_a_closed_tab_cancels_its_diagnosis_and_its_folder_stays_gone(lab):
    with session(lab) as (browser, view):
        _diagnosable(browser, view)
        folder = view.diagnose.folder
        view.diagnose.start()
        _wait(lambda: view.diagnose.progress.content.startswith("*candidate"), 60.0, "the diagnosis to be under way")
    _wait(lambda: not view.diagnose.busy, 10.0, "the cancelled diagnosis to stop")
    time.sleep(0.5)
    assert not folder.exists()
    assert view.engine.last_diagnosis is None


def test_runs_the_diagnosis_refuses_are_named_as_the_student_named_them(lab):
    rec = recording(600)
    with session(lab) as (browser, view):
        put(browser, view, "edited.json", rec["nonlinear.json"].replace(b"nonlinear.csv", b"edited.csv"))
        put(browser, view, "edited.csv", rec["nonlinear.csv"][:-40] + b"\n")  # its last row cut short
        _wait(lambda: len(view.diagnose.runs()) == 1, 20.0, "the run to arrive")
        view.diagnose.start()
        _wait(lambda: "Not diagnosed" in view.diagnose.result.content, 60.0, "the refusal in the panel")
        shown = view.diagnose.result.content + " ".join(notices(browser, "Not diagnosed"))
        assert "edited.csv" in shown and str(view.diagnose.folder) not in shown, shown


def test_a_class_pressing_diagnose_at_once_queues_for_the_servers_slots(lab, monkeypatch):
    """DIAGNOSES_AT_ONCE run together server-wide (a diagnosis takes a core and up to ~0.8 GB);
    the next session says it waits, and runs when a slot frees."""
    import lab.diagnosis.core as core

    release, started = threading.Event(), []

    def held_diagnosis(runs, out_dir=None, progress=None, known=()):
        started.append(out_dir)
        release.wait(30.0)
        raise ValueError("stopped by the test")

    monkeypatch.setattr(core, "diagnose", held_diagnosis)
    monkeypatch.setattr(dp, "_SLOTS", threading.BoundedSemaphore(1))
    monkeypatch.setattr(dp, "DIAGNOSES_AT_ONCE", 1)
    with session(lab) as (b1, v1), session(lab) as (b2, v2):
        for b, v in ((b1, v1), (b2, v2)):
            _diagnosable(b, v)
        v1.diagnose.start()
        _wait(lambda: len(started) == 1, 10.0, "the first diagnosis to start")
        v2.diagnose.start()
        _wait(lambda: "waiting" in v2.diagnose.progress.content, 10.0, "the second to say it waits")
        assert "1 waiting, 1 at a time" in v2.diagnose.progress.content and len(started) == 1
        release.set()
        _wait(lambda: len(started) == 2, 10.0, "the second to start once the first is done")
        _wait(lambda: not v1.diagnose.busy and not v2.diagnose.busy, 10.0, "both to finish")


def test_a_server_open_to_the_network_prints_the_address_students_type():
    """--host 0.0.0.0 (a classroom): the links name this machine's network address, not localhost."""
    from lab.dashboard.app import network_address

    proc = subprocess.Popen(
        [sys.executable, "server.py", "--host", "0.0.0.0", "--port", str(_free_port())],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if "teacher's page" in line:
                break
        banner, teacher = lines[-2], lines[-1]
        address = network_address()
        assert address != "localhost" and f"http://{address}:" in banner and f"http://{address}:" in teacher, lines
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_sigterm_removes_the_folders_and_the_banner_names_the_bound_port(tmp_path):
    stale = tmp_path / "lab-diagnose-999999999-old"  # a pid no process has: a dead server's folder
    (stale / "runs").mkdir(parents=True)
    (stale / "runs" / "x.csv").write_text("t\n")
    alive = tmp_path / f"lab-diagnose-{os.getpid()}-mine"  # a running process's: kept
    alive.mkdir()
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    asked = taken.getsockname()[1]
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    proc = subprocess.Popen(
        [sys.executable, "server.py", "--port", str(asked)],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        banner = next((line for line in proc.stdout if "dashboard at" in line), "")
        assert "dashboard at" in banner, banner
        port = int(banner.split("http://")[1].split("/")[0].split(" ")[0].rsplit(":", 1)[1])
        assert port != asked  # viser moved to a free port, and the banner says which
        assert not stale.exists() and alive.exists()
        browser = FakeBrowser(port)
        try:
            ours = _wait(lambda: [p for p in tmp_path.glob(f"lab-diagnose-{proc.pid}-*")], 60.0, "the session's folder")
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=30) == 0
        finally:
            browser.close()
        assert not any(p.exists() for p in ours)
    finally:
        taken.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# --- item 11: controls that do nothing or lie ------------------------------------------------------


def test_the_driver_limit_saturates_the_valve():
    assert RANGES["driver_limit_ma"] == (2.0, 10.0) and Settings().driver_limit_ma == 10.0
    errors = {}
    for limit in (10.0, 2.0):
        e = Engine(Settings(frequency_hz=5.0, amplitude_nm=20.0, driver_limit_ma=limit))
        e.advance(1500)
        errors[limit] = e.torque_errors()["nonlinear"]
    assert errors[2.0][0] > 1.5 * errors[10.0][0], errors  # the valve cannot follow on 2 mA (7.4 vs 13.0 N·m RMS)


def test_the_driver_limit_slider_moves_the_setting(lab):
    with session(lab) as (browser, view):
        slider, _ = view.controls["driver_limit_ma"]
        sims = [ch.sim for ch in view.engine.channels]
        browser.set_value(slider, 3.5)
        _wait(lambda: view.engine.settings.driver_limit_ma == 3.5, 5.0, "the driver limit")
        assert view.engine.plant_settings().current_limit_ma == 3.5
        assert all(ch.sim not in sims for ch in view.engine.channels)  # the plants are rebuilt with it


def test_recording_keeps_the_buffer_and_refuses_a_negative_length(lab):
    with session(lab) as (browser, view), detached(lab, view):
        for _ in range(20):
            view.tick(0.1)
        n = [len(ch.record) for ch in view.engine.channels]
        browser.set_value(view.record_s, -5.0)
        _wait(lambda: view.record_s.value == -5.0, 5.0, "the tampered length")
        view.record(None)
        _wait(lambda: notices(browser, "Recording refused"), 5.0, "the refusal")
        assert [len(ch.record) for ch in view.engine.channels] == n
        browser.set_value(view.record_s, 1.0)
        _wait(lambda: view.record_s.value == 1.0, 5.0, "the length")
        view.record(None)
        assert [len(ch.record) for ch in view.engine.channels] == n  # "Record 1 s" throws nothing away


def test_the_pressure_bars_follow_the_supply(lab):
    with session(lab) as (browser, view), detached(lab, view):
        view.controls["p_supply_pa"][0].value = 400.0  # kPa
        for _ in range(30):
            view.tick(1 / 30)
            view.render()
        ch = view.engine.channels[0]
        bars = view.bars  # six box handles, or one batched mesh of six instances (pa1, pb1, pa2, ...)
        heights = np.asarray(bars.handle.batched_scales)[:, 2] if hasattr(bars, "handle") else [b.scale[2] * 0.01 for b in bars]
        for k, height in enumerate(heights):
            p = ch.last[ch.index[f"p{'ab'[k % 2]}{k // 2 + 1}"]]
            assert height == pytest.approx(max(0.002, 0.3 * (p - 101325.0) / (4.0e5 - 101325.0)), rel=0.05, abs=0.01)


def test_a_checkbox_sent_the_string_false_is_off(lab):
    with session(lab) as (browser, view):
        box, _ = view.controls["friction"]
        browser.set_value(box, "false")
        _wait(lambda: view.engine.settings.friction is False, 5.0, "friction off")
        browser.set_value(box, "TRUE")
        _wait(lambda: view.engine.settings.friction is True, 5.0, "friction on")


def test_wrong_typed_values_are_refused_to_that_student_in_a_short_line(lab, capfd):
    with session(lab) as (browser, view), session(lab) as (other, _):
        settings = view.engine.settings
        browser.set_value(view.controls["k_tau_per_s"][0], "a lot")
        browser.set_value(view.mode, "x" * 10_000_000)
        browser.set_value(view.joint, [1, 2])
        _wait(lambda: len(notices(browser, "Value refused")) >= 3, 20.0, "three refusals")
        assert all(len(body) < 200 for body in notices(browser, "Value refused"))
        assert view.engine.settings == settings
        assert notices(other, "Value refused") == []
    err = capfd.readouterr()
    assert "Traceback" not in err.err and len(err.err) < 100_000


def test_switch_values_are_type_checked_by_the_settings():
    from lab.dashboard.settings import checked

    with pytest.raises(ValueError) as info:
        checked(Settings(), mode="y" * 1_000_000)
    assert len(str(info.value)) < 200
    with pytest.raises(ValueError, match="outside"):
        checked(Settings(), speed=10**400)  # an int too large for a float is out of range, not an OverflowError
    assert np.isfinite(Settings().driver_limit_ma)
