"""The fixed-rate tick loop (MODEL.md §8.2): sample, compute, hold the current, integrate.

At tick k (t_k = k T_c) the sensors read the plant, the policy returns the commanded currents,
the 12-bit D/A quantises them, and the plant is integrated over [t_k, t_k+1] with the current
held (ZOH). The integrator never steps across a tick. Row k of the log holds the measurements
at t_k and the current sent from t_k on, as LOG_FORMAT.md says.

A :class:`lab.control.law.ControlLaw` on a plant whose effects are all compiled runs on the
compiled tick (:class:`CompiledSimulation`, :mod:`lab.sim.tick`); a Python policy, or a plant
with an effect written in Python, runs on :class:`Simulation`'s Python loop over the same
sensor, D/A and plant functions, so both give the same rows for the same seed.
"""

from __future__ import annotations

import gc
import math
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass

import numpy as np
from numba import typed

from lab.control.law import ControlLaw
from lab.control.measurement import Measurement
from lab.errors import SimulationDiverged
from lab.model.valve import dac_quantise_ma
from lab.params import N_JOINTS
from lab.sim import tick
from lab.sim.plant import Plant, rk4_step
from lab.sim.sensors import Sensors

#: The logged columns of every run, in this order, before the policy's references.
MEASURED_COLUMNS = ("t", "q1", "q2", "q3", "pa1", "pa2", "pa3", "pb1", "pb2", "pb3", "i1", "i2", "i3", "ps", "fx", "fy", "fz")
MIN_RATE_HZ, MAX_RATE_HZ = 200.0, 2000.0
#: The step keeps h * (fastest rate of the dynamics) at or below this (RK4; checked by the benchmark).
STEP_RATE_PRODUCT = 0.6
#: Longest run :meth:`Simulator.run` accepts, in ticks (1000 s at 500 Hz): the log and the states
#: take ~0.4 kB a tick in memory and the CSV ~0.4 kB a tick more while it is written (~0.5 GB here).
MAX_RUN_TICKS = 500_000
#: Most RK4 steps per tick (h = 0.2 us at 500 Hz; the benchmark's fine reference takes 40).
MAX_SUBSTEPS = 10_000
#: A run longer than this in wall time reports its progress on stderr [s].
PROGRESS_AFTER_S = 3.0
_REPORT_PROGRESS: ContextVar[bool] = ContextVar("report_progress", default=False)


@contextmanager
def reporting_progress() -> Iterator[None]:
    """Within this block, every :meth:`Simulator.run` longer than :data:`PROGRESS_AFTER_S` of wall
    time reports its progress on stderr (the command line's ``simulate``)."""
    token = _REPORT_PROGRESS.set(True)
    try:
        yield
    finally:
        _REPORT_PROGRESS.reset(token)


#: A policy maps one tick's measurement to (currents [mA], reference values for the log, in the
#: order of the ``ref_names`` given to :meth:`Simulator.run`).
Policy = Callable[[Measurement], tuple[list[float], list[float]]]


def check_rate_hz(rate_hz: float) -> None:
    """Raise ValueError unless the controller tick is within 200..2000 Hz."""
    if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
        raise ValueError(f"rate_hz = {rate_hz} outside the allowed {MIN_RATE_HZ:.0f}..{MAX_RATE_HZ:.0f} Hz")


def check_run_size(n_ticks: int, rate_hz: float, n_substeps: int | None = None) -> None:
    """Raise ValueError (before any memory is taken) for a run beyond :data:`MAX_RUN_TICKS` ticks
    or :data:`MAX_SUBSTEPS` RK4 steps a tick."""
    if n_ticks > MAX_RUN_TICKS:
        raise ValueError(
            f"duration {n_ticks / rate_hz:g} s at {rate_hz:g} Hz is {n_ticks} ticks; a run holds at most "
            f"{MAX_RUN_TICKS} ticks ({MAX_RUN_TICKS / rate_hz:g} s at {rate_hz:g} Hz) in memory"
        )
    if n_substeps is not None and n_substeps > MAX_SUBSTEPS:
        raise ValueError(f"substeps = {n_substeps}: at most {MAX_SUBSTEPS} RK4 steps per tick")


def choose_substeps(plant: Plant, q_rad, rate_hz: float, step_rate_product: float = STEP_RATE_PRODUCT) -> int:
    """Number of RK4 steps per tick so that h * max_rate <= ``step_rate_product``."""
    period = 1.0 / rate_hz
    return max(1, math.ceil(period * plant.max_rate_per_s(q_rad) / step_rate_product))


@dataclass
class SimResult:
    """What a run produced: log columns (measured), the true states at each tick, warnings."""

    columns: dict[str, np.ndarray]
    states: np.ndarray  #: true plant state at each tick, shape (n_ticks, n_states)
    n_substeps: int
    pressure_warnings: int  #: ticks x chambers more than 2 % outside [P_atm, P_s]


class Simulation:
    """A run in progress: :meth:`step` advances one tick and returns its log row.

    The row holds :data:`MEASURED_COLUMNS` then the policy's reference values. ``x`` is the
    true plant state at the current tick ``n`` (time ``t``). The dashboard steps these live;
    :class:`Simulator` runs one to the end.
    """

    def __init__(
        self, plant: Plant, sensors: Sensors, rate_hz: float, x0: list[float], policy: Policy, n_substeps: int | None = None
    ) -> None:
        check_rate_hz(rate_hz)
        self.plant, self.sensors, self.rate_hz, self.policy = plant, sensors, rate_hz, policy
        self.period = 1.0 / rate_hz
        self.n_substeps = n_substeps or choose_substeps(plant, x0[0:3], rate_hz)
        check_run_size(0, rate_hz, self.n_substeps)
        self._h = self.period / self.n_substeps
        self._valves = plant.params.valves
        self.has_table = plant.options.table is not None
        self.x = list(x0)
        plant.check_state(0.0, self.x)
        self.n = 0
        self.pressure_warnings = 0

    @property
    def t(self) -> float:
        return self.n * self.period

    def step(self) -> list[float]:
        """Measure, compute and hold the current, integrate to the next tick; the tick's log row."""
        plant, x = self.plant, self.x
        t = self.n * self.period
        f_env = (-plant.tip_force_n(x[0:3], x[3:6])).tolist() if self.has_table else (0.0, 0.0, 0.0)
        m = self.sensors.measure(t, x, plant.supply_pressure_pa(t, x), f_env)
        i_ctrl, ref = self.policy(m)
        if not all(map(math.isfinite, i_ctrl)):
            raise SimulationDiverged(
                f"controller returned a non-finite current {i_ctrl} at t = {t:.4f} s; state: {plant.describe(x)}"
            )
        valves = self._valves
        i_cmd = [dac_quantise_ma(valves[j], i_ctrl[j]) for j in range(N_JOINTS)]
        self.x = rk4_step(plant, t, x, i_cmd, self._h, self.n_substeps)
        self.n += 1
        self.pressure_warnings += plant.check_state(t + self.period, self.x)
        return [t, *m.q, *m.pa, *m.pb, *i_cmd, m.ps, *m.f_tip, *ref]

    def advance(self, n_ticks: int, rows: np.ndarray, states: np.ndarray) -> None:
        """``n_ticks`` ticks: their log rows into ``rows`` and the true states at each tick into ``states``."""
        for k in range(n_ticks):
            states[k] = self.x
            row = self.step()
            if len(row) != rows.shape[1]:
                n_refs = rows.shape[1] - len(MEASURED_COLUMNS)
                raise ValueError(f"policy returned {len(row) - len(MEASURED_COLUMNS)} reference values for {n_refs} names")
            rows[k] = row


class TickBatch:
    """Runs the compiled ticks of several :class:`CompiledSimulation` jobs (:meth:`CompiledSimulation.job`)
    in one call of the compiled core (:func:`lab.sim.tick.advance`): the GIL is released and
    taken back once for all of them. The typed list the core reads is rebuilt only when a job is
    not the one of the last call (about 50 us a job), so a caller that steps the same simulations
    pass after pass pays for one dispatch."""

    def __init__(self) -> None:
        self._jobs: tuple = ()
        self._list = None

    def run(self, jobs: tuple) -> None:
        if not jobs:
            return
        if len(jobs) != len(self._jobs) or any(a is not b for a, b in zip(jobs, self._jobs)):
            self._list = typed.List(jobs)
            self._jobs = jobs
        tick.advance(self._list)


class CompiledSimulation(Simulation):
    """A run of a :class:`ControlLaw` whose ticks run in the compiled core (:func:`lab.sim.tick.advance`,
    without the GIL); :meth:`step` runs the same law from Python (the same rows).

    :meth:`advance` runs ticks at once; a caller stepping many simulations together (the
    dashboard) takes each one's :meth:`job`, runs them all in one :class:`TickBatch` and calls
    :meth:`ran` on each."""

    def __init__(
        self, plant: Plant, sensors: Sensors, rate_hz: float, x0: list[float], law: ControlLaw, n_substeps: int | None = None
    ) -> None:
        if not plant.compiled:
            raise ValueError("a plant with an effect written in Python runs on the Python tick loop (Simulation)")
        super().__init__(plant, sensors, rate_hz, x0, law.policy(), n_substeps)
        self.law = law
        valves = plant.params.valves
        self._dac = np.array([v.dac_step_ma for v in valves] + [float(v.dac_max_code) for v in valves])
        self._out = np.zeros(tick.OUT_SIZE, np.int64)
        self._bad = np.zeros(3)
        self._ctl = np.zeros(2, np.int64)  #: the job's ticks to run and its first tick
        self._x = np.array(self.x, dtype=float)  #: the state the compiled core steps in place
        self._job: tuple = ()
        self._job_key: tuple = ()

    def advance(self, n_ticks: int, rows: np.ndarray, states: np.ndarray) -> None:
        done = 0
        while done < n_ticks:
            TickBatch().run((self.job(n_ticks - done, rows[done:n_ticks], states[done:n_ticks]),))
            done += self._account()

    def job(self, n_ticks: int, rows: np.ndarray, states: np.ndarray) -> tuple:
        """The compiled tick's arguments (:func:`lab.sim.tick.advance`) for the next ``n_ticks``
        ticks from the state now, their rows and states into the first ``n_ticks`` of ``rows`` and
        ``states``: the same tuple from call to call while the arrays it holds stay the same (a
        new noise block, new buffers or a new law make a new one)."""
        sensors, law, out = self.sensors, self.law, self._out
        sensors.refill()
        out[:] = 0
        out[tick.NOISE_ROW] = sensors.k
        self._ctl[0], self._ctl[1] = n_ticks, self.n
        self._x[:] = self.x
        key = (sensors.block, law.K, law.G, law.C, law.rb, law.act, rows, states)
        if any(a is not b for a, b in zip(key, self._job_key)) or not self._job:
            plant = self.plant
            self._job = (
                self._ctl, self.period, self._h, self.n_substeps, self._x, plant.coefficients, plant.rigid_body,
                plant.effect_kinds, plant.effect_offsets, plant.effect_params_at, plant.effect_params, plant._S,
                sensors.encoder_step_rad, sensors.block, bool(sensors.noise), self._dac, law.K, law.G, law.C, law.rb,
                law.act, rows, states, out, self._bad,
            )  # fmt: skip
            self._job_key = key
        return self._job

    def ran(self, n_ticks: int, rows: np.ndarray, states: np.ndarray) -> None:
        """After a :class:`TickBatch` ran ``job(n_ticks, rows, states)``: the run's time and state
        moved on, the ticks a used-up noise block left run too; raises SimulationDiverged."""
        done = self._account()
        if done < n_ticks:
            self.advance(n_ticks - done, rows[done:n_ticks], states[done:n_ticks])

    def _account(self) -> int:
        """The outcome of the job just run: the ticks it did (the time, noise row, warnings and
        state moved on by them); raises SimulationDiverged, naming the time and the state."""
        out, plant = self._out, self.plant
        self.sensors.k = int(out[tick.NOISE_ROW])
        done = int(out[tick.DONE])
        self.n += done
        self.pressure_warnings += int(out[tick.WARNINGS])
        self.x = self._x.tolist()
        status = out[tick.STATUS]
        if status in (tick.FINISHED, tick.NEED_NOISE):
            return done
        t = self.t
        if status == tick.DIVERGED:
            self.n += 1
            plant.check_state(self.t, self.x)  # raises, naming the time and the state
        what = (
            "outer loop returned a non-finite torque" if status == tick.OUTER_BAD else "controller returned a non-finite current"
        )
        raise SimulationDiverged(f"{what} {self._bad.tolist()} at t = {t:.4f} s; state: {plant.describe(self.x)}")


def start(
    plant: Plant, sensors: Sensors, rate_hz: float, x0: list[float], control: Policy | ControlLaw, n_substeps: int | None = None
) -> Simulation:
    """A run of ``control``: a :class:`ControlLaw` on a compiled plant runs compiled, anything else
    (a Python policy, a plant with a Python effect) on the Python tick loop."""
    if isinstance(control, ControlLaw):
        if plant.compiled:
            return CompiledSimulation(plant, sensors, rate_hz, x0, control, n_substeps)
        control = control.policy()
    return Simulation(plant, sensors, rate_hz, x0, control, n_substeps)


class Simulator:
    """Runs a plant under a policy at ``rate_hz`` with the sensor models applied."""

    def __init__(self, plant: Plant, sensors: Sensors, rate_hz: float = 500.0, n_substeps: int | None = None) -> None:
        check_rate_hz(rate_hz)
        self.plant, self.sensors, self.rate_hz = plant, sensors, rate_hz
        self.n_substeps = n_substeps

    def run(self, x0: list[float], duration_s: float, policy: Policy | ControlLaw, ref_names: tuple[str, ...] = ()) -> SimResult:
        """Run ``duration_s`` [s] from ``x0`` under ``policy`` (a :class:`ControlLaw` runs compiled and
        names its references itself); inside :func:`reporting_progress`, a run taking over
        :data:`PROGRESS_AFTER_S` of wall time reports its progress on stderr."""
        if isinstance(policy, ControlLaw):
            ref_names = policy.ref_names
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s = {duration_s!r}: must be a finite positive number")
        n_ticks = int(round(duration_s * self.rate_hz))
        if n_ticks < 2:
            raise ValueError(f"duration {duration_s} s is shorter than two ticks at {self.rate_hz} Hz")
        check_run_size(n_ticks, self.rate_hz, self.n_substeps)
        sim = start(self.plant, self.sensors, self.rate_hz, x0, policy, self.n_substeps)
        n_cols = len(MEASURED_COLUMNS) + len(ref_names)
        rows = np.zeros((n_ticks, n_cols))
        states = np.zeros((n_ticks, len(sim.x)))
        progress = _REPORT_PROGRESS.get()
        start_s = time.monotonic()
        next_report = start_s + PROGRESS_AFTER_S
        chunk = 256 if not isinstance(sim, CompiledSimulation) else 4096
        gc_was_enabled = gc.isenabled()
        gc.disable()  # the loop makes no reference cycles; collections over the growing log cost ~20 %
        try:
            for k in range(0, n_ticks, chunk):
                m = min(chunk, n_ticks - k)
                sim.advance(m, rows[k : k + m], states[k : k + m])
                if progress and time.monotonic() >= next_report:
                    next_report += 2.0
                    print(
                        f"simulating: t = {sim.t:.1f} of {n_ticks / self.rate_hz:g} s ({100.0 * (k + m) / n_ticks:.0f} %), "
                        f"{time.monotonic() - start_s:.0f} s of wall time",
                        file=sys.stderr,
                        flush=True,
                    )
        finally:
            if gc_was_enabled:
                gc.enable()
        if sim.pressure_warnings:
            print(
                f"warning: a chamber pressure was more than 2 % outside [P_atm, P_s] on {sim.pressure_warnings} tick-chambers",
                file=sys.stderr,
            )
        names = MEASURED_COLUMNS + tuple(ref_names)
        columns = {name: np.ascontiguousarray(rows[:, c]) for c, name in enumerate(names)}
        if not sim.has_table:
            for name in ("fx", "fy", "fz"):
                del columns[name]
        return SimResult(columns, states, sim.n_substeps, sim.pressure_warnings)
