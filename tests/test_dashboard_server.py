"""The dashboard without a browser: the Engine directly, and the viser app through viser's own API.

For the app, a real websocket client speaks viser's protocol (subprotocol ``viser-v<version>``,
one ViewerCameraMessage so the server counts it as connected), so ``on_client_connect`` fires and
a :class:`SessionView` is built on a real ClientHandle. Assigning a handle's ``value`` on the
server fires its callback (BROWSER_TESTING.md); a GuiUpdateMessage sent by the client exercises
the per-client path a browser takes. What the server sends back is decoded (viser's wire format:
two little-endian lengths, a zstd-compressed msgpack payload, raw buffers) to check notifications.
"""

from __future__ import annotations

import contextlib
import io
import math
import socket
import subprocess
import sys
import time
import zipfile
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest
from page_client import PageClient  # tests/ is on sys.path (pytest's rootdir-relative import)

from lab.dashboard.app import MODE_LABELS, LabServer
from lab.dashboard.engine import Engine, advance_engines
from lab.dashboard.settings import PRESETS, RANGES, REBUILD, Settings, checked
from lab.errors import SimulationDiverged
from lab.logs import read_run
from lab.sim.sensors import Sensors
from lab.sim.simulator import TickBatch

VALIDATE_LOG = Path(__file__).resolve().parents[1].parent / "shared" / "tools" / "validate_log.py"
#: computed torque with ω = 1e4 rad/s (25x the slider's top) drives a chamber past its supply in < 1 s
DIVERGING = replace(Settings(), mode="trajectory", outer="computed_torque", omega_rad_s=1.0e4)


def _wait(predicate, timeout_s: float = 10.0, what: str = "the condition"):
    deadline = time.monotonic() + timeout_s
    while not (value := predicate()):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)
    return value


# --- the Engine ---------------------------------------------------------------------------------


@pytest.mark.parametrize("field", sorted(RANGES))
def test_every_range_rejects_out_of_range_nan_bools_and_strings(field):
    lo, hi = RANGES[field]
    span = hi - lo
    for bad in (lo - 0.01 * span - 1e-9, hi + 0.01 * span + 1, math.nan, math.inf, -math.inf, True, False, "1", None):
        with pytest.raises(ValueError, match=field):
            checked(Settings(), **{field: bad})
    # both ends are allowed
    assert getattr(checked(Settings(), **{field: lo}), field) == lo
    assert getattr(checked(Settings(), **{field: hi}), field) == hi


def test_choices_and_switches_are_checked():
    for key, bad in (("mode", "sprint"), ("mode", 1), ("outer", "pid"), ("friction", 1), ("valve_dynamics", "yes")):
        with pytest.raises(ValueError, match=key):
            checked(Settings(), **{key: bad})
    with pytest.raises(ValueError, match="colour"):
        checked(Settings(), colour="red")
    # the defaults themselves pass their own checks
    s = Settings()
    assert checked(s, **{f.name: getattr(s, f.name) for f in fields(Settings)}) == s


def test_integer_settings_must_be_integers():
    for key, bad in (("joint", 1.5), ("joint", 2.0), ("seed", 0.5)):
        with pytest.raises(ValueError, match=key):
            checked(Settings(), **{key: bad})


def test_a_refused_update_changes_nothing():
    e = Engine()
    e.advance(10)
    sims = [ch.sim for ch in e.channels]
    with pytest.raises(ValueError, match="frequency_hz"):
        e.update(k_tau_per_s=100.0, frequency_hz=99.0)
    assert e.settings == Settings()
    assert [ch.sim for ch in e.channels] == sims
    assert e.channels[0].controller.gains.k_tau_per_s == (40.0,) * 3


def test_live_gains_apply_without_rebuilding():
    e = Engine()
    e.advance(50)
    sims = [ch.sim for ch in e.channels]
    t = e.t
    e.update(k_tau_per_s=120.0, kp_ma_per_nm=2.5, frequency_hz=3.0, amplitude_nm=20.0, speed=0.5, force_n=80.0)
    assert [ch.sim for ch in e.channels] == sims and e.t == t
    nonlinear, proportional = (ch.controller for ch in e.channels)
    assert nonlinear.gains.k_tau_per_s == (120.0,) * 3
    assert proportional.gains.kp_ma_per_nm == (2.5,) * 3
    e.advance(50)
    assert e.t == pytest.approx(t + 50 / e.rate_hz)
    # the reference follows the new amplitude and frequency at once
    row = e.channels[0].last
    ix = e.channels[0].index
    assert row[ix["tau_ref1"]] == pytest.approx(20.0 * math.sin(2 * math.pi * 3.0 * row[ix["t"]]))

    e = Engine(Settings(mode="trajectory", outer="computed_torque"))
    e.advance(20)
    sim = e.channels[0].sim
    e.update(omega_rad_s=25.0, lambda_per_s=3.0)
    assert e.channels[0].sim is sim
    assert list(e.channels[0].outer.gains.omega_rad_s) == [25.0] * 3
    e.update(outer="slotine_li")  # the outer law is a plant rebuild
    assert e.channels[0].sim is not sim
    assert list(e.channels[0].outer.gains.lambda_per_s) == [3.0] * 3
    sim = e.channels[0].sim
    e.update(lambda_per_s=12.0)
    assert e.channels[0].sim is sim and list(e.channels[0].outer.gains.lambda_per_s) == [12.0] * 3


@pytest.mark.parametrize(
    "change",
    [
        {"mode": "trajectory"},
        {"mode": "hybrid_force"},
        {"mode": "hold"},
        {"joint": 2},
        {"p_supply_pa": 6.0e5},
        {"valve_dynamics": False},
        {"driver_limit_ma": 4.0},
        {"friction": False},
        {"seed": 7},
    ],
    ids=lambda c: next(iter(c)) + "=" + str(next(iter(c.values()))),
)
def test_plant_options_and_modes_rebuild(change):
    assert set(change) <= set(REBUILD)
    e = Engine()
    e.advance(20)
    sims = [ch.sim for ch in e.channels]
    e.update(**change)
    assert all(ch.sim not in sims for ch in e.channels)
    assert e.t == 0.0
    assert len(e.channels) == (2 if e.settings.mode == "torque_sine" else 1)
    e.advance(5)  # and the new plant runs


def test_same_value_does_not_rebuild():
    e = Engine()
    sims = [ch.sim for ch in e.channels]
    e.update(mode="torque_sine", friction=True, joint=1)
    assert [ch.sim for ch in e.channels] == sims


def test_a_huge_gain_diverges():
    e = Engine(DIVERGING)
    with pytest.raises(SimulationDiverged, match="diverged"):
        e.advance(1000)  # 2 s; it goes at about 0.7 s


def test_engines_stepped_together_equal_each_stepped_alone_and_a_divergence_stays_its_own():
    """advance_engines (a loop pass's group): one compiled call for several sessions' simulations,
    each its own number of ticks; records, display rows and force estimates equal each engine
    stepped alone, bit for bit, past the end of a noise block; a diverging engine, one that
    fails otherwise, or one whose job breaks the group's call, is returned with its error and the
    others go on (stepped once)."""
    modes = ("torque_sine", "trajectory", "hybrid_force")
    together, alone = ([Engine(Settings(mode=m)) for m in modes] for _ in range(2))
    bad, broken = Engine(DIVERGING), Engine()

    def boom(n_ticks):
        raise RuntimeError("a bug in one session")

    broken.channels[1].begin = boom
    odd = Engine()  # a job the compiled core cannot take: the group's one call fails, then each runs alone
    odd.channels[0].begin = lambda n_ticks: ("not a job",)
    batch, diverged = TickBatch(), []
    for pass_ in range(220):
        plan = [(e, 20 + 7 * k) for k, e in enumerate(together)] + ([(bad, 25)] if not diverged else [])
        failed = advance_engines(plan + [(broken, 20)] * (pass_ == 0) + [(odd, 20)] * (pass_ == 1), batch)
        assert isinstance(failed.pop(broken, None), RuntimeError) == (pass_ == 0)
        assert (failed.pop(odd, None) is not None) == (pass_ == 1)
        diverged += [(e, bad.t, err) for e, err in failed.items()]
        for (_, n), e in zip(plan, alone):
            e.advance(n)
    assert len(diverged) == 1 and diverged[0][0] is bad and 0.3 < diverged[0][1] < 1.5, diverged
    assert isinstance(diverged[0][2], SimulationDiverged)
    assert together[0].channels[0].sim.n > Sensors.BLOCK  # a new noise block was drawn on the way
    for a, b in zip(together, alone):
        for ca, cb in zip(a.channels, b.channels, strict=True):
            assert ca.sim.n == cb.sim.n and ca.sim.x == cb.sim.x
            for ring in ("record", "display", "derived_values"):
                np.testing.assert_array_equal(getattr(ca, ring).view(), getattr(cb, ring).view(), err_msg=ring)
    assert len(together[2].channels[0].derived_values) == together[2].channels[0].display.capacity


def test_the_twin_torque_channels_share_the_reference():
    e = Engine(replace(Settings(), joint=2))
    e.advance(400)
    nl, pr = ({k: v for k, v in ch.columns().items()} for ch in e.channels)
    np.testing.assert_array_equal(nl["t"], pr["t"])
    for j in (1, 2, 3):
        np.testing.assert_array_equal(nl[f"tau_ref{j}"], pr[f"tau_ref{j}"])
    assert np.ptp(nl["tau_ref2"]) > 15.0 and np.ptp(nl["tau_ref1"]) == 0.0  # the sine is on joint 2 only
    # different laws, so different pressures
    assert np.max(np.abs(nl["pa2"] - pr["pa2"])) > 1e3


def test_a_small_k_makes_the_nonlinear_error_grow_and_leaves_the_proportional_one():
    errors = {}
    for k in (40.0, 1.0):
        e = Engine(replace(Settings(), k_tau_per_s=k))
        e.advance(1500)
        errors[k] = e.torque_errors()
    assert errors[1.0]["nonlinear"][0] > 2.0 * errors[40.0]["nonlinear"][0], errors
    assert errors[1.0]["proportional"] == pytest.approx(errors[40.0]["proportional"], rel=1e-12)
    # Fig. 4 at 1 Hz: the nonlinear law beats the proportional one by an order of magnitude
    assert errors[40.0]["nonlinear"][0] < 0.1 * errors[40.0]["proportional"][0], errors


@pytest.mark.parametrize("mode", ["torque_sine", "trajectory", "hybrid_force", "hold"])
def test_recording_zip_holds_valid_runs(mode, tmp_path):
    e = Engine(Settings(mode=mode))
    e.advance(300)
    with zipfile.ZipFile(io.BytesIO(e.recording_zip())) as z:
        names = sorted(z.namelist())
        z.extractall(tmp_path)
    stems = ["nonlinear", "proportional"] if mode == "torque_sine" else [mode]
    assert names == sorted(f"{s}.{x}" for s in stems for x in ("csv", "json"))
    csvs = [tmp_path / f"{s}.csv" for s in stems]
    for path in csvs:
        run = read_run(path)
        assert run.n_samples == 300
        assert run.t[0] == 0.0 and np.all(np.diff(run.t) > 0)
        assert run.experiment == {"torque_sine": "torque_sine", "hold": "free"}.get(mode, mode)
        assert run.has("fz") == (mode == "hybrid_force")
        assert np.all((run.pa > 5e4) & (run.pa < 1.2e6))
    if VALIDATE_LOG.exists():
        out = subprocess.run([sys.executable, str(VALIDATE_LOG), *map(str, csvs)], capture_output=True, text=True)
        assert out.returncode == 0, out.stdout + out.stderr


def test_an_empty_recording_is_an_empty_zip():
    with zipfile.ZipFile(io.BytesIO(Engine().recording_zip())) as z:
        assert z.namelist() == []


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_use_known_fields_and_valid_values(name):
    preset = PRESETS[name]
    assert set(preset) <= {f.name for f in fields(Settings)}
    s = checked(Settings(), **preset)
    e = Engine()
    e.update(**preset)
    assert e.settings == s
    assert all(getattr(e.settings, k) == v for k, v in preset.items())
    e.advance(100)  # and it runs


# --- the app through a browser-less viser client --------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeBrowser(PageClient):
    """A connected client on ``port`` that changes inputs by their handle, as a test holds them."""

    def __init__(self, port: int) -> None:
        super().__init__(f"ws://127.0.0.1:{port}")

    def set_value(self, handle, value) -> None:
        """What a browser sends when the user changes an input."""
        super().set_value(handle._impl.uuid, value)

    def notifications(self) -> list[str]:
        return [m["props"]["title"] for m in self.messages("NotificationShowMessage")]

    def markdown(self) -> list[str]:
        return [m["props"]["_markdown"] for m in self.messages("GuiMarkdownMessage")]


@pytest.fixture(scope="module")
def lab():
    server = LabServer(port=_free_port(), max_sessions=4)
    yield server
    server.stop()


@contextlib.contextmanager
def session(lab: LabServer):
    """A connected client and its SessionView."""
    before = set(lab.sessions)
    browser = FakeBrowser(lab.server.get_port())
    try:
        new = _wait(lambda: set(lab.sessions) - before, 10.0, "on_client_connect to build a session")
        (cid,) = new
        yield browser, lab.sessions[cid]
    finally:
        browser.close()
    _wait(lambda: cid not in lab.sessions, 10.0, "the session to go on disconnect")


@contextlib.contextmanager
def detached(lab: LabServer, view):
    """Take ``view`` out of the server's loop so a test can tick and render it by hand."""
    with lab._lock:
        cid = next(k for k, v in lab.sessions.items() if v is view)
        del lab.sessions[cid]
    time.sleep(0.05)  # let a loop pass that already holds the view finish
    try:
        yield view
    finally:
        with lab._lock:
            lab.sessions[cid] = view


def test_a_connection_builds_a_running_session(lab):
    with session(lab) as (browser, view):
        assert view.engine.settings == Settings()
        t0 = view.engine.t
        _wait(lambda: view.engine.t > t0 + 0.2, 5.0, "the loop to step the session")
        _wait(lambda: any("pneumatic-lab" in m for m in browser.markdown()), 5.0, "the page's markdown")
        assert view.controls["k_tau_per_s"][0].value == 40.0
        assert view.plot_torque.visible and not view.plot_force.visible and not view.plot_track.visible


def test_a_mystery_running_when_lesson_5_opens_stays_and_other_lessons_take_it_out(lab):
    """A teacher may start the mystery before the class opens lesson 5: it stays there (moved on to
    an effect the lesson can show, here from seed 7's leak); lesson 1 needs the plain plant."""
    from lab.sim.mystery import draw_mystery

    with session(lab) as (browser, view):
        view.start_mystery(7)
        assert view.engine.settings.mystery_seed == 7 and draw_mystery(7).effect == "leakage"
        five = next(k for k, les in enumerate(view.lesson.lessons) if les.number == 5)
        view.lesson.open(five)
        kept = view.engine.settings.mystery_seed
        effects = view.lesson.lesson.mystery_effects
        assert kept > 7 and draw_mystery(kept).effect in effects
        assert all(draw_mystery(s).effect not in effects for s in range(7, kept))
        one = next(k for k, les in enumerate(view.lesson.lessons) if les.number == 1)
        view.lesson.open(one)
        assert view.engine.settings.mystery_seed == -1 and "taken out: lesson 1 starts" in view.diagnose.mystery_text.content


def test_setting_a_handle_fires_its_callback(lab):
    with session(lab) as (browser, view):
        sims = [ch.sim for ch in view.engine.channels]
        view.controls["k_tau_per_s"][0].value = 100.0
        assert view.engine.settings.k_tau_per_s == 100.0
        assert view.engine.channels[0].controller.gains.k_tau_per_s == (100.0,) * 3
        assert [ch.sim for ch in view.engine.channels] == sims  # live: no rebuild
        view.controls["frequency_hz"][0].value = 5.0
        assert view.engine.settings.frequency_hz == 5.0
        view.controls["p_supply_pa"][0].value = 500.0  # the slider is in kPa
        assert view.engine.settings.p_supply_pa == pytest.approx(5.0e5)
        assert all(ch.sim not in sims for ch in view.engine.channels)  # a plant option rebuilds
        view.controls["friction"][0].value = False
        assert view.engine.settings.friction is False


def test_an_out_of_range_value_is_refused_and_the_slider_put_back(lab):
    with session(lab) as (browser, view):
        k = view.controls["k_tau_per_s"][0]
        k.value = 1000.0  # past the slider's 400, as a tampered client could send
        assert view.engine.settings.k_tau_per_s == 40.0
        assert k.value == 40.0
        _wait(lambda: "Value refused" in browser.notifications(), 5.0, "the 'Value refused' notification")


def test_a_client_message_changes_only_its_own_session(lab):
    with session(lab) as (b1, v1), session(lab) as (b2, v2):
        assert v1 is not v2 and v1.engine is not v2.engine
        b1.set_value(v1.controls["k_tau_per_s"][0], 7.0)
        b1.set_value(v1.controls["frequency_hz"][0], 5.0)
        _wait(lambda: v1.engine.settings.frequency_hz == 5.0, 5.0, "tab 1's frequency")
        assert v1.engine.settings.k_tau_per_s == 7.0
        assert v2.engine.settings == Settings()
        # a handle of tab 1 sent by tab 2 is not tab 2's: nothing changes anywhere
        b2.set_value(v1.controls["amplitude_nm"][0], 3.0)
        time.sleep(0.3)
        assert v1.engine.settings.amplitude_nm == 10.0 and v2.engine.settings.amplitude_nm == 10.0


def test_preset_and_mode_dropdowns(lab):
    with session(lab) as (browser, view):
        view.preset.value = "Press 50 N"
        s = view.engine.settings
        assert (s.mode, s.force_n) == ("hybrid_force", 50.0)
        assert view.mode.value == MODE_LABELS["hybrid_force"]
        assert view.plot_force.visible and not view.plot_torque.visible and view.table.visible
        assert view.controls["force_n"][0].visible and view.controls["force_n"][0].value == 50.0
        assert not view.controls["frequency_hz"][0].visible
        view.mode.value = MODE_LABELS["trajectory"]
        assert view.engine.settings.mode == "trajectory"
        assert view.plot_track.visible and view.outer.visible and not view.table.visible
        view.preset.value = "Fig. 4 at 5 Hz"
        s = view.engine.settings
        assert (s.mode, s.frequency_hz, s.kp_ma_per_nm) == ("torque_sine", 5.0, 1.5)
        assert view.controls["kp_ma_per_nm"][0].value == 1.5 and view.controls["frequency_hz"][0].value == 5.0
        assert view.mode.value == MODE_LABELS["torque_sine"]


def test_render_pushes_consistent_plots_and_numbers(lab):
    with session(lab) as (browser, view), detached(lab, view):
        for _ in range(40):
            view.tick(1 / 30)
            view.render()
        data = view.plot_torque.data
        assert len({len(a) for a in data}) == 1 and len(data[0]) > 50
        assert np.all(np.diff(data[0]) > 0)
        assert all(np.all(np.isfinite(a)) for a in data)
        assert "| nonlinear |" in view.numbers.content and "| proportional |" in view.numbers.content
        pressure = view.plot_pressure.data
        assert len({len(a) for a in pressure}) == 1 and all(np.all((a > 100) & (a < 800)) for a in pressure[1:])


def _run_hybrid(view, n_frames: int) -> None:
    view.preset.value = "Press 50 N"
    for _ in range(n_frames):
        view.tick(1 / 30)
        view.render()


def test_the_force_plot_estimate_is_finite_and_on_the_display_times(lab):
    with session(lab) as (browser, view), detached(lab, view):
        _run_hybrid(view, 60)
        t, command, sensor, estimate = view.plot_force.data
        assert np.all(np.isfinite(command)) and np.all(np.isfinite(sensor))
        assert np.all(np.isfinite(estimate)), f"{np.isnan(estimate).sum()} NaN of {len(estimate)}"


def test_the_force_arrows_stand_above_the_table(lab):
    with session(lab) as (browser, view), detached(lab, view):
        _run_hybrid(view, 45)
        assert view.forces.visible
        segments = np.asarray(view.forces.points)
        table_top = view.table.position[2] + 0.01
        assert np.all(segments[:, :, 2] >= table_top - 1e-3), segments[:, :, 2]


def test_a_diverging_session_is_reset_and_notified(lab):
    with session(lab) as (browser, view), detached(lab, view):
        with view.lock:
            view.engine.settings = DIVERGING
            view.engine.rebuild()
        channels = view.engine.channels
        for _ in range(200):  # 0.1 s of wall time per call, up to 20 s of simulation
            view.tick(0.1)
            if view.diverged:
                break
        assert view.diverged == 1
        assert view.engine.channels is not channels and view.engine.t == 0.0  # rebuilt from its start
        view.render()  # nothing to draw yet, and no exception
        _wait(lambda: "The simulation diverged and was reset" in browser.notifications(), 5.0, "the divergence notification")


def test_one_session_diverging_does_not_stop_the_others(lab):
    with session(lab) as (b1, bad), session(lab) as (b2, good):
        with bad.lock:
            bad.engine.settings = DIVERGING
            bad.engine.rebuild()
        t_good, wall = good.engine.t, time.monotonic()
        _wait(lambda: bad.diverged >= 2, 20.0, "the loop to reset the diverging session twice")
        elapsed = time.monotonic() - wall
        assert good.diverged == 0
        assert good.engine.t - t_good > 0.3 * elapsed  # it kept running (at least 30 % of real time)
        assert "The simulation diverged and was reset" in b1.notifications()
        assert "The simulation diverged and was reset" not in b2.notifications()


def test_record_keeps_the_last_seconds_asked_for(lab):
    with session(lab) as (browser, view), detached(lab, view):
        for _ in range(20):
            view.tick(0.1)  # 2 s
        view.record_s.value = 1.0
        with zipfile.ZipFile(io.BytesIO(view.recording_zip())) as z:
            assert sorted(len(z.read(n).decode().splitlines()) - 1 for n in z.namelist() if n.endswith(".csv")) == [500, 500]
        view.record(None)
        assert all(len(ch.record) >= 1000 for ch in view.engine.channels)  # the buffer stays whole
        _wait(lambda: browser.messages("FileTransferStartDownload"), 5.0, "the download")


def test_the_session_cap():
    capped = LabServer(port=_free_port(), max_sessions=1)
    try:
        with session(capped) as (first, view):
            second = FakeBrowser(capped.server.get_port())
            try:
                _wait(lambda: "The lab is full" in second.notifications(), 10.0, "the 'lab is full' notification")
                assert any("The lab is full" in m for m in second.markdown())
                assert list(capped.sessions.values()) == [view]
            finally:
                second.close()
        # the seat frees when the first tab leaves, and keeps its number (viser's client ids are 0, 1, 2)
        with session(capped) as (third, view3):
            assert view3 is not view and view.seat == view3.seat == 1
    finally:
        capped.stop()


def test_viser_race_drops_a_frame_quietly_and_other_failures_are_printed(capsys):
    from lab.dashboard.app import viser_race_dropped

    class View:
        def __init__(self, error):
            self.error, self.frames = error, 0

        def render(self, plots):
            if self.error is not None:
                raise self.error
            self.frames += 1

    ok = View(None)
    assert viser_race_dropped(ok, True) is False and ok.frames == 1
    assert viser_race_dropped(View(RuntimeError("deque mutated during iteration")), True) is True
    assert "Traceback" not in capsys.readouterr().err
    assert viser_race_dropped(View(RuntimeError("something else")), True) is False
    assert viser_race_dropped(View(ValueError("bad")), False) is False
    err = capsys.readouterr().err
    assert err.count("Traceback") == 2 and "something else" in err and "ValueError: bad" in err
