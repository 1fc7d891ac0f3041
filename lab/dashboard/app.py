"""The viser page: one :class:`SessionView` per browser tab over its own :class:`Engine`.

One loop steps every session at wall-clock rate (times its speed) and pushes the display;
the sessions' ticks run on a small pool of threads (:data:`STEP_THREADS`) in the compiled
core, which releases the GIL, so every core of the machine simulates (a group of sessions at a
time, in one compiled call: :data:`STEP_GROUPS`); the GUI callbacks
(viser's thread) only change settings under the session's lock. A diverging plant resets that
session with a notification; the others carry on.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import sys
import threading
import time
import traceback
import warnings
from concurrent.futures import ThreadPoolExecutor, wait

import numpy as np
import viser
import viser.uplot as uplot
import yourdfpy
from viser.extras import ViserUrdf

from lab.dashboard.capacity import max_normal_force_n, torque_capacity_nm
from lab.dashboard.diagnose_panel import DiagnosePanel, report_figures, sweep_stale_folders
from lab.dashboard.engine import DISPLAY_EVERY, DISPLAY_SECONDS, RECORD_SECONDS, Engine, advance_engines
from lab.dashboard.intake import guard_values
from lab.dashboard.lab_report import RunSnapshot, report_html, snapshot
from lab.dashboard.lesson_panel import LessonPanel
from lab.dashboard.render import LAG_S, PLOT_HZ, FrameClock, JointPoser, Pace, PressureBars, plot_rows, process_usage
from lab.dashboard.settings import MODE_LABELS, MODES, OUTER_LABELS, PRESETS, RANGES, REBUILD, Settings, shown
from lab.dashboard.teacher import TEACHER_TOKEN_ENV, Teacher, valid_token
from lab.diagnosis.model import plant_known
from lab.errors import SimulationDiverged
from lab.lessons import discover_lessons
from lab.model.arm import DEFAULT_URDF
from lab.sim.simulator import TickBatch

#: A pass steps every session by the wall time since the last (20 ticks at 500 Hz): a session's step
#: costs Python around its compiled ticks and GIL hand-overs between the threads, paid 25 times a
#: second; with 30 sessions 5 ms passes left the display at its 2 Hz floor, 40 ms passes let it
#: run at about 10 Hz (benchmarks/bench_dashboard.py).
STEP_PERIOD_S = 0.04
#: Threads stepping the sessions: one a core (the compiled ticks run without the GIL), at most 4.
STEP_THREADS = max(1, min(4, os.cpu_count() or 1))
#: A pass steps the sessions in this many groups, each group's simulations in one call of the compiled
#: core (the GIL given up and taken back once a group, not once a simulation): two a thread, so that a
#: thread done early takes the next group
STEP_GROUPS = 2 * STEP_THREADS
REDRAW_S = 0.002  #: how soon the loop tries again a page left while its session stepped [s]
GIL_SWITCH_S = 0.0005  #: Python's GIL switch interval while the lab runs [s] (sys.setswitchinterval)
#: Seats of one server by default: a class (issue 10's 30 sessions keep real time on 2 cores)
MAX_SESSIONS = 30
MAX_CATCH_UP_S = 0.3  #: a session that falls behind more than this skips ahead instead of racing
FORCE_ARROW_M_PER_N = 0.001  #: 10 cm of arrow per 100 N
FORCE_ARROW_OFFSETS_M = (-0.03, 0.03, 0.06)  #: across the view from the tip: command, sensor, estimate
FORCE_COLOURS = {"command": (0, 0, 0), "sensor": (30, 100, 220), "estimate": (240, 130, 20)}
LIVE_PANEL_PX = 540  #: the left column: the lesson and the live plots
CONTROLS_PANEL_PX = 450  #: the right column: the controls
SINE_PERIODS_SHOWN = 3.0  #: the torque plot shows this many periods of the sine (at most the buffer)
NO_PRESET = "(choose)"
MAX_RUNS_KEPT = 12  #: the lab report keeps this many finished runs
SUMMARY_EVERY_S = 30.0  #: the server prints a one-line summary this often
LABEL_MODES = {v: k for k, v in MODE_LABELS.items()}
LABEL_OUTER = {v: k for k, v in OUTER_LABELS.items()}


def _series(label: str, colour: str, width: float = 1.5, dash: list | None = None) -> uplot.Series:
    s = uplot.Series(label=label, stroke=colour, width=width, points={"show": False})  # lines, no sample markers
    if dash:
        s["dash"] = dash
    return s


class SessionView:
    """The page of one browser tab and its simulations."""

    def __init__(self, client: viser.ClientHandle, urdf: yourdfpy.URDF, lessons: list | None = None, seat: int = 1) -> None:
        self.client, self.seat = client, seat  #: seat: this tab's number in the class (LabServer's first_seat..)
        self.lessons_available = lessons if lessons is not None else []
        self.lock = threading.Lock()  #: the simulations: held while they step or are rebuilt
        self.changes = threading.RLock()  #: held by a lesson opening and the teacher's mystery: one at a time
        self.engine = Engine()
        self.paused = False
        self._credit = 0.0
        self.diverged = 0
        self.pace = Pace()
        self._build_scene(urdf)
        self._build_gui()
        self._on_mode_change()
        self._after_change()

    # --- scene ----------------------------------------------------------------------------

    def _build_scene(self, urdf: yourdfpy.URDF) -> None:
        sc = self.client.scene
        self.urdf = ViserUrdf(self.client, urdf, root_node_name="/arm")
        sc.add_grid("/ground", width=2.0, height=2.0, cell_size=0.1, position=(0.0, 0.0, -0.001))
        self.table = sc.add_box("/table", color=(196, 170, 130), dimensions=(0.5, 0.5, 0.02), position=(0.42, 0.0, -0.0105))
        self.trace = sc.add_spline_catmull_rom("/trace", points=np.zeros((2, 3)), color=(150, 60, 200), thickness=0.004)
        self._trace: list[np.ndarray] = []
        self.ref_marker = sc.add_icosphere("/reference", radius=0.012, color=(20, 160, 60))
        self.forces = sc.add_arrows(
            "/forces",
            points=np.array([[[0.0, 0.0, 0.1], [0.0, 0.0, 0.0]]] * 3),
            colors=np.array(list(FORCE_COLOURS.values()), dtype=np.uint8),
            shaft_radius=0.006,
            head_radius=0.016,
            head_length=0.035,
            visible=False,
        )
        self.poser = JointPoser(self.urdf, urdf)
        self.bars = PressureBars(sc)
        # the arm at full reach (the five poses), the table and the pressure bars in the middle column
        self.client.camera.position = (1.5, -1.3, 0.95)
        self.client.camera.look_at = (0.12, 0.0, 0.28)

    # --- controls ---------------------------------------------------------------------------

    def _slider(self, label: str, field: str, step: float, scale: float = 1.0, hint: str | None = None):
        """A slider of ``field`` shown in units of ``scale``; with ``scale`` != 1 it shows whole units
        (the supply in kPa: 791 is the nominal 790.825, so the number box is not cut), clamped to the range."""
        lo, hi = RANGES[field]
        whole = scale != 1.0
        handle = self.client.gui.add_slider(
            label,
            min=round(lo / scale) if whole else lo,
            max=round(hi / scale) if whole else hi,
            step=step,
            initial_value=self._shown(getattr(self.engine.settings, field), scale),
            hint=hint,
        )
        handle.on_update(
            lambda _: self._changed(**{field: min(max(float(handle.value) * scale, lo), hi) if whole else float(handle.value)})
        )
        self.controls[field] = (handle, scale)
        return handle

    @staticmethod
    def _shown(value, scale: float | None):
        return value if scale is None else (value if scale == 1.0 else round(value / scale))

    def _build_gui(self) -> None:
        """Left: the lesson and the live plots, side by side with the arm; right: the controls."""
        gui = self.client.gui
        self.controls: dict[str, tuple] = {}
        self.live = gui.add_panel()
        with self.live.add_tab("Lesson and live plots"):
            self.teacher_notice = gui.add_markdown("", visible=False)
            self.lesson = LessonPanel(self, self.lessons_available)
            self._build_plots()
        self.live.dock_left()
        self.live.set_width(LIVE_PANEL_PX)
        gui.main_panel.dock_right()
        gui.main_panel.set_width(CONTROLS_PANEL_PX)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Lab"):
            self._build_lab()
        self.diagnose_tab = tabs.add_tab("Diagnose")
        with self.diagnose_tab:
            self.diagnose = DiagnosePanel(self)

    def _build_lab(self) -> None:
        gui = self.client.gui
        s = self.engine.settings
        gui.add_markdown(
            f"**pneumatic-lab** · seat {self.seat} · Bobrow & McDonell's pneumatic 3R arm · bars by the base: "
            "chamber pressures (A blue, B red)"
        )
        self.capacity_notice = gui.add_markdown("", visible=False)
        with gui.add_folder("Experiment"):
            self.mode = gui.add_dropdown("Experiment", tuple(MODE_LABELS.values()), initial_value=MODE_LABELS[s.mode])
            self.mode.on_update(lambda _: self._changed(mode=LABEL_MODES[self.mode.value]))
            self.outer = gui.add_dropdown("Outer loop", tuple(OUTER_LABELS.values()), initial_value=OUTER_LABELS[s.outer])
            self.outer.on_update(lambda _: self._changed(outer=LABEL_OUTER[self.outer.value]))
            self.joint = gui.add_dropdown("Sine joint", ("1", "2", "3"), initial_value=str(s.joint))
            self.joint.on_update(lambda _: self._changed(joint=int(self.joint.value)))
            self.preset = gui.add_dropdown(
                "Preset", (NO_PRESET, *PRESETS), initial_value=NO_PRESET, hint="complete settings; the run restarts"
            )
            self.preset.on_update(lambda _: self.apply_preset(self.preset.value))
        with gui.add_folder("Gains"):
            self._slider("Torque gain K [1/s]", "k_tau_per_s", 1.0, hint="nonlinear law (17)")
            self._slider("Proportional K_P [mA/N·m]", "kp_ma_per_nm", 0.05, hint="i = K_P (tau_d - tau)")
            self._slider("Computed torque ω [rad/s]", "omega_rad_s", 0.5, hint="K_p = ω², K_v = 2ω")
            self._slider("Slotine-Li Λ [1/s]", "lambda_per_s", 0.5)
        with gui.add_folder("Reference") as self.reference_folder:
            self._slider("Sine frequency [Hz]", "frequency_hz", 0.1)
            self._slider("Sine amplitude [N·m]", "amplitude_nm", 0.5)
            self._slider("Normal force [N]", "force_n", 5.0)
        with gui.add_folder("Plant"):
            self._slider("Supply [kPa abs]", "p_supply_pa", 1.0, scale=1e3, hint="791 kPa abs is the nominal 100 psig")
            self._slider("Driver limit [mA]", "driver_limit_ma", 0.5, hint="the valve sees at most ± this current")
            for field, label in (
                ("valve_dynamics", "Valve dynamics (40 Hz)"),
                ("friction", "Seal friction"),
            ):
                box = gui.add_checkbox(label, getattr(s, field))
                box.on_update(lambda _, f=field, b=box: self._changed(**{f: b.value}))
                self.controls[field] = (box, None)
        with gui.add_folder("Run"):
            self.pause = gui.add_button("Pause")
            self.pause.on_click(lambda _: self.toggle_pause())
            gui.add_button("Reset", hint="back to the lesson's starting settings (the lab's defaults outside a lesson)").on_click(
                lambda _: self.reset()
            )
            self._slider("Speed [× real time]", "speed", 0.1)
            self.record_s = gui.add_slider("Record last [s]", min=1.0, max=20.0, step=1.0, initial_value=10.0)
            gui.add_button("Record (download run zip)").on_click(lambda ev: self.record(ev.client))
            gui.add_button("Download lab report", hint="one HTML file to hand in").on_click(
                lambda ev: self.download_report(ev.client)
            )

    def _build_plots(self) -> None:
        gui = self.client.gui
        self.numbers = gui.add_markdown("")
        self.plot_hint = gui.add_markdown("")
        x = np.zeros(2)
        # a y axis wide enough for "-0.005" and "-150": uPlot's default 50 px clips the minus sign
        axes = (uplot.Axis(), uplot.Axis(size=64))
        self.plot_torque = gui.add_uplot(
            (x, x, x, x, x, x),
            (
                _series("t − now [s]", "black"),
                _series("desired", "black", 1.5, [6, 4]),
                _series("nonlinear", "#1f77b4"),
                _series("proportional", "#d62728"),
                _series("error nonlinear", "#6baed6", 1.0),
                _series("error proportional", "#fc9272", 1.0),
            ),
            title="Torque [N·m]: nonlinear (17) vs proportional",
            aspect=2.0,
            axes=axes,
            scales={"x": uplot.Scale(time=False, auto=False, range=(-DISPLAY_SECONDS, 0.0))},
        )
        self.plot_track = gui.add_uplot(
            (x,) * 4,
            (
                _series("t − now [s]", "black"),
                _series("joint 1", "#1f77b4"),
                _series("joint 2", "#ff7f0e"),
                _series("joint 3", "#2ca02c"),
            ),
            title="Joint tracking error [deg]",
            aspect=2.0,
            axes=axes,
            scales={"x": uplot.Scale(time=False, auto=False, range=(-DISPLAY_SECONDS, 0.0))},
        )
        self.plot_force = gui.add_uplot(
            (x,) * 4,
            (
                _series("t − now [s]", "black"),
                _series("command", "black", 1.5, [6, 4]),
                _series("sensor", "#1f77b4"),
                _series("estimate", "#ff7f0e"),
            ),
            title="Normal force on the table [N]",
            aspect=2.0,
            axes=axes,
            scales={"x": uplot.Scale(time=False, auto=False, range=(-DISPLAY_SECONDS, 0.0))},
        )
        self.force_legend = gui.add_markdown(
            "**Arrows at the tool tip** (side by side), the force on the table: black the command, blue the F/T "
            "sensor, orange the estimate from pressures; **10 cm of arrow = 100 N**."
        )
        # the mode's own plot first (right under the numbers), the chamber pressures under it
        self.plot_pressure = gui.add_uplot(
            (x,) * 7,
            (
                _series("t − now [s]", "black"),
                *(
                    _series(f"P{c}{j} [kPa]", col)
                    for j, (ca, cb) in zip((1, 2, 3), (("#08519c", "#a50f15"), ("#3182bd", "#de2d26"), ("#6baed6", "#fb6a4a")))
                    for c, col in (("a", ca), ("b", cb))
                ),
            ),
            title="Chamber pressures [kPa abs]",
            aspect=2.0,
            axes=axes,
            scales={"x": uplot.Scale(time=False, auto=False, range=(-DISPLAY_SECONDS, 0.0))},
        )

    # --- actions ----------------------------------------------------------------------------

    def set(self, **changes) -> None:
        """Apply settings from the page, type- and range-checked on the server (a refusal is
        notified to this student, quoting at most a few dozen characters of the value)."""
        try:
            with self.lock:
                mode_before = self.engine.settings.mode
                self.engine.update(**changes)
                mode_changed = self.engine.settings.mode != mode_before
        except ValueError as e:
            self.client.add_notification("Value refused", str(e), color="red", auto_close_seconds=5.0)
            self._sync_controls()
            return
        if mode_changed or "mode" in changes:
            self._on_mode_change()

    def _changed(self, **changes) -> None:
        """A control moved: apply it, then tell what no longer holds (the preset shown, the capacity)."""
        if any(k in REBUILD and getattr(self.engine.settings, k) != v for k, v in changes.items()):
            self._keep_run()
        self.set(**changes)
        self._after_change()

    def _keep_run(self) -> None:
        """Keep the run about to be replaced for the lab report."""
        with self.lock:
            run = snapshot(self.engine)
        if run is not None and run.sim_time_s >= 1.0:
            self.runs = (self.__dict__.get("runs", []) + [run])[-MAX_RUNS_KEPT:]

    def _after_change(self) -> None:
        s = self.engine.settings
        shown = PRESETS.get(self.preset.value)
        if shown is not None and any(getattr(s, k) != v for k, v in shown.items()):
            self.preset.value = NO_PRESET  # the box never names a preset the settings left
        self._show_capacity()
        self._show_window()

    def apply(self, settings: dict) -> None:
        """Settings from a lesson step, shown on the controls."""
        self.set(**settings)
        self._sync_controls()
        self._after_change()

    def restart(self, settings: dict, **own) -> None:
        """Complete settings (plus any of the session's own, e.g. the mystery), the run from its start."""
        self._keep_run()
        self.set(**settings, **own)
        with self.lock:
            self.engine.rebuild()
            self._credit = 0.0
        self._trace = []
        self._sync_controls()
        self._after_change()

    def apply_preset(self, name: str) -> None:
        """A preset is complete settings; picking one (again) re-applies it and restarts the run."""
        if name in PRESETS:
            self.restart(PRESETS[name])
            self.preset.value = name

    def _show_capacity(self) -> None:
        """A notice when the command asks more than the plant can give at this supply."""
        s = self.engine.settings
        text = ""
        if s.mode == "hybrid_force":
            f_max = self._force_capacity(s.p_supply_pa)
            if s.force_n > f_max:
                text = (
                    f"**Beyond the plant:** {s.force_n:.0f} N is more than the arm can press at {s.p_supply_pa / 1e3:.0f} kPa, "
                    f"about {f_max:.0f} N at the far side of the circle, where the shoulder runs out of torque. Expect less."
                )
        elif s.mode == "torque_sine":
            cap = torque_capacity_nm(self.engine.params, s.p_supply_pa)[s.joint - 1]
            if s.amplitude_nm > cap:
                text = (
                    f"**Beyond the plant:** {s.amplitude_nm:.1f} N·m is more than joint {s.joint} can give at "
                    f"{s.p_supply_pa / 1e3:.0f} kPa (r A (P_s − P_atm) = {cap:.1f} N·m): the peaks will be cut."
                )
        self.capacity_notice.content = text
        self.capacity_notice.visible = bool(text)

    def _force_capacity(self, p_supply_pa: float) -> float:
        cache = self.__dict__.setdefault("_force_caps", {})
        if p_supply_pa not in cache:
            cache[p_supply_pa] = max_normal_force_n(self.engine.arm, self.engine.params, p_supply_pa)
        return cache[p_supply_pa]

    def _show_window(self) -> None:
        """The torque plot shows a few periods of the sine (the pressures follow it); the others the buffer."""
        s = self.engine.settings
        window = DISPLAY_SECONDS
        if s.mode == "torque_sine":
            window = min(DISPLAY_SECONDS, SINE_PERIODS_SHOWN / s.frequency_hz)
        if getattr(self, "_window_s", None) != window:
            self._window_s = window
            for plot in (self.plot_torque, self.plot_pressure):
                plot.scales = {"x": uplot.Scale(time=False, auto=False, range=(-window, 0.0))}
        self.plot_hint.content = (
            f"*Last {window:.2g} s ({window * s.frequency_hz:.0f} periods)*"
            if s.mode == "torque_sine"
            else f"*Last {window:.0f} s*"
        ) + " · drag across a plot to zoom in, double-click it to zoom out."

    def _sync_controls(self) -> None:
        s = self.engine.settings
        for field, (handle, scale) in self.controls.items():
            handle.value = self._shown(getattr(s, field), scale)
        self.mode.value = MODE_LABELS[s.mode]
        self.outer.value, self.joint.value = OUTER_LABELS[s.outer], str(s.joint)

    def toggle_pause(self) -> None:
        self.paused = not self.paused
        self.pause.label = "Resume" if self.paused else "Pause"

    def reset(self) -> None:
        """Back to the lesson's starting settings (the lab's defaults outside a lesson), run restarted;
        what the lesson's objective kept (lesson 6's met parts) goes too."""
        self.engine.lesson_state.clear()
        self.restart(self.lesson.baseline())

    def check_objective(self) -> tuple[bool, str]:
        return self.lesson.check()

    def report_html(self) -> str:
        """This session's lab report (settings, runs, lessons, diagnosis) as one offline HTML page."""
        from dataclasses import asdict

        with self.lock:
            now = snapshot(self.engine)
            settings = asdict(self.engine.settings)
            diagnosis = self.engine.last_diagnosis
        runs: list[RunSnapshot] = self.__dict__.get("runs", []) + ([now] if now is not None else [])
        report = self.diagnose.folder / "out" / "report.html"
        figures = report_figures(report.read_text())[:3] if diagnosis is not None and report.exists() else []
        return report_html(settings, runs, self.lessons_available, self.lesson.results, diagnosis, figures)

    def start_mystery(self, seed: int) -> None:
        """A hidden effect drawn from ``seed`` in this session's plants (the teacher's page starts one;
        -1 ends it), said on the page."""
        with self.changes:  # not inside a lesson opening, which would start its run without it
            self._changed(mystery_seed=seed)
        said = (
            "The teacher started a mystery plant: record, diagnose, then reveal (Diagnose tab)."
            if seed >= 0
            else "The teacher ended the mystery plant: your plants are plain again."
        )
        self.diagnose.mystery_text.content = f"*{said}*"
        self.client.add_notification("Mystery plant", said, color="violet", auto_close_seconds=15.0)

    def known_effects(self) -> list[str]:
        """What the student's baseline model already has (the bench plant as set): the diagnosis
        looks for what is left beyond it."""
        s = self.engine.settings
        return plant_known(s.valve_dynamics, s.friction, s.driver_limit_ma)

    def notice(self, text: str) -> None:
        """A notice from the teacher: a notification, and kept above the lesson."""
        self.teacher_notice.content = f"**From the teacher:** {text}"
        self.teacher_notice.visible = True
        self.client.add_notification("From the teacher", text, color="violet", auto_close_seconds=20.0)

    def download_report(self, client: viser.ClientHandle | None) -> None:
        (client or self.client).send_file_download("pneumatic-lab-report.html", self.report_html().encode())

    def recording_zip(self) -> bytes:
        """The last "Record last [s]" seconds of every simulation, as runs in a zip (the buffer
        stays whole); ValueError for a length outside 0 < s <= RECORD_SECONDS."""
        seconds = self.record_s.value
        if not (isinstance(seconds, (int, float)) and 0 < seconds <= RECORD_SECONDS):
            raise ValueError(f"Record last = {shown(seconds)} s: from above 0 to {RECORD_SECONDS:g} s")
        with self.lock:
            return self.engine.recording_zip(seconds)

    def record(self, client: viser.ClientHandle | None) -> None:
        try:
            data = self.recording_zip()
        except ValueError as e:
            self.client.add_notification("Recording refused", str(e), color="red", auto_close_seconds=5.0)
            return
        (client or self.client).send_file_download(f"pneumatic-lab-{self.engine.settings.mode}.zip", data)

    def _on_mode_change(self) -> None:
        mode = self.engine.settings.mode
        self._trace = []
        self.plot_torque.visible = mode == "torque_sine"
        self.plot_track.visible = mode in ("trajectory", "hold")
        self.plot_force.visible = self.force_legend.visible = mode == "hybrid_force"
        self.reference_folder.visible = mode in ("torque_sine", "hybrid_force")
        self.table.visible = mode == "hybrid_force"
        self.joint.visible = mode == "torque_sine"
        self.outer.visible = mode in ("trajectory", "hold")
        for f in ("frequency_hz", "amplitude_nm", "kp_ma_per_nm"):
            self.controls[f][0].visible = mode == "torque_sine"
        self.controls["force_n"][0].visible = mode == "hybrid_force"
        self.controls["omega_rad_s"][0].visible = mode in ("trajectory", "hold")
        self.controls["lambda_per_s"][0].visible = mode in ("trajectory", "hold")

    def _draw_forces(self, tip_m: np.ndarray, forces: dict) -> None:
        """Each force on the table as an arrow pushing down, its head level with the tool tip, side
        by side across the view (left of the tool the command, right the sensor and the estimate) so
        neither the tool nor each other hides them; the legend by the force plot gives the scale."""
        if forces:
            view = np.asarray(self.client.camera.position) - tip_m
            across = np.cross(view, (0.0, 0.0, 1.0))
            across = across / max(float(np.linalg.norm(across)), 1e-9)
            arrows = []
            for offset_m, name in zip(FORCE_ARROW_OFFSETS_M, FORCE_COLOURS, strict=True):
                head = tip_m + offset_m * across
                arrows.append([head - FORCE_ARROW_M_PER_N * forces[name], head])
            self.forces.points = np.array(arrows)
        self.forces.visible = bool(forces)

    # --- the loop's side ----------------------------------------------------------------------

    def tick(self, dt_wall: float) -> None:
        """Advance the simulations by the wall time elapsed (times the speed)."""
        with self.lock:
            n = self.ticks_due(dt_wall)
            if n:
                try:
                    self.engine.advance(n)
                except SimulationDiverged as err:
                    self.reset_diverged(err)

    def ticks_due(self, dt_wall: float) -> int:
        """The ticks to run now for ``dt_wall`` of wall time (times the speed; none while paused),
        taken from the session's credit (call under the lock)."""
        if self.paused:
            return 0
        e = self.engine
        self._credit = min(self._credit + dt_wall * e.settings.speed * e.rate_hz, MAX_CATCH_UP_S * e.rate_hz)
        n = int(self._credit)
        if n <= 0:
            return 0
        self._credit -= n
        return n

    def reset_diverged(self, err: SimulationDiverged) -> None:
        """A diverged plant: the simulations rebuilt, the student told (call under the lock)."""
        self.diverged += 1
        self.engine.rebuild()
        self._credit = 0.0
        self.client.add_notification(
            "The simulation diverged and was reset", f"{err}. Try a smaller gain.", color="red", auto_close_seconds=10.0
        )

    def render(self, plots: bool = True) -> None:
        """Push one frame in one batch: the joint rotations, the pressure bars, the tip trace,
        marker and arrows; with ``plots``, the mode's plot and the pressure plot (the display
        rows of the plots' window, views of the engine's rings: :func:`plot_rows`) and the status
        line over the numbers. Hidden elements are left alone; viser drops values that did not change."""
        with self.lock:
            e = self.engine
            ch = e.channels[0]
            if len(ch.display) < 2:
                return
            mode = e.settings.mode
            q = e.joint_angles()
            self.pace.sample(time.perf_counter(), e.t, ch.sim)
            newest = ch.display.view()[-1]
            p_pa = [newest[ch.index[f"p{c}{j}"]] for j in (1, 2, 3) for c in "ab"]
            p_supply_pa = e.settings.p_supply_pa  # a bar is full at the session's supply
            arm_moves = mode != "torque_sine"
            tip_now = e.arm.tip_position(q) if arm_moves else None
            if arm_moves and mode != "hybrid_force":
                tip_ref = e.arm.tip_position([ch.last[ch.index[f"q_ref{j}"]] for j in (1, 2, 3)])
            elif arm_moves:
                tip_ref = np.array([ch.last[ch.index[k]] for k in ("x_ref", "y_ref", "z_ref")])
            forces = e.forces_n()
            if plots:
                window_rows = int(round(getattr(self, "_window_s", DISPLAY_SECONDS) * e.rate_hz / DISPLAY_EVERY)) + 1
                rows, stride = plot_rows(ch.display, window_rows)
                col = {name: rows[:, k] for name, k in ch.index.items()}
                t = col["t"] - col["t"][-1]  # seconds before now: a fixed window, whatever the run's time
                pressure = (t, *(col[f"p{c}{j}"] / 1e3 for j in (1, 2, 3) for c in "ab"))
                numbers, mode_plot = self._numbers_and_plot(mode, ch, col, t, forces, stride)
                numbers = self.pace.line(e.t, self.paused, e.settings.speed) + "\n\n" + numbers
        with self.client.atomic():
            self.poser.set(q)
            self.bars.show(p_pa, p_supply_pa)
            self.trace.visible = self.ref_marker.visible = arm_moves
            if arm_moves:
                self._trace = (self._trace + [tip_now])[-90:]
                if len(self._trace) >= 2:
                    self.trace.points = np.array(self._trace)
                self.ref_marker.position = tuple(float(v) for v in tip_ref)
            self._draw_forces(tip_now, forces)
            if plots:
                self.plot_pressure.data = pressure
                mode_plot[0].data = mode_plot[1]
                self.numbers.content = numbers

    def _numbers_and_plot(self, mode: str, ch, col: dict, t: np.ndarray, forces: dict, stride: int) -> tuple[str, tuple]:
        """The numbers' markdown and (the mode's plot, its columns), from the plots' rows ``col``
        (every ``stride``-th display row)."""
        e = self.engine
        if mode == "torque_sine":
            j = e.settings.joint
            cyl = e.params.cylinders[j - 1]
            ra = cyl.pulley_radius_m * cyl.area_m2
            other = e.channels[1].display.every(stride)
            n = min(len(other), len(t))
            ref = col[f"tau_ref{j}"][-n:]
            tn = ra * (col[f"pa{j}"] - col[f"pb{j}"])[-n:]
            tp = ra * (other[-n:, ch.index[f"pa{j}"]] - other[-n:, ch.index[f"pb{j}"]])
            rows = [
                f"| {name} | {rms:.2f} | {peak:.2f} | {_percent(peak, e.settings.amplitude_nm)} |"
                for name, (rms, peak) in e.torque_errors().items()
            ]
            text = "| torque law | RMS error [N·m] | peak [N·m] | peak / amplitude |\n|---|---|---|---|\n" + "\n".join(rows)
            return text, (self.plot_torque, (t[-n:], ref, tn, tp, tn - ref, tp - ref))
        if mode in ("trajectory", "hold"):
            track = (t, *(np.degrees(col[f"q{j}"] - col[f"q_ref{j}"]) for j in (1, 2, 3)))
            text = "**RMS tracking error, last 2 s:** " + ", ".join(
                f"J{j + 1} {v:.2f}°" for j, v in enumerate(e.tracking_errors_deg())
            )
            return text, (self.plot_track, track)
        est = -ch.derived_values.every(stride)[-len(t) :, 0]
        n = min(len(est), len(t))
        force = (t[-n:], -col["fz_ref"][-n:], -col["fz"][-n:], est[-n:])
        if not forces:
            return "", (self.plot_force, force)
        text = (
            f"**Normal force:** command {-forces['command'][2]:.0f} N · sensor {-forces['sensor'][2]:.1f} N · "
            f"estimate from pressures {-forces['estimate'][2]:.1f} N"
        )
        return text, (self.plot_force, force)


def _percent(value: float, of: float) -> str:
    """``value`` as a percentage of ``of``, or a dash when ``of`` is (about) zero."""
    return f"{100 * value / of:.0f} %" if of > 1e-6 else "– (amplitude 0)"


def network_address() -> str:
    """This machine's address on its network, where the students' browsers reach a server bound
    to 0.0.0.0 (the interface the route to the outside leaves by; no packet is sent), else its name."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: only the routing table is asked
            return s.getsockname()[0]
        except OSError:
            return socket.gethostname()


def warm_core() -> float:
    """Run a few ticks of a throwaway session so the compiled tick is compiled (or read from its
    cache) before the first tab waits for it; the seconds it took."""
    t0 = time.perf_counter()
    Engine(Settings(mode="hybrid_force")).advance(DISPLAY_EVERY)  # a display row too (its force estimate)
    return time.perf_counter() - t0


WAKE_EVERY_S = 1.0  #: how often the loop re-arms every page's sender (wake_stuck_sender)


def wake_stuck_sender(client: viser.ClientHandle) -> None:
    """Wake a page's sender that viser 1.1 left asleep for good.

    ``AsyncMessageBuffer.push`` sets the buffer's ``asyncio.Event`` from the pushing thread; when
    that races with the event loop ("deque mutated during iteration", :func:`viser_race_dropped`;
    an upload's or a callback's thread can hit it too) the event is left set while its waiter, the
    page's sender, was never woken, and every later ``set`` does nothing (an Event wakes its
    waiters only going from unset to set): the page receives nothing again (CI saw a page's
    notices stop; a 30-session benchmark one page's plots for its whole minute). Re-arming a set
    event on its own loop wakes such a sender; one that was merely busy is woken once for nothing.
    """
    buffer = client._websock_connection.get_message_buffer()  # viser's private API: no public one
    event = buffer.message_event

    def rearm() -> None:
        if event.is_set():
            event.clear()
            event.set()

    try:
        buffer.event_loop.call_soon_threadsafe(rearm)
    except RuntimeError:  # the page's loop is closed: nothing to wake
        pass


def viser_race_dropped(view, plots: bool) -> bool:
    """Render one session's frame; True if viser's known cross-thread race dropped it.

    viser 1.1 sets its message buffer's ``asyncio.Event`` from the calling thread as well as from
    its event loop (``AsyncMessageBuffer.push``); when the loop thread is adding or removing a
    waiter at that instant, ``Event.set`` raises "deque mutated during iteration". The message
    itself is already queued, so the frame is counted, not reported; but the event is then left
    set with the page's sender still asleep, which :func:`wake_stuck_sender` (the loop calls it
    every WAKE_EVERY_S) undoes. Any other failure is printed and the server goes on.
    """
    try:
        view.render(plots)
    except RuntimeError as e:
        if "mutated during iteration" in str(e):
            return True
        traceback.print_exc()
    except Exception:
        traceback.print_exc()
    return False


class LabServer:
    """The viser server, its sessions and the loop that steps them.

    Seating is one step under the lock (a seat is taken before its session is built, so tabs
    connecting at once never exceed ``max_sessions``); a closed tab's session cancels its
    diagnosis and removes its folder; :meth:`stop` closes every session, and at start the
    folders that dead servers of this user left in the temp directory are swept.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        max_sessions: int = MAX_SESSIONS,
        teacher_port: int | None = None,
        first_seat: int = 1,
        teacher_token: str | None = None,
        plot_hz: float = PLOT_HZ,
    ) -> None:
        self.plot_hz = plot_hz  #: plots redrawn at most this often a page [Hz] (a page's bytes scale with it)
        self.max_sessions, self.first_seat = max_sessions, first_seat  #: seats first_seat.. (several processes: disjoint)
        sweep_stale_folders()
        self.server = viser.ViserServer(host=host, port=port, label="pneumatic-lab", verbose=False)
        self.server.gui.configure_theme(control_width="large", dark_mode=False)
        self.urdf = yourdfpy.URDF.load(DEFAULT_URDF)
        self.lessons = discover_lessons()
        self.sessions: dict[int, SessionView] = {}
        self._seating: dict[int, int] = {}  #: client -> seat taken, its session being built
        self._left: set[int] = set()  #: of those, the ones that closed meanwhile
        self._lock = threading.Lock()
        self.class_mystery: int | None = None  #: the teacher's mystery seed, also started on tabs that open later
        self._running = True
        self.summary_every_s = SUMMARY_EVERY_S
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        self._pool = ThreadPoolExecutor(max_workers=STEP_THREADS, thread_name_prefix="lab-step")
        self._batches = [TickBatch() for _ in range(STEP_GROUPS)]  #: each group's compiled call
        self.thread = threading.Thread(target=self._loop, name="lab-sim", daemon=True)
        self.thread.start()
        self.teacher = Teacher(self, host, teacher_port, teacher_token) if teacher_port is not None else None
        # a tab closed while the loop was drawing it: viser warns of the frame it cannot deliver,
        # once per closed tab, in the teacher's terminal; nothing is lost, so say nothing
        warnings.filterwarnings("ignore", message=r"Queued a \w+ on a closed connection", category=UserWarning)

    def seats(self) -> list[tuple[int, SessionView]]:
        """(client id, session) of every seat taken."""
        with self._lock:
            return list(self.sessions.items())

    def _connect(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        with self._lock:
            seated = self._running and len(self.sessions) + len(self._seating) < self.max_sessions
            if seated:  # the lowest seat number free: the seats stay first_seat.. as tabs come and go
                taken = {v.seat for v in self.sessions.values()} | set(self._seating.values())
                seat = self._seating[cid] = min(set(range(self.first_seat, self.first_seat + self.max_sessions)) - taken)
        if not seated:
            n = self.max_sessions
            client.gui.add_markdown(
                f"**The lab is full** ({'its one seat is' if n == 1 else f'all {n} seats are'} taken). "
                "Please try again in a few minutes."
            )
            client.add_notification("The lab is full", "Every seat is taken; please try again shortly.", color="yellow")
            return
        view = None
        try:
            guard_values(client, lambda why: client.add_notification("Value refused", why, color="red", auto_close_seconds=5.0))
            view = SessionView(client, self.urdf, self.lessons, seat)
        finally:
            with self._lock:
                self._seating.pop(cid, None)
                gone = cid in self._left or not self._running
                self._left.discard(cid)
                if view is not None and not gone:
                    self.sessions[cid] = view
        if view is not None and gone:
            view.diagnose.close()
        elif view is not None:  # a tab opened (or reloaded) after the teacher started a mystery gets it
            with view.changes:  # read now: the teacher's next change (its seats include this one) comes after
                if self.class_mystery is not None:
                    view.start_mystery(self.class_mystery)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            view = self.sessions.pop(client.client_id, None)
            if client.client_id in self._seating:
                self._left.add(client.client_id)
        if view is not None:
            view.diagnose.close()

    def _loop(self) -> None:
        """Step every session each pass (at most STEP_PERIOD_S apart, on the pool's threads) while
        this thread draws the sessions whose frame is due (FrameClock: staggered, slower under
        load); pages whose frame is late are drawn while the steps run on too, so that a long
        pass (more simulations than the machine can run) does not stall them; a summary line
        every ``summary_every_s``. First the compiled core is warmed (compiled or read from its
        cache)."""
        # a thread coming back from a compiled tick waits for the GIL up to the switch interval
        # (5 ms by default) while another runs Python (rendering): with 30 sessions a pass would
        # spend most of its time waiting, so hand the GIL over more often
        sys.setswitchinterval(GIL_SWITCH_S)
        try:
            print(f"lab: compiled core ready in {warm_core():.1f} s", flush=True)
        except Exception:  # the sessions compile it themselves then
            traceback.print_exc()
        clock = self.clock = FrameClock(plot_hz=self.plot_hz)
        self.frames_dropped = 0
        #: since the last summary: the passes' wall seconds, the steps' wall seconds, the drawing's CPU seconds, passes
        self.loop_stats = np.zeros(4)
        last = time.perf_counter()
        usage_at = (last, *process_usage())  # (wall, CPU s, RSS MB) at the last summary
        woken = last  # when the pages' senders were last re-armed (wake_stuck_sender)
        while self._running:
            now = time.perf_counter()
            dt, last = now - last, now
            with self._lock:
                sessions = dict(self.sessions)
            views = list(sessions.values())
            pending = {
                self._pool.submit(self._step_group, views[k::STEP_GROUPS], self._batches[k], dt)
                for k in range(min(STEP_GROUPS, len(views)))
            }
            steps = list(pending)
            cpu0 = time.thread_time()
            until = time.perf_counter() + STEP_PERIOD_S
            stepping = self._draw(sessions, now, until)  # while the pool steps
            while pending:
                # back soon for the pages left while their group stepped, else for the late pages only
                _, pending = wait(pending, timeout=REDRAW_S if stepping else 1.0 / clock.min_hz)
                if pending or stepping:
                    stepping = self._draw(sessions, time.perf_counter(), until if stepping else 0.0)
            busy = time.perf_counter() - now
            # the display's rate follows how long the pool took to step every session (drawing
            # slows that down through the GIL): a pass that drew until its end is not "busy"
            stepped = max((f.result() for f in steps), default=now) - now
            self.loop_stats += (busy, stepped, time.thread_time() - cpu0, 1)
            clock.account(stepped if busy <= LAG_S else busy, dt)
            if now - usage_at[0] >= self.summary_every_s:
                usage_at = self._summary(sessions, usage_at)
            if now - woken >= WAKE_EVERY_S:
                woken = now
                for view in views:
                    wake_stuck_sender(view.client)
            time.sleep(max(0.0, STEP_PERIOD_S - busy))

    def _step_group(self, views: list[SessionView], batch: TickBatch, dt: float) -> float:
        """The ticks of a group of sessions for ``dt`` of wall time (on a pool thread): every
        simulation of the group in one call of the compiled core (``batch``, the group's from pass
        to pass), each session's lock held from its ticks' preparation to their accounting. A
        session whose lock is taken (a settings change under way) is stepped on its own after the
        group; a diverging session is reset, another session's failure is printed, the others go
        on; no failure takes the server down.
        Returns when it finished (perf_counter)."""
        held, busy = [], []
        for view in views:
            if view.client.client_id in self.sessions:  # else its tab closed meanwhile
                (held if view.lock.acquire(blocking=False) else busy).append(view)
        try:
            plan = [(view, n) for view in held if (n := view.ticks_due(dt))]
            failed = advance_engines([(view.engine, n) for view, n in plan], batch)
            for view, _ in plan:
                err = failed.get(view.engine)
                if isinstance(err, SimulationDiverged):
                    view.reset_diverged(err)
                elif err is not None:
                    traceback.print_exception(err)
        except Exception:
            traceback.print_exc()
        finally:
            for view in held:
                view.lock.release()
        for view in busy:
            self._step(view, dt)
        return time.perf_counter()

    def _step(self, view: SessionView, dt: float) -> None:
        """One session's ticks for ``dt`` of wall time, on their own; its failure never takes the server down."""
        if view.client.client_id in self.sessions:  # else its tab closed meanwhile
            try:
                view.tick(dt)
            except Exception:
                traceback.print_exc()

    def _draw(self, sessions: dict, now: float, until: float) -> bool:
        """Render the due frames, most overdue first, until ``until`` (perf_counter); late ones
        always. A page whose session is being stepped (its lock taken) stays due, unless late:
        returns whether one was left so."""
        left = False
        for cid, plots, late in self.clock.due(sessions.keys(), now):
            if time.perf_counter() > until and not late:
                break  # the rest stay due and go first next time
            if cid not in self.sessions:
                continue
            view = sessions[cid]
            if view.lock.locked() and not late:
                left = True
                continue
            self.frames_dropped += viser_race_dropped(view, plots)
            self.clock.drawn(cid, now, plots)
        return left

    def _summary(self, sessions: dict, since: tuple[float, float, float]) -> tuple[float, float, float]:
        """Print one line: sessions by mode, the worst real-time ratio, display rate, CPU, RSS."""
        wall, cpu, rss_mb = time.perf_counter(), *process_usage()
        modes: dict[str, int] = {}
        for view in sessions.values():
            modes[view.engine.settings.mode] = modes.get(view.engine.settings.mode, 0) + 1
        ratios = [r for r in (v.pace.ratio() for v in sessions.values() if not v.paused) if r is not None]
        parts = [f"lab: {len(sessions)} session{'' if len(sessions) == 1 else 's'}"]
        if modes:
            parts[0] += " (" + ", ".join(f"{k} {n}" for k, n in sorted(modes.items())) + ")"
        if ratios:
            parts.append(f"worst {min(ratios):.3f}× real time")
        parts.append(f"display {self.clock.hz:.0f} Hz")
        busy_s, stepped_s, draw_cpu_s, passes = self.loop_stats
        if passes:
            parts.append(
                f"a pass {1e3 * busy_s / passes:.1f} ms (stepping {1e3 * stepped_s / passes:.1f} ms, "
                f"{1e3 * draw_cpu_s / passes:.1f} ms of drawing CPU)"
            )
        self.loop_stats[:] = 0.0
        parts.append(f"CPU {100 * (cpu - since[1]) / max(wall - since[0], 1e-9):.0f} % of a core")
        parts.append(f"RSS {rss_mb:.0f} MB")
        if self.frames_dropped:
            parts.append(f"{self.frames_dropped} frame(s) dropped by viser's cross-thread race so far")
        print(", ".join(parts), flush=True)
        return wall, cpu, rss_mb

    def stop(self) -> None:
        """Stop the loop and the server; every session's diagnosis is cancelled and its folder removed."""
        if self.teacher is not None:
            self.teacher.stop()
        with self._lock:
            self._running = False
            views = list(self.sessions.values())
            self.sessions.clear()
        for view in views:
            view.diagnose.close()
        self.thread.join(timeout=2.0)
        self._pool.shutdown(wait=False, cancel_futures=True)
        self.server.stop()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python server.py", description="pneumatic-lab's dashboard: one simulated arm per browser tab."
    )
    ap.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; 0.0.0.0 for a classroom)")
    ap.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    ap.add_argument(
        "--max-sessions", type=int, default=MAX_SESSIONS, help=f"how many browser tabs may run at once (default {MAX_SESSIONS})"
    )
    ap.add_argument(
        "--summary-every", type=float, default=SUMMARY_EVERY_S, metavar="S", help="a load summary line every S s (default 30)"
    )
    ap.add_argument(
        "--teacher-port", type=int, default=0, help="port of the teacher's page (default 0: a free port, printed with the link)"
    )
    ap.add_argument(
        "--first-seat", type=int, default=1, help="number of this process's first seat (deploy/launch.py: 1, 31, 61, ...)"
    )
    ap.add_argument(
        "--plot-hz",
        type=float,
        default=PLOT_HZ,
        metavar="HZ",
        help=f"plots redrawn at most HZ times a second a page (default {PLOT_HZ:g}; lower it for a slow classroom network)",
    )
    args = ap.parse_args(argv)
    token = os.environ.get(TEACHER_TOKEN_ENV) or None
    if token is not None and not valid_token(token):
        ap.error(f"{TEACHER_TOKEN_ENV}: at least 16 letters, digits, '-' or '_'")
    if args.first_seat < 1:
        ap.error(f"--first-seat {args.first_seat}: must be at least 1")
    if not 1.0 <= args.plot_hz <= PLOT_HZ:
        ap.error(f"--plot-hz {args.plot_hz:g}: must be 1..{PLOT_HZ:g}")
    if not 1 <= args.port <= 65535:
        ap.error(f"--port {args.port}: must be 1..65535")
    if args.max_sessions < 1:
        ap.error(f"--max-sessions {args.max_sessions}: must be at least 1")
    if not args.summary_every > 0:
        ap.error(f"--summary-every {args.summary_every}: must be positive")
    # not port + 1: deploy/ starts processes on consecutive ports, and the next one's port must stay free
    teacher_port = args.teacher_port
    if not 0 <= teacher_port <= 65535 or teacher_port == args.port:
        ap.error(f"--teacher-port {teacher_port}: must be 0..65535 and not the dashboard's port")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    lab = LabServer(args.host, args.port, args.max_sessions, teacher_port, args.first_seat, token, args.plot_hz)
    lab.summary_every_s = args.summary_every
    host = {"127.0.0.1": "localhost", "0.0.0.0": network_address()}.get(args.host, args.host)
    port = lab.server.get_port()  # viser moves to the next free port when this one is taken
    print(f"pneumatic-lab dashboard at http://{host}:{port} (bound to {args.host}); Ctrl-C stops it", flush=True)
    if token is None:
        print(f"teacher's page (keep this link to yourself): {lab.teacher.url(host)}", flush=True)
    else:  # started by deploy/launch.py, which prints the page of the whole class
        print(f"this process's own teacher's page (its seats only): {lab.teacher.url(host)}", flush=True)
    try:
        while not stop.wait(1.0):
            pass
    finally:
        lab.stop()
    return 0


__all__ = ["LabServer", "SessionView", "main", "MODES", "Settings"]
