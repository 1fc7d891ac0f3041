"""Every lesson runs as a script (--headless --out DIR) and its objective judges a live session."""

import subprocess
import sys
from pathlib import Path

import pytest

from lab.dashboard.engine import Engine
from lab.dashboard.settings import Settings
from lab.lessons import LESSONS_DIR, Step, discover_lessons

ROOT = Path(__file__).resolve().parents[1]
LESSON_FILES = sorted(LESSONS_DIR.glob("[0-9][0-9]_*.py"))


def test_lessons_are_numbered_and_complete():
    lessons = discover_lessons()
    assert [les.number for les in lessons] == sorted({les.number for les in lessons})
    assert len(lessons) == len(LESSON_FILES) >= 5
    for les in lessons:
        assert les.title and les.goals and les.steps and les.questions and les.objective.text
        for step in les.steps:
            Settings(**{k: v for k, v in step.settings.items()})  # every step sets real settings


@pytest.mark.parametrize("path", LESSON_FILES, ids=[p.stem for p in LESSON_FILES])
def test_lesson_script_runs_headless(path, tmp_path):
    proc = subprocess.run(
        [sys.executable, str(path), "--headless", "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "[ok]" in proc.stdout and "FAIL" not in proc.stdout
    assert list(tmp_path.glob("*.png")), "the lesson saved no figure"


def _lesson(number):
    return next(les for les in discover_lessons() if les.number == number)


def test_torque_lesson_objective_fails_then_passes():
    les = _lesson(2)
    engine = Engine(Settings())
    ok, feedback = les.objective.check(engine)
    assert not ok and "5 Hz" in feedback
    engine.update(frequency_hz=5.0)
    engine.advance(1500)
    ok, feedback = les.objective.check(engine)
    assert not ok and "target < 12 %" in feedback, feedback  # the paper's K = 40/s: about 15 %
    engine.update(k_tau_per_s=80.0)  # the student's tuning (step 4): the error decays twice as fast
    engine.advance(1500)
    ok, feedback = les.objective.check(engine)
    assert ok, feedback
    engine.update(k_tau_per_s=2.0)  # almost no feedback: the error grows past the objective
    engine.advance(1500)
    ok, _ = les.objective.check(engine)
    assert not ok


def test_challenge_counts_changes():
    les = _lesson(6)
    engine = Engine(Settings(frequency_hz=5.0))
    engine.advance(1500)
    ok, feedback = les.objective.check(engine)
    assert not ok and "0 change" in feedback  # K = 40 gives about 15 %
    engine.update(k_tau_per_s=120.0)
    engine.advance(1500)
    ok, feedback = les.objective.check(engine)
    assert not ok and "Part 1 of 2 met" in feedback and "1 change(s): K [1/s]" in feedback, feedback
    engine.update(mode="trajectory", lambda_per_s=16.0)
    engine.advance(4500)
    ok, feedback = les.objective.check(engine)
    assert ok and "both parts with 2 change(s) in all (K [1/s], Λ [1/s])" in feedback, feedback
    engine.update(k_tau_per_s=40.0)  # K put back after its part was met still counts
    assert les.objective.score(engine) == 2.0


# --- a class goes through the lessons: each from its own baseline, its steps a path to its objective ---

from dataclasses import asdict, fields  # noqa: E402

from lab.dashboard.settings import PRESETS, SESSION_OWN, complete  # noqa: E402

#: the student's own tuning after a lesson's steps (lesson 6 is a challenge: the steps set the scene)
TUNING = {6: [{"k_tau_per_s": 120.0}, {"lambda_per_s": 16.0}]}
SIM_S = {1: 4.0, 2: 4.0, 3: 9.0, 4: 4.0, 6: 9.0, 7: 4.0}


def test_every_lesson_starts_from_complete_settings():
    every = {f.name for f in fields(Settings)} - set(SESSION_OWN)
    for les in discover_lessons():
        start = les.start()
        assert set(start) == every, les.number
        assert Settings(**start) == Settings(**{**asdict(Settings()), **les.baseline}), les.number


@pytest.mark.parametrize("number", sorted(SIM_S))
def test_a_lessons_steps_lead_to_its_objective_whatever_came_before(number):
    """Lesson ``number`` after a tab left every setting elsewhere: its baseline, then its steps
    (and lesson 6's tuning), and the objective passes; no step undoes the objective. Without
    tuning, the objective is not met before the last step: the steps are what gets there."""
    les = _lesson(number)
    engine = Engine(Settings(mode="hybrid_force", p_supply_pa=4.0e5, friction=False, valve_dynamics=False, k_tau_per_s=5.0))
    engine.update(**les.start())
    engine.rebuild()
    tuning = TUNING.get(number, [])
    if not tuning:
        engine.advance(int(SIM_S[number] * engine.rate_hz))
        ok, feedback = les.objective.check(engine)
        assert not ok, (number, "met at the lesson's start", feedback)
    for k, step in enumerate(les.steps):
        engine.update(**step.settings)
        if k < len(tuning):  # lesson 6: each part met in turn, the objective with the last
            engine.update(**tuning[k])
            engine.advance(int(SIM_S[number] * engine.rate_hz))
            ok, feedback = les.objective.check(engine)
            assert ok == (k == len(tuning) - 1) and (ok or f"Part {k + 1} of 2 met" in feedback), (number, k, feedback)
        elif k < len(les.steps) - 1:
            engine.advance(int(SIM_S[number] * engine.rate_hz))
            ok, feedback = les.objective.check(engine)
            assert not ok, (number, f"met after step {k + 1} of {len(les.steps)}", feedback)
    engine.advance(int(SIM_S[number] * engine.rate_hz))
    ok, feedback = les.objective.check(engine)
    assert ok, (number, feedback)


def test_lesson2_no_step_turns_the_realistic_valve_off():
    les = _lesson(2)
    for step in les.steps:
        assert step.settings.get("valve_dynamics", True) and step.settings.get("driver_limit_ma", 10.0) == 10.0


def test_presets_are_complete_so_order_does_not_matter():
    every = {f.name for f in fields(Settings)} - set(SESSION_OWN)
    for name, preset in PRESETS.items():
        assert set(preset) == every, name
    a, b = Engine(), Engine()
    a.update(**PRESETS["Ideal valve, 5 Hz"])
    a.update(**PRESETS["Fig. 4 at 5 Hz"])
    b.update(**PRESETS["Fig. 4 at 5 Hz"])
    assert a.settings == b.settings and a.settings.valve_dynamics and a.settings.driver_limit_ma == 10.0
    assert complete() == {k: v for k, v in asdict(Settings()).items() if k not in SESSION_OWN}


def test_lesson5_feedback_names_what_the_runs_could_not_show():
    """A verdict of none is not a pass, and the feedback passes on what the diagnosis says the
    runs could not show (without naming the hidden effect itself) and the steps that exercise it."""
    les = _lesson(5)
    engine = Engine(Settings(mode="trajectory", mystery_seed=1))  # seed 1: a flow saturation on joint 3
    reason = {"effect": "flow_saturation", "reason": "|i| never above 4.3 mA on the held-out data"}
    engine.last_diagnosis = {"verdict": {"effect": "none", "joints": [], "shrink": 0.0, "not_exercised": [reason]}}
    ok, feedback = les.objective.check(engine)
    assert not ok and "could not show: flow_saturation" in feedback and "steps 4-6" in feedback, feedback
    engine.last_diagnosis = {"verdict": {"effect": "flow_saturation", "joints": [3], "shrink": 0.99, "not_exercised": []}}
    ok, feedback = les.objective.check(engine)
    assert ok and "flow_saturation" in feedback, feedback
    # the hard sines of steps 4-6 are on every joint in turn
    assert [st.settings.get("joint") for st in les.steps[3:]] == [1, 2, 3]


def test_a_mystery_started_in_lesson_5_hides_an_effect_its_recordings_show():
    from types import SimpleNamespace

    from lab.dashboard.diagnose_panel import DiagnosePanel
    from lab.sim.mystery import draw_mystery

    les = _lesson(5)
    seeds = []
    panel = object.__new__(DiagnosePanel)  # only what start_mystery touches
    panel.view = SimpleNamespace(lesson=SimpleNamespace(lesson=les), set=lambda mystery_seed: seeds.append(mystery_seed))
    panel.mystery_text = SimpleNamespace(content="")
    for _ in range(40):
        panel.start_mystery()
    drawn = {draw_mystery(s).effect for s in seeds}
    assert drawn <= set(les.mystery_effects) and len(drawn) >= 3, drawn
    assert "leakage" not in les.mystery_effects


# --- the lesson panel's buttons, without a browser: a stand-in for viser's GUI ---


class _Handle:
    def __init__(self, label: str = "", **kw) -> None:
        self.label, self.value, self.content = label, kw.get("initial_value"), ""
        self.visible, self.disabled, self.callbacks = True, kw.get("disabled", False), []

    def on_click(self, fn):
        self.callbacks.append(fn)

    on_update = on_click

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


class _Gui:
    def __init__(self) -> None:
        self.handles: dict[str, _Handle] = {}

    def _add(self, label="", *args, **kw):
        handle = _Handle(label, **kw)
        self.handles.setdefault(label, handle)
        return handle

    add_dropdown = add_button = add_folder = _add

    def add_markdown(self, content=""):
        return _Handle()


def _panel(lessons):
    from threading import Lock, RLock
    from types import SimpleNamespace

    from lab.dashboard.lesson_panel import LessonPanel

    applied = []
    gui = _Gui()
    view = SimpleNamespace(
        client=SimpleNamespace(gui=gui, add_notification=lambda *a, **k: None),
        restart=lambda settings, mystery_seed: applied.append(("restart", settings)),
        apply=lambda settings: applied.append(("apply", settings)),
        lock=Lock(),
        changes=RLock(),
        engine=SimpleNamespace(settings=SimpleNamespace(mystery_seed=-1), lesson_state={}),
    )
    return LessonPanel(view, lessons), gui.handles, applied


def _press(handles, name):
    assert not handles[name].disabled, f"{name} is disabled"
    for fn in handles[name].callbacks:
        fn(None)


def test_previous_is_disabled_on_the_first_step_and_next_on_the_last():
    les = _lesson(2)
    panel, buttons, _ = _panel([les])
    assert set(buttons) >= {"Previous", "Apply this step", "Next", "Check my objective"}
    panel.open(0)
    assert buttons["Previous"].disabled and not buttons["Next"].disabled
    for k in range(1, len(les.steps)):
        _press(buttons, "Next")
        assert panel.step == k and not buttons["Previous"].disabled
        assert buttons["Next"].disabled == (k == len(les.steps) - 1)
    assert "Step 4 of 4." in panel.step_text.content
    _press(buttons, "Apply this step")
    assert panel.feedback.content.startswith("*Step 4 of lesson 2 applied: K_P")
    _press(buttons, "Previous")
    assert panel.step == len(les.steps) - 2 and not buttons["Next"].disabled


def test_a_step_without_settings_says_so_and_applies_nothing():
    """A step without settings (lesson 5's "press Diagnose") does not claim "applied: nothing"."""
    from dataclasses import replace

    les = _lesson(1)
    reading = replace(les, steps=(*les.steps, Step("Read the paper's section 4.4.")))
    panel, buttons, applied = _panel([reading])
    panel.open(0)
    for _ in range(len(les.steps)):
        _press(buttons, "Next")
    assert buttons["Apply this step"].disabled and "Nothing to apply: this step changes no setting" in panel.step_text.content
    panel.button("Apply this step")  # a page can still send the click
    assert [a for a, _ in applied] == ["restart"] and "applied" not in panel.feedback.content
    assert "changes no setting" in panel.feedback.content


def test_no_shipped_step_is_only_a_terminal_command():
    """A step in the browser does something there: a step that sets nothing (lesson 5's "press
    Diagnose") asks for something on the page, never only a command to run in a terminal."""
    for les in discover_lessons():
        for k, step in enumerate(les.steps, start=1):
            assert step.settings or "python " not in step.text, f"lesson {les.number} step {k}: a terminal step"


def test_a_lesson_script_without_headless_points_to_the_lesson_box(capsys):
    from lab.lessons import main

    assert main(_lesson(1), []) == 0
    text = capsys.readouterr().out
    assert "### Lesson 1: Air in a cylinder" in text and "the Lesson box" in text and "tab Lessons" not in text


@pytest.mark.parametrize(
    "number, settings",
    [(1, {"p_supply_pa": 4.0e5, "frequency_hz": 2.0}), (2, {"frequency_hz": 5.0}), (6, {"frequency_hz": 5.0})],
)
def test_a_sine_without_amplitude_asks_for_one(number, settings):
    """Issue 14: amplitude 0 read "955644356050 %"; a torque objective asks for an amplitude instead."""
    engine = Engine(Settings(amplitude_nm=0.0, **settings))
    engine.advance(500)
    ok, feedback = _lesson(number).objective.check(engine)
    assert not ok and "Give the sine an amplitude" in feedback and "%" not in feedback, feedback
