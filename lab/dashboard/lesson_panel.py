"""The lesson panel: beside the live plots, a lesson's objective, its steps and "Check my objective".

Opening a lesson applies its complete baseline (:meth:`lab.lessons.Lesson.start`) and restarts
the run, so a lesson gives the same results whatever was done before it in the tab; "Reset"
returns to it. "Previous" is disabled on a lesson's first step and "Next" on its last; a step
without settings (read, or press a button elsewhere) has "Apply this step" disabled and says so.
Every check is kept (:attr:`LessonPanel.results`) for the teacher's view and the lab report.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

from lab.dashboard.settings import complete, describe
from lab.sim.mystery import seed_among

FREE_LAB = "— free lab (no lesson) —"
STEP_BUTTONS = ("Previous", "Apply this step", "Next")


@dataclass
class CheckResult:
    """One press of "Check my objective"."""

    lesson: int
    title: str
    objective: str
    passed: bool
    feedback: str
    mode: str
    settings: dict
    sim_time_s: float
    wall_time: float
    score: float | None = None  #: the objective's score (the tuning challenge: changes made), if it has one


class LessonPanel:
    """Built inside a GUI container of a :class:`~lab.dashboard.app.SessionView`."""

    def __init__(self, view, lessons: list) -> None:
        self.view = view
        self.lessons = lessons
        self.index: int | None = None  #: the open lesson (None: the free lab)
        self.step = 0
        self.results: list[CheckResult] = []
        gui = view.client.gui
        names = (FREE_LAB, *(f"{les.number}. {les.title}" for les in lessons))
        self.pick = gui.add_dropdown(
            "Lesson", names, initial_value=FREE_LAB, hint="opening a lesson applies its starting settings"
        )
        self.pick.on_update(lambda _: self._picked(names.index(self.pick.value) - 1 if self.pick.value != FREE_LAB else None))
        self.objective = gui.add_markdown("")
        self.step_text = gui.add_markdown("")
        # three buttons, not a button group: viser cannot disable one button of a group
        self.buttons = {name: gui.add_button(name) for name in STEP_BUTTONS}
        for name, handle in self.buttons.items():
            handle.on_click(lambda _, name=name: self.button(name))
        self.check_button = gui.add_button("Check my objective", color="green")
        self.check_button.on_click(lambda _: self.check())
        self.feedback = gui.add_markdown("")
        self.about = gui.add_folder("About this lesson: goals and questions", expand_by_default=False)
        with self.about:
            self.page = gui.add_markdown("")
        self._show()

    # --- state --------------------------------------------------------------------------------

    @property
    def lesson(self):
        return None if self.index is None else self.lessons[self.index]

    def baseline(self) -> dict:
        """Where "Reset" returns: the open lesson's starting settings, or the lab's defaults."""
        return self.lesson.start() if self.lesson else complete()

    def passed(self) -> dict[int, CheckResult]:
        """Each lesson's last passing check."""
        return {r.lesson: r for r in self.results if r.passed}

    def summary(self) -> dict:
        """What the teacher's view shows of this seat."""
        les = self.lesson
        return {
            "lesson": f"{les.number}. {les.title}" if les else "free lab",
            "step": f"{self.step + 1} of {len(les.steps)}" if les else "-",
            "passed": sorted(self.passed()),
            "checks": len(self.results),
        }

    # --- actions ------------------------------------------------------------------------------

    def open(self, index: int | None) -> None:
        """Open a lesson (None: the free lab) at its first step, from its own starting settings. A
        mystery plant running (the teacher may start one before the class opens lesson 5) stays
        in a lesson that hides one (moved to an effect it can show, :func:`seed_among`); any other
        lesson starts without it. A teacher's mystery arriving meanwhile waits for the lesson's run."""
        with self.view.changes:
            self.index, self.step = index, 0
            self.view.engine.lesson_state.clear()
            seed, les = self.view.engine.settings.mystery_seed, self.lesson
            keep = seed >= 0 and les is not None and bool(les.mystery_effects)
            self.view.restart(self.baseline(), mystery_seed=seed_among(seed, les.mystery_effects) if keep else -1)
        if seed >= 0 and not keep:
            where = f"lesson {les.number} starts" if les else "the free lab starts"
            self.view.diagnose.mystery_text.content = f"*The mystery plant was taken out: {where} from the plain plant.*"
        self._show()
        if self.lesson:
            self.feedback.content = f"*Lesson {self.lesson.number} started from its own settings.*"

    def _picked(self, index: int | None) -> None:
        """The Lesson box changed: open that lesson, unless it is the one open (a repeated update
        from the page, e.g. under load, must not restart the run and drop a mystery plant started since)."""
        if index != self.index:
            self.open(index)

    def button(self, which: str) -> None:
        les = self.lesson
        if les is None:
            return
        if which == "Previous":
            self.step = max(0, self.step - 1)
        elif which == "Next":
            self.step = min(len(les.steps) - 1, self.step + 1)
        else:
            self.apply()
            return
        self._show()

    def apply(self) -> None:
        """Apply the current step's settings and say what changed (a step without settings changes nothing)."""
        les = self.lesson
        settings = les.steps[self.step].settings
        if not settings:
            self.feedback.content = f"*Step {self.step + 1} of lesson {les.number} changes no setting: do what its text says.*"
            return
        self.view.apply(settings)
        self.feedback.content = f"*Step {self.step + 1} of lesson {les.number} applied: {describe(settings)}.*"
        self.view.client.add_notification(
            f"Step {self.step + 1} applied", describe(settings), color="blue", auto_close_seconds=3.0
        )

    def check(self) -> tuple[bool, str]:
        """Judge the open lesson's objective on this session; show, keep and return the verdict."""
        les = self.lesson
        if les is None:
            self.feedback.content = "**Not yet.** Choose a lesson first (the Lesson box above)."
            return False, "no lesson open"
        engine = self.view.engine
        with self.view.lock:
            ok, feedback = les.objective.check(engine)
            score = les.objective.score(engine) if les.objective.score else None
            s = engine.settings
            result = CheckResult(
                les.number, les.title, les.objective.text, bool(ok), feedback, s.mode, asdict(s), engine.t, time.time(), score
            )
        self.results.append(result)
        self.feedback.content = f"**{'Done!' if ok else 'Not yet.'}** {feedback}"
        if ok:  # "Not yet" stays in the panel, beside the plots: no pile of notifications over the arm
            self.view.client.add_notification("Objective reached", feedback, color="green", auto_close_seconds=6.0)
        return ok, feedback

    def _show(self) -> None:
        les = self.lesson
        for handle in (self.objective, self.step_text, *self.buttons.values(), self.check_button, self.feedback, self.about):
            handle.visible = les is not None
        if les is None:
            return
        st = les.steps[self.step]
        self.buttons["Previous"].disabled = self.step == 0
        self.buttons["Next"].disabled = self.step == len(les.steps) - 1
        self.buttons["Apply this step"].disabled = not st.settings
        sets = (
            f"Apply this step sets: {describe(st.settings)}"
            if st.settings
            else "Nothing to apply: this step changes no setting, do what it says"
        )
        self.objective.content = f"**Lesson {les.number}: {les.title}.** Objective: {les.objective.text}"
        self.step_text.content = f"**Step {self.step + 1} of {len(les.steps)}.** {st.text}\n\n*{sets}.*"
        self.page.content = les.markdown()
        self.feedback.content = ""
