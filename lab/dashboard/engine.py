"""The live simulations of one dashboard session, with no knowledge of viser.

Modes (``Settings.mode``):
- ``torque_sine``: twin plants, arm held still, fed the same sine on one joint, one under the
  nonlinear law (17) and one under the proportional law, so the paper's Fig. 4 runs live;
- ``trajectory``: the five-pose path through computed torque or Slotine-Li (E3);
- ``hybrid_force``: the circle pressed on the table (E4), force estimated from pressures;
- ``hold``: the arm held at pose (a) by the same hierarchy.

Gains, frequency, amplitude and force apply live; the plant options (supply, realism
switches) and the mode rebuild the simulations. ``advance(n)`` steps every simulation n ticks
and keeps the display buffers; a diverging plant raises ``SimulationDiverged``.
"""

from __future__ import annotations

import io
import math
import tempfile
import zipfile
from collections import deque
from dataclasses import replace
from pathlib import Path

import numpy as np

from lab.control.hierarchy import TorqueHierarchy
from lab.control.hybrid import HybridForce, HybridGains, estimate_tip_force_n
from lab.control.references import FivePoseTrajectory, TableCircle, clip_to_limits
from lab.control.torque import EncoderVelocity, NonlinearTorque, ProportionalTorque, measured_torque_nm
from lab.control.tracking import ComputedTorque, ComputedTorqueGains, SlotineLi, SlotineLiGains
from lab.dashboard.ring import Ring
from lab.dashboard.settings import RANGES, REBUILD, Settings, checked
from lab.logs import write_run
from lab.model.arm import ArmModel
from lab.params import N_JOINTS, load_params
from lab.sim.experiments import PlantSettings, balanced_pressures, make_plant, mid_stroke_q, sidecar
from lab.sim.motion_experiments import e4_table
from lab.sim.mystery import draw_mystery
from lab.sim.sensors import Sensors
from lab.sim.simulator import MEASURED_COLUMNS, Simulation

DISPLAY_EVERY = 5  #: one display sample every 5 ticks (100 Hz at 500 Hz)
DISPLAY_SECONDS = 5.0  #: the plots' window [s]
RECORD_SECONDS = 20.0  #: how much a recording can hold [s]
ERROR_WINDOW_S = 2.0  #: running RMS / peak errors over this window [s]


class Channel:
    """One simulation with its display and record buffers."""

    def __init__(self, name: str, sim: Simulation, ref_names: tuple[str, ...], meta: dict) -> None:
        self.name, self.sim, self.meta = name, sim, meta
        self.names = MEASURED_COLUMNS + ref_names
        self.index = {n: k for k, n in enumerate(self.names)}
        rate = sim.rate_hz
        self.display = Ring(int(DISPLAY_SECONDS * rate / DISPLAY_EVERY), len(self.names))  #: the plots' rows
        self.record: deque[list[float]] = deque(maxlen=int(RECORD_SECONDS * rate))
        self.last: list[float] | None = None
        #: ``derived(row, sim) -> float`` adds one value per display row (the hybrid's force estimate)
        self.derived = None
        self.derived_values = Ring(self.display.capacity, 1)
        self.last_estimate: np.ndarray | None = None

    def step(self) -> None:
        # a tuple of floats: the garbage collector stops tracking it, so the 20 s record
        # (10 000 rows a channel) costs no collection pauses
        row = tuple(self.sim.step())
        self.record.append(row)
        if self.sim.n % DISPLAY_EVERY == 0:
            self.display.append(row)
            if self.derived is not None:
                self.derived_values.append(self.derived(row, self.sim))
        self.last = row

    def display_array(self) -> np.ndarray:
        """The display rows (rows x columns): a view of the ring, not a copy."""
        return self.display.view()

    def series(self, name: str) -> np.ndarray:
        return self.display_array()[:, self.index[name]]

    def columns(self, n_rows: int | None = None) -> dict[str, np.ndarray]:
        """The record as run columns: its last ``n_rows`` rows (all by default), ``t`` from 0."""
        rows = self.record if n_rows is None else list(self.record)[-n_rows:]
        data = np.array(rows)
        cols = {n: np.ascontiguousarray(data[:, k]) for n, k in self.index.items()}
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
        self.rebuild()

    # --- construction -----------------------------------------------------------------------

    def plant_settings(self) -> PlantSettings:
        s = self.settings
        return PlantSettings(
            p_supply_pa=s.p_supply_pa,
            valve_dynamics=s.valve_dynamics,
            current_limit_ma=s.driver_limit_ma,
            friction=s.friction,
            effects=(draw_mystery(s.mystery_seed).spec,) if s.mystery_seed >= 0 else (),
        )

    def rebuild(self) -> None:
        """New simulations for the current settings, from their start."""
        s = self.settings
        ps = self.plant_settings()
        if s.mode == "torque_sine":
            self.channels = [self._torque_channel(ps, name) for name in ("nonlinear", "proportional")]
        else:
            self.channels = [self._arm_channel(ps)]
        self.apply_gains()

    def _torque_channel(self, ps: PlantSettings, name: str) -> Channel:
        s = self.settings
        plant = make_plant(ps, (1, 2, 3), self.params, self.arm)
        q = mid_stroke_q(plant.params)
        p0 = 0.55 * plant.p_supply_pa
        x0 = plant.initial_state(q, [p0] * 3, [p0] * 3)
        ctrl = NonlinearTorque(plant.params) if name == "nonlinear" else ProportionalTorque(plant.params)
        jt = s.joint - 1

        def policy(m):
            st = self.settings
            w = 2.0 * math.pi * st.frequency_hz
            tau, dtau = [0.0] * N_JOINTS, [0.0] * N_JOINTS
            tau[jt] = st.amplitude_nm * math.sin(w * m.t)
            dtau[jt] = st.amplitude_nm * w * math.cos(w * m.t)
            return ctrl.current_ma(m, tau, dtau), tau

        sim = Simulation(plant, Sensors(plant.params.sensors, s.seed), ps.rate_hz, x0, policy)
        meta = sidecar("torque_sine", ps, plant, {"name": ctrl.name}, f"dashboard: sine on joint {s.joint}, {name} torque law")
        ch = Channel(name, sim, ("tau_ref1", "tau_ref2", "tau_ref3"), meta)
        ch.controller = ctrl
        return ch

    def _arm_channel(self, ps: PlantSettings) -> Channel:
        s = self.settings
        arm = self.arm
        table = None
        if s.mode == "hybrid_force":
            circle = TableCircle(force_n=s.force_n, laps=1e6)
            # E4's table, with a wider Coulomb smoothing than its 5 mm/s (4 RK4 steps a tick instead of ~20)
            table = replace(e4_table(circle, RANGES["force_n"][1]), slip_smoothing_m_s=0.02)
            q0 = arm.tip_inverse_kinematics(circle.start_m(), [0.0, math.radians(20.0), math.radians(-100.0)])
        else:
            traj = FivePoseTrajectory()
            q0 = np.array(traj.start_rad())
        plant = make_plant(ps, (), self.params, arm, table=table)
        x0 = plant.initial_state(q0, *balanced_pressures(plant, q0, arm.gravity(q0)))
        torque = NonlinearTorque(plant.params)
        level1 = TorqueHierarchy(torque, arm.effort_nm)
        if s.mode == "hybrid_force":
            outer = HybridForce(arm)
            names = ("x_ref", "y_ref", "z_ref", "fz_ref", "tau_ref1", "tau_ref2", "tau_ref3")

            def policy(m):
                fn = self.settings.force_n * circle.force_ramp(m.t)  # E4's quintic ramp, the live force
                x_d, xd_d, xdd_d = circle.sample(m.t)
                qd = level1.joint_velocity(m)
                currents, tau = level1.currents(m, qd, outer.torque_ref(m.q, qd, x_d, xd_d, xdd_d, fn))
                return currents, [*x_d, -fn, *tau]

            experiment, text = "hybrid_force", "dashboard: circle on the table"
        else:
            outer = SlotineLi(arm) if s.outer == "slotine_li" else ComputedTorque(arm)
            names = ("q_ref1", "q_ref2", "q_ref3", "tau_ref1", "tau_ref2", "tau_ref3")
            hold = s.mode == "hold"
            period = traj.duration_s

            def policy(m):
                q_d, qd_d, qdd_d = clip_to_limits(*traj.sample(0.0 if hold else m.t % period), arm.q_lower_rad, arm.q_upper_rad)
                qd = level1.joint_velocity(m)
                currents, tau = level1.currents(m, qd, outer.torque_ref(m.q, qd, q_d, qd_d, qdd_d))
                return currents, [*q_d, *tau]

            experiment, text = ("free" if hold else "trajectory"), f"dashboard: {s.mode} with {outer.name}"
        sim = Simulation(plant, Sensors(plant.params.sensors, s.seed), ps.rate_hz, x0, policy)
        meta = sidecar(experiment, ps, plant, {"name": f"{outer.name}+{torque.name}"}, text)
        ch = Channel(s.mode, sim, names, meta)
        ch.controller, ch.outer = torque, outer
        if s.mode == "hybrid_force":
            velocity = EncoderVelocity()  # the display's own, from the displayed encoder angles

            def derived(row, sim):
                ch.last_estimate = self._estimate_n(ch, row, velocity.update(row[0], row[1:4]))
                return float(ch.last_estimate[2])

            ch.derived = derived
        return ch

    def _estimate_n(self, ch: Channel, row: list[float], qd) -> np.ndarray:
        """The pressure-based tip force on the table [N] (§5.6) from one logged row."""
        ix = ch.index
        q = [row[ix[f"q{j}"]] for j in (1, 2, 3)]
        tau = [
            c.pulley_radius_m * c.area_m2 * (row[ix[f"pa{j + 1}"]] - row[ix[f"pb{j + 1}"]])
            for j, c in enumerate(self.params.cylinders)
        ]
        return estimate_tip_force_n(self.arm, q, qd, tau)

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
        s = self.settings
        for ch in self.channels:
            c = ch.controller
            if isinstance(c, NonlinearTorque):
                c.k_tau_per_s = (s.k_tau_per_s,) * 3
            else:
                c.kp_ma_per_nm = (s.kp_ma_per_nm,) * 3
            outer = getattr(ch, "outer", None)
            if isinstance(outer, ComputedTorque):
                outer.__init__(self.arm, ComputedTorqueGains(s.omega_rad_s))
            elif isinstance(outer, SlotineLi):
                outer.__init__(self.arm, SlotineLiGains(s.lambda_per_s))
            elif isinstance(outer, HybridForce):
                outer.gains = HybridGains()

    # --- running ----------------------------------------------------------------------------

    @property
    def rate_hz(self) -> float:
        return self.channels[0].sim.rate_hz

    @property
    def t(self) -> float:
        return self.channels[0].sim.t

    def advance(self, n_ticks: int) -> None:
        """Step every simulation ``n_ticks`` ticks (raises SimulationDiverged)."""
        for ch in self.channels:
            for _ in range(n_ticks):
                ch.step()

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


__all__ = ["Engine", "measured_torque_nm"]
