"""The guided course: a lesson is one file ``lessons/NN_name.py`` defining ``LESSON``.

A :class:`Lesson` has a title and learning goals, a complete baseline of settings it starts
from (and "Reset" returns to), steps of Markdown text that set the
dashboard's settings as the student goes, an objective that a "Check" button verifies from
the student's own session, and questions to think about. Run as a script with
``--headless --out DIR``, a lesson runs its experiments, saves its figures, prints its checks
and exits 0 (1 if a check fails). A lecturer adds a lesson by adding one file.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

LESSONS_DIR = Path(__file__).resolve().parent.parent / "lessons"


@dataclass(frozen=True)
class Step:
    """One page of a lesson: Markdown text and the dashboard settings it applies."""

    text: str
    settings: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Objective:
    """What the Check button verifies: ``check(engine) -> (passed, feedback)`` on the student's
    live session (a :class:`lab.dashboard.engine.Engine`)."""

    text: str
    check: Callable
    #: ``score(engine) -> float``, lower is better (the tuning challenge: changes made), or None
    score: Callable | None = None


@dataclass(frozen=True)
class Lesson:
    number: int
    title: str
    goals: tuple[str, ...]
    steps: tuple[Step, ...]
    objective: Objective
    questions: tuple[str, ...]
    #: ``headless(out_dir) -> list[(check name, passed, detail)]``: the script's experiments
    headless: Callable
    #: where the lesson starts: the settings that differ from the lab's defaults (see :meth:`start`)
    baseline: dict = field(default_factory=dict)
    #: a mystery plant started while this lesson is open hides one of these effects (any when empty)
    mystery_effects: tuple[str, ...] = ()

    def start(self) -> dict:
        """The lesson's complete starting settings: every setting a preset sets (the lab's
        defaults, then :attr:`baseline`), so nothing of an earlier lesson carries over."""
        from lab.dashboard.settings import complete

        return complete(**self.baseline)

    def markdown(self) -> str:
        """The lesson's front page."""
        goals = "\n".join(f"- {g}" for g in self.goals)
        questions = "\n".join(f"{k}. {q}" for k, q in enumerate(self.questions, start=1))
        return (
            f"### Lesson {self.number}: {self.title}\n\n**You will learn to**\n{goals}\n\n"
            f"**Objective:** {self.objective.text}\n\n**Questions to think about**\n{questions}\n"
        )


#: a torque-sine objective judges the peak error as a share of the amplitude: below this there is none [N m]
MIN_AMPLITUDE_NM = 1.0


def torque_peak_pct(engine, law: str = "nonlinear") -> tuple[float | None, str]:
    """``law``'s peak torque error over the last 2 s [% of the sine's amplitude], or None and what the
    student should do first (give the sine an amplitude, let it run)."""
    s = engine.settings
    if s.amplitude_nm < MIN_AMPLITUDE_NM:
        return None, f"Give the sine an amplitude of {MIN_AMPLITUDE_NM:g} N·m or more: the error is a share of it."
    errs = engine.torque_errors()
    if law not in errs:
        return None, "Let it run a few seconds first."
    return 100.0 * errs[law][1] / s.amplitude_nm, ""


def load_lesson(path: Path) -> Lesson:
    """Import one lesson file and return its ``LESSON``; errors name the file."""
    spec = importlib.util.spec_from_file_location(f"lesson_{path.stem}", path)
    if spec is None or spec.loader is None:
        raise ImportError(f"{path}: not a Python file")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    lesson = getattr(module, "LESSON", None)
    if not isinstance(lesson, Lesson):
        raise ImportError(f"{path}: defines no LESSON = Lesson(...)")
    return lesson


def discover_lessons(folder: Path = LESSONS_DIR) -> list[Lesson]:
    """Every ``NN_*.py`` lesson in ``folder``, in number order."""
    return sorted((load_lesson(p) for p in sorted(folder.glob("[0-9][0-9]_*.py"))), key=lambda lesson: lesson.number)


def main(lesson: Lesson, argv: list[str] | None = None) -> int:
    """The command line every lesson script shares."""
    ap = argparse.ArgumentParser(description=f"Lesson {lesson.number}: {lesson.title}")
    ap.add_argument("--headless", action="store_true", help="run the lesson's experiments without the dashboard")
    ap.add_argument("--out", type=Path, default=Path(f"lesson{lesson.number:02d}_out"), help="folder for the figures")
    args = ap.parse_args(argv)
    if not args.headless:
        print(lesson.markdown())
        print("Open it in the dashboard (python server.py, the Lesson box above the plots), or run with --headless --out DIR.")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    results = lesson.headless(args.out)
    print(f"Lesson {lesson.number}: {lesson.title}")
    for name, ok, detail in results:
        print(f"  [{'ok' if ok else 'FAIL'}] {name}: {detail}")
    print(f"figures in {args.out}")
    return 0 if all(ok for _, ok, _ in results) else 1


if __name__ == "__main__":
    sys.exit(main(load_lesson(Path(sys.argv[1])), sys.argv[2:]))
