"""The live simulations of one dashboard session, with no knowledge of viser.

Modes (``Settings.mode``):
- ``torque_sine``: twin plants, arm held still, fed the same sine on one joint, one under the
  nonlinear law (17) and one under the proportional law, so the paper's Fig. 4 runs live;
- ``trajectory``: the five-pose path through computed torque or Slotine-Li (E3);
- ``hybrid_force``: the circle pressed on the table (E4), force estimated from pressures;
- ``hold``: the arm held at pose (a) by the same hierarchy.

Each mode is the experiment ``simulate`` runs (:mod:`lab.sim.experiments` /
:mod:`lab.sim.motion_experiments`: the same Setup, plant, start state and control law), with
the settings of :meth:`Engine.experiment_settings`; a recording equals ``simulate``'s run of
those settings and seed, sample for sample. Gains, frequency, amplitude and force apply live
(the law's numbers change in place); the plant options (supply, realism switches) and the mode
rebuild the simulations. ``advance(n)`` steps every simulation n ticks in the compiled core
(without the GIL) and keeps the display buffers; a diverging plant raises ``SimulationDiverged``.
"""

from __future__ import annotations

import io
import tempfile
import zipfile
from pathlib import Path

import numpy as np
from numba import njit

from lab.control.hybrid import pressure_force_estimate
from lab.control.torque import VELOCITY_STATE, measured_torque_nm
from lab.dashboard.ring import Ring
from lab.dashboard.settings import RANGES, REBUILD, Settings, checked
from lab.logs import write_run
from lab.model.arm import ArmModel
from lab.params import load_params
from lab.sim import experiments as ex
from lab.sim import motion_experiments as mx
from lab.sim.mystery import draw_mystery
from lab.sim.simulator import MEASURED_COLUMNS, CompiledSimulation, TickBatch

DISPLAY_EVERY = 5  #: one display sample every 5 ticks (100 Hz at 500 Hz)
DISPLAY_SECONDS = 5.0  #: the plots' window [s]
RECORD_SECONDS = 20.0  #: how much a recording can hold [s]
ERROR_WINDOW_S = 2.0  #: running RMS / peak errors over this window [s]
#: The dashboard's table: E4's, with a wider Coulomb smoothing than its 5 mm/s (4 RK4 steps a
#: tick instead of ~20), the step chosen for the force slider's top
TABLE_SLIP_M_S = 0.02
ENDLESS_LAPS = 1e6
#: the encoder angles and the chamber pressures in a logged row (MEASURED_COLUMNS)
Q_AT, PA_AT, PB_AT = (MEASURED_COLUMNS.index(f"{n}1") for n in ("q", "pa", "pb"))


@njit(cache=True)  # not lab.jit.kernel: microseconds of work that keep the GIL (handing it back costs a switch interval)
def pressure_forces(rb, ra, velocity, rows, est):
    """Each logged row's pressure-based tip force [N] into ``est`` (rows x 3; ``velocity``: the
    encoders' backward difference state, carried from row to row)."""
    for k in range(rows.shape[0]):
        r = rows[k]
        pressure_force_estimate(rb, ra, velocity, r[0], r[Q_AT : Q_AT + 3], r[PA_AT : PA_AT + 3], r[PB_AT : PB_AT + 3], est[k])


class Channel:
    """One simulation (an experiment's :class:`lab.sim.experiments.Setup`) with its display and record buffers."""

    def __init__(self, name: str, setup: ex.Setup, ps: ex.PlantSettings, seed: int) -> None:
        self.name, self.setup, self.ps = name, setup, ps
        self.sim = setup.start(ps, seed)
        self.names = MEASURED_COLUMNS + setup.law.ref_names
        self.index = {n: k for k, n in enumerate(self.names)}
        rate = self.sim.rate_hz
        self.display = Ring(int(DISPLAY_SECONDS * rate / DISPLAY_EVERY), len(self.names))  #: the plots' rows
        self.record = Ring(int(RECORD_SECONDS * rate), len(self.names))
        self.last: np.ndarray | None = None
        #: ``derived(rows) -> values`` adds one value per display row (the hybrid's force estimate)
        self.derived = None
        self.derived_values = Ring(self.display.capacity, 1)
        self.last_estimate: np.ndarray | None = None
        self._rows = np.zeros((0, len(self.names)))
        self._states = np.zeros((0, len(self.sim.x)))

    @property
    def controller(self):
        """The torque loop running now (its gains as set)."""
        return self.setup.law.torque_loop

    @property
    def outer(self):
        """The outer law running now (None for the torque sine)."""
        return self.setup.law.outer

    @property
    def meta(self) -> dict:
        """The sidecar of a recording: the experiment's, with the gains as they are now."""
        meta = self.setup.sidecar(self.ps)
        return {**meta, "description": f"dashboard ({self.name}): {meta['description']}"}

    def begin(self, n_ticks: int) -> tuple | None:
        """The compiled core's job for the next ``n_ticks`` ticks (:meth:`CompiledSimulation.job`),
        for a :class:`TickBatch` to run before :meth:`end`; None for a plant with a Python effect
        (:meth:`end` steps it)."""
        if len(self._rows) < n_ticks:
            self._rows = np.zeros((n_ticks, len(self.names)))
            self._states = np.zeros((n_ticks, len(self.sim.x)))
        self._n0 = self.sim.n
        if not isinstance(self.sim, CompiledSimulation):
            return None
        return self.sim.job(n_ticks, self._rows, self._states)

    def end(self, n_ticks: int) -> None:
        """After :meth:`begin`'s job ran: the ticks' rows into the record and the display
        (raises SimulationDiverged)."""
        if isinstance(self.sim, CompiledSimulation):
            self.sim.ran(n_ticks, self._rows, self._states)
        else:
            self.sim.advance(n_ticks, self._rows[:n_ticks], self._states[:n_ticks])
        rows = self._rows[:n_ticks]
        self.record.extend(rows)
        shown = rows[(-(self._n0 + 1)) % DISPLAY_EVERY :: DISPLAY_EVERY]  # the rows after which sim.n % 5 == 0
        self.display.extend(shown)
        if self.derived is not None and len(shown):
            self.derived_values.extend(self.derived(shown)[:, None])
        self.last = rows[-1].copy()

    def display_array(self) -> np.ndarray:
        """The display rows (rows x columns): a view of the ring, not a copy."""
        return self.display.view()

    def series(self, name: str) -> np.ndarray:
        return self.display_array()[:, self.index[name]]

    def columns(self, n_rows: int | None = None) -> dict[str, np.ndarray]:
        """The record as run columns: its last ``n_rows`` rows (all by default), ``t`` from 0."""
        data = self.record.view()
        if n_rows is not None:
            data = data[-n_rows:]
        cols = {n: np.array(data[:, k]) for n, k in self.index.items()}
        if not self.sim.has_table:
            for n in ("fx", "fy", "fz"):
                del cols[n]
        cols["t"] = cols["t"] - cols["t"][0]
        return cols


class Engine:
    """The simulations of one session and the quantities the page shows."""

    def __init__(self, settings: Settings | None = None, arm: ArmModel | None = None) -> None:
        self.params = load_params()
        self.arm = arm or ArmModel()
        self.settings = settings or Settings()
        self.channels: list[Channel] = []
        self.last_diagnosis: dict | None = None  #: the Diagnose tab's last result for this session
        self.lesson_state: dict = {}  #: what the open lesson's objective keeps between checks (cleared when one opens)
        self.rebuild()

    # --- construction -----------------------------------------------------------------------

    def plant_settings(self) -> ex.PlantSettings:
        s = self.settings
        return ex.PlantSettings(
            p_supply_pa=s.p_supply_pa,
            valve_dynamics=s.valve_dynamics,
            current_limit_ma=s.driver_limit_ma,
            friction=s.friction,
            effects=(draw_mystery(s.mystery_seed).spec,) if s.mystery_seed >= 0 else (),
        )

    def experiment_settings(self, channel: str | None = None):
        """The settings of the experiment this session runs (``simulate``'s dataclasses): the
        torque sine under the ``channel`` law, the endless five-pose tour (or the hold), or E4's
        circle with the dashboard's table and endless laps."""
        s = self.settings
        loop = {"k_tau_per_s": s.k_tau_per_s, "kp_ma_per_nm": s.kp_ma_per_nm}
        if s.mode == "torque_sine":
            return ex.TorqueSineSettings(
                joint=s.joint, amplitude_nm=s.amplitude_nm, frequency_hz=s.frequency_hz, controller=channel, **loop
            )
        if s.mode == "hybrid_force":
            return mx.HybridSettings(
                force_n=s.force_n, laps=ENDLESS_LAPS, table_slip_m_s=TABLE_SLIP_M_S, step_force_n=RANGES["force_n"][1], **loop
            )
        return mx.TrajectorySettings(
            outer=s.outer, omega_rad_s=s.omega_rad_s, lambda_per_s=s.lambda_per_s, repeat=True, hold=s.mode == "hold", **loop
        )

    def _setup(self, ps: ex.PlantSettings, es) -> ex.Setup:
        if isinstance(es, ex.TorqueSineSettings):
            return ex.torque_sine_setup(es, ps, self.params, self.arm)
        if isinstance(es, mx.HybridSettings):
            return mx.hybrid_setup(es, ps, self.params, self.arm)
        return mx.trajectory_setup(es, ps, self.params, self.arm)

    def rebuild(self) -> None:
        """New simulations for the current settings, from their start."""
        s = self.settings
        ps = self.plant_settings()
        names = ("nonlinear", "proportional") if s.mode == "torque_sine" else (s.mode,)
        self.channels = [Channel(name, self._setup(ps, self.experiment_settings(name)), ps, s.seed) for name in names]
        if s.mode == "hybrid_force":
            ch = self.channels[0]
            rb, ra = self.arm.coefficients, np.array([c.pulley_radius_m * c.area_m2 for c in self.params.cylinders])
            velocity = np.zeros(VELOCITY_STATE)  # the display's own, from the displayed encoder angles

            def derived(rows):
                """The pressure-based tip force on the table [N] (§5.6) from each of these logged rows (compiled)."""
                est = np.zeros((len(rows), 3))
                pressure_forces(rb, ra, velocity, np.ascontiguousarray(rows), est)  # one compiled signature
                ch.last_estimate = est[-1]
                return est[:, 2]

            ch.derived = derived

    # --- live changes -----------------------------------------------------------------------

    def update(self, **changes) -> None:
        """Change settings (range-checked); rebuilds only when a plant option or the mode changes."""
        old = self.settings
        self.settings = checked(old, **changes)
        if any(getattr(old, k) != getattr(self.settings, k) for k in REBUILD):
            self.rebuild()
        else:
            self.apply_gains()

    def apply_gains(self) -> None:
        """The live settings (gains, the sine, the force) into the running laws, their state kept."""
        for ch in self.channels:
            ex.retune(ch.setup.law, self.experiment_settings(ch.name))

    # --- running ----------------------------------------------------------------------------

    @property
    def rate_hz(self) -> float:
        return self.channels[0].sim.rate_hz

    @property
    def t(self) -> float:
        return self.channels[0].sim.t

    def advance(self, n_ticks: int) -> None:
        """Step every simulation ``n_ticks`` ticks (raises SimulationDiverged); the ticks run in the
        compiled core without the GIL, so sessions advance in parallel from several threads."""
        batch = self.__dict__.setdefault("_batch", TickBatch())  # its compiled call's job list, kept from call to call
        failed = advance_engines([(self, n_ticks)], batch)
        if failed:
            raise failed[self]

    # --- what the page shows ----------------------------------------------------------------

    def joint_angles(self) -> np.ndarray:
        return np.array(self.channels[0].sim.x[0:3])

    def torque_errors(self) -> dict[str, tuple[float, float]]:
        """Running (RMS, peak) torque error of each torque channel over the last 2 s [N m]."""
        out = {}
        j = self.settings.joint
        n = int(ERROR_WINDOW_S * self.rate_hz / DISPLAY_EVERY)
        for ch in self.channels:
            if "tau_ref1" not in ch.index or self.settings.mode != "torque_sine":
                continue
            ra = self.params.cylinders[j - 1].pulley_radius_m * self.params.cylinders[j - 1].area_m2
            if not ch.display:
                continue
            e = (ra * (ch.series(f"pa{j}") - ch.series(f"pb{j}")) - ch.series(f"tau_ref{j}"))[-n:]
            out[ch.name] = (float(np.sqrt(np.mean(e**2))), float(np.max(np.abs(e))))
        return out

    def tracking_errors_deg(self) -> list[float]:
        """Running RMS joint tracking error over the last 2 s [deg] (trajectory and hold)."""
        ch = self.channels[0]
        if "q_ref1" not in ch.index:
            return []
        n = int(ERROR_WINDOW_S * self.rate_hz / DISPLAY_EVERY)
        if not ch.display:
            return [0.0, 0.0, 0.0]
        return [float(np.degrees(np.sqrt(np.mean(((ch.series(f"q{j}") - ch.series(f"q_ref{j}"))[-n:]) ** 2)))) for j in (1, 2, 3)]

    def forces_n(self) -> dict[str, np.ndarray]:
        """Tip forces on the table now [N]: commanded, sensor and the pressure-based estimate."""
        ch = self.channels[0]
        if ch.last is None or "fz_ref" not in ch.index:
            return {}
        r, ix = ch.last, ch.index
        est = ch.last_estimate  # from the last displayed row's measured signals
        if est is None:
            return {}
        return {
            "command": np.array([0.0, 0.0, r[ix["fz_ref"]]]),
            "sensor": np.array([r[ix["fx"]], r[ix["fy"]], r[ix["fz"]]]),
            "estimate": est,
        }

    def recording_zip(self, seconds: float = RECORD_SECONDS) -> bytes:
        """The last ``seconds`` recorded of every channel as LOG_FORMAT.md runs (CSV + JSON) in one
        zip; the record itself is left whole."""
        n_rows = max(2, int(seconds * self.rate_hz))
        buf = io.BytesIO()
        with tempfile.TemporaryDirectory() as d, zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for ch in self.channels:
                if len(ch.record) < 2:
                    continue
                path = Path(d) / f"{ch.name}.csv"
                write_run(path, ch.columns(n_rows), ch.meta)
                z.write(path, path.name)
                z.write(path.with_suffix(".json"), path.with_suffix(".json").name)
        return buf.getvalue()


def advance_engines(plan: list[tuple[Engine, int]], batch: TickBatch) -> dict[Engine, Exception]:
    """Step each engine of ``plan`` its number of ticks, every channel's ticks in one call of the
    compiled core (``batch``, kept by the caller from pass to pass: see :class:`TickBatch`).
    Returns the engines that failed, with the error (SimulationDiverged when a plant diverged);
    the other engines go on. Should the one call itself fail (a job the compiled core cannot
    take), each engine's jobs run on their own, so that only the engine at fault is returned."""
    failed: dict[Engine, Exception] = {}
    todo, jobs = [], {}
    for e, n in plan:
        try:
            begun = [(ch, ch.begin(n)) for ch in e.channels]
        except Exception as err:
            failed[e] = err
            continue
        todo += [(e, ch, n) for ch, _ in begun]
        jobs[e] = tuple(job for _, job in begun if job is not None)
    try:
        batch.run(tuple(job for js in jobs.values() for job in js))
    except Exception:
        for e, js in jobs.items():
            try:
                TickBatch().run(js)
            except Exception as err:
                failed[e] = err
    todo = [(e, ch, n) for e, ch, n in todo if e not in failed]
    for e, ch, n in todo:
        try:
            ch.end(n)
        except Exception as err:
            failed.setdefault(e, err)
    return failed


__all__ = ["Engine", "advance_engines", "measured_torque_nm"]
