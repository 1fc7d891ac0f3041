"""Every lesson runs as a script (--headless --out DIR) and its objective judges a live session."""

import subprocess
import sys
from pathlib import Path

import pytest

from lab.dashboard.engine import Engine
from lab.dashboard.settings import Settings
from lab.lessons import LESSONS_DIR, discover_lessons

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
    assert ok and "1 change(s): k_tau_per_s" in feedback, feedback
