"""The class's tools without a browser: the teacher's page (token, seats, notice, mystery), the
lab report, and what the plant can deliver (the capacity notice)."""

from __future__ import annotations

import json
import re
import urllib.error
import urllib.request
from dataclasses import asdict, replace
from types import SimpleNamespace
from urllib.parse import urlencode

import numpy as np
import pytest

from lab.dashboard.capacity import max_normal_force_n, torque_capacity_nm
from lab.dashboard.engine import Engine
from lab.dashboard.lab_report import report_html, snapshot
from lab.dashboard.lesson_panel import CheckResult
from lab.dashboard.settings import Settings, describe
from lab.dashboard.teacher import Teacher
from lab.lessons import discover_lessons
from lab.model.arm import ArmModel
from lab.params import load_params
from lab.sim.mystery import draw_mystery, seed_among


class _Seat:
    """What the teacher reads of a seat: its engine, lesson panel, and what it is sent."""

    def __init__(self, seat: int) -> None:
        self.seat = seat
        self.engine = SimpleNamespace(t=3.0, settings=Settings())
        self.paused = False
        self.notices: list[str] = []
        self.mysteries: list[int] = []
        self.lesson = SimpleNamespace(
            summary=lambda: {"lesson": "6. A tuning challenge", "step": "1 of 2", "passed": [6], "checks": 1},
            results=[CheckResult(6, "A tuning challenge", "...", True, "ok", "torque_sine", {}, 4.0, 0.0, 1.0)],
        )

    def notice(self, text: str) -> None:
        self.notices.append(text)

    def start_mystery(self, seed: int) -> None:
        self.mysteries.append(seed)
        self.engine.settings = replace(self.engine.settings, mystery_seed=seed)


@pytest.fixture()
def teacher():
    seats = [_Seat(1), _Seat(2)]  # viser's client ids 40 and 41: tabs came and went before
    lab = SimpleNamespace(
        seats=lambda: [(40 + k, s) for k, s in enumerate(seats)], max_sessions=12, lessons=discover_lessons(), class_mystery=None
    )
    t = Teacher(lab, "127.0.0.1", 0)
    yield t, seats
    t.stop()


def _get(url: str) -> tuple[int, str]:
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode()


def _post(t: Teacher, what: str, **form) -> int:
    req = urllib.request.Request(f"http://127.0.0.1:{t.port}/teacher/{what}", data=urlencode(form).encode(), method="POST")
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


def test_the_teacher_page_needs_the_token(teacher):
    t, seats = teacher
    assert len(t.token) >= 20 and re.fullmatch(r"[A-Za-z0-9_-]+", t.token)
    code, page = _get(t.url("127.0.0.1"))
    assert code == 200 and page.count("6. A tuning challenge") == 2 and "1 change(s)" in page
    for bad in ("", "?token=", f"?token={t.token[:-1]}", f"?token={t.token}x"):
        assert _get(f"http://127.0.0.1:{t.port}/teacher{bad}")[0] == 403, bad
    code, body = _get(t.url("127.0.0.1").replace("/teacher?", "/teacher/seats.json?"))
    assert code == 200 and [s["challenge"] for s in json.loads(body)] == [{"lesson 6, torque_sine": 1.0}] * 2
    assert Teacher(SimpleNamespace(seats=list), "127.0.0.1", 0).token != t.token  # drawn afresh


def test_the_teacher_page_numbers_the_seats_as_their_tabs_do(teacher):
    t, _ = teacher
    page = _get(t.url("127.0.0.1"))[1]
    assert re.findall(r"<tr><td>(\d+)</td>", page) == ["1", "2"]
    body = _get(t.url("127.0.0.1").replace("/teacher?", "/teacher/seats.json?"))[1]
    assert [s["seat"] for s in json.loads(body)] == [1, 2]


def test_notice_and_mystery_reach_every_seat_only_with_the_token(teacher):
    t, seats = teacher
    assert _post(t, "notice", token="wrong", message="hi") == 403
    assert all(not s.notices for s in seats)
    assert 'id="sent"' not in _get(t.url("127.0.0.1"))[1]
    _post(t, "notice", token=t.token, message="Five minutes left")
    assert [s.notices for s in seats] == [["Five minutes left"]] * 2
    assert re.search(r"Done, \d\d:\d\d:\d\d: notice sent to 2 seats: .Five minutes left", _get(t.url("127.0.0.1"))[1])
    assert _post(t, "mystery", token=t.token, seed="-3") == 400
    assert _post(t, "mystery", token="wrong", seed="7") == 403
    _post(t, "mystery", token=t.token, seed="9")  # a payload: lesson 5 can show it
    _post(t, "mystery", token=t.token, seed="7")  # a leak, which it cannot: the next seed that it can
    lesson5 = next(les for les in discover_lessons() if les.number == 5)
    assert [s.mysteries for s in seats] == [[9, seed_among(7, lesson5.mystery_effects)]] * 2
    assert draw_mystery(7).effect == "leakage" and seats[0].mysteries[1] > 7
    page = _get(t.url("127.0.0.1"))[1]  # the teacher sees it done, and the answer folded away
    moved = seats[0].mysteries[1]
    assert f"mystery seed {moved} started on 2 seats (seed 7 hides an effect lesson 5 cannot show" in page
    assert "<details><summary>The answer" in page and draw_mystery(moved).reveal() in page
    assert t.lab.class_mystery == moved  # tabs that open later get it too
    assert _post(t, "mystery", token=t.token, seed="end") == 200  # (after the redirect)
    assert [s.mysteries[-1] for s in seats] == [-1, -1] and t.lab.class_mystery is None
    assert "mystery plant ended on 2 seats" in _get(t.url("127.0.0.1"))[1]
    seats[0].start_mystery(5)  # a student's own mystery (the Diagnose tab): the teacher's End leaves it
    _post(t, "mystery", token=t.token, seed="9")
    seats[0].start_mystery(5)
    _post(t, "mystery", token=t.token, seed="end")
    assert [s.engine.settings.mystery_seed for s in seats] == [5, -1]
    assert "ended on 1 seat" in _get(t.url("127.0.0.1"))[1]
    top = seed_among(2**31 - 2, lesson5.mystery_effects)  # the form's largest seed: still a valid one
    assert 0 <= top < 2**31 - 1 and draw_mystery(top).effect in lesson5.mystery_effects


def test_the_lab_report_holds_settings_runs_lessons_and_the_diagnosis():
    engine = Engine(Settings(frequency_hz=2.0))
    engine.advance(1000)
    run = snapshot(engine)
    assert run is not None and run.mode == "torque_sine" and {r[0] for r in run.table[1]} == {"nonlinear", "proportional"}
    lessons = discover_lessons()
    checks = [
        CheckResult(2, lessons[1].title, lessons[1].objective.text, True, "Nonlinear peak error 9 %", "torque_sine", {}, 5.0, 0.0)
    ]
    diagnosis = {
        "verdict": {"effect": "friction", "joints": [1], "shrink": 0.8},
        "nominal": {"model": "bench plant", "known": [{"effect": "friction", "spec": "friction", "params": {"coulomb_nm": 1}}]},
        "candidates": [
            {"effect": "friction", "joints": [1], "gap_before": 1.0, "gap_after": 0.2, "shrink": 0.8, "significant": True}
        ],
    }
    page = report_html(asdict(engine.settings), [run], lessons, checks, diagnosis)
    assert page.count("<img") == 1 and "frequency [Hz]" in page and "Verdict: friction" in page
    assert "Compared against: bench plant; known effects: friction" in page and "{" not in page.split("Compared")[1][:80]
    assert "Nonlinear peak error 9 %" in page and page.count("not checked") == len(lessons) - 1
    assert "http://" not in page and "https://" not in page  # offline: nothing to fetch


def test_describe_reads_a_steps_settings():
    assert describe({"p_supply_pa": 4.0e5, "friction": False}) == "supply [kPa abs] 400, seal friction off"
    assert describe({}) == "nothing"
    # the page's names, not the identifiers
    words = describe({"mode": "trajectory", "outer": "slotine_li"})
    assert words == "experiment Five-pose trajectory, outer loop Slotine-Li (33)"


def test_the_capacities_follow_the_supply():
    params, arm = load_params(), ArmModel()
    cap = torque_capacity_nm(params, params.air.p_supply_pa)
    c = params.cylinders[0]
    assert cap[0] == pytest.approx(c.pulley_radius_m * c.area_m2 * (params.air.p_supply_pa - params.air.p_atm_pa))
    forces = [max_normal_force_n(arm, params, p) for p in (3.0e5, 5.0e5, params.air.p_supply_pa)]
    assert np.all(np.diff(forces) > 0)
    # the paper: 220 N is just under the maximum at the nominal supply (E4 uses up to 94 % of a joint)
    assert 220.0 < forces[-1] < 220.0 / 0.9
    # the impossible command: 240 N at 300 kPa is far beyond the arm
    assert forces[0] < 240.0


def test_a_short_plot_window_carries_every_display_row():
    """Three periods of a 5 Hz sine (0.6 s, 61 display rows at 100 Hz) are plotted row by row,
    so the phase lag of lesson 2 is drawn from a point every 10 ms; the 5 s window keeps every
    2nd row (PLOT_POINTS); the rows are the newest ones, on a stride fixed from frame to frame."""
    from lab.dashboard.render import PLOT_POINTS, plot_rows
    from lab.dashboard.ring import Ring

    ring = Ring(500, 1)
    for k in range(1234):
        ring.append([k])
    rows, stride = plot_rows(ring, 61)
    assert stride == 1 and list(rows[:, 0]) == list(range(1173, 1234))
    rows, stride = plot_rows(ring, 501)
    assert stride == 2 and len(rows) == PLOT_POINTS and rows[-1, 0] == 1232 and np.all(rows[:, 0] % 2 == 0)
    ring.append([1234])
    assert plot_rows(ring, 501)[0][-1, 0] == 1234  # the same rows a frame later, one newer
