"""The plant: rigid arm, cylinders, valves and effects, integrated between controller ticks.

State (a flat list of floats): q1..q3 [rad], qd1..qd3 [rad/s], pa1..pa3, pb1..pb3 [Pa], then
each effect's own states in the order the effects are given. The held current enters as an
input; ``derivative`` is a pure function of (t, x, i_cmd). Locked joints keep q and qd fixed
(the paper's "robot held stationary"); an optional table plane pushes back on the tip with a
stiff spring-damper and Coulomb friction; pistons meet stiff end stops at the stroke ends.

The model itself is the compiled core (:mod:`lab.sim.kernel`); a :class:`Plant` packs its
coefficients once and calls it. The rigid body's coefficients come from the URDF through
Pinocchio (:mod:`lab.model.rigid_body`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lab.errors import SimulationDiverged
from lab.model.arm import ArmModel
from lab.model.valve import plant_band_pa
from lab.params import N_JOINTS, RobotParams
from lab.sim import kernel
from lab.sim.effects.base import CompiledEffect, Effect, Signals, overrides

N_BASE_STATES = 4 * N_JOINTS
HOOKS = ("supply", "current", "flows", "torques")


@dataclass(frozen=True)
class TableContact:
    """A rigid table under the tip: normal spring-damper and smoothed Coulomb friction."""

    plane_z_m: float = 0.0
    stiffness_n_m: float = 1.0e6  #: k_e [N/m] (MODEL.md §6, E4)
    damping_n_s_m: float = 2000.0  #: c_e [N s/m]
    friction_coeff: float = 0.1  #: Teflon on the table, mu [-]
    slip_smoothing_m_s: float = 5e-3  #: tanh smoothing velocity of the Coulomb law [m/s]
    max_normal_force_n: float = 300.0  #: for the choice of the step only [N]

    def force_on_tip_n(self, tip_m, tip_vel_m_s) -> np.ndarray:
        """Force the table applies to the tip, base frame [N]; zero out of contact (the core's law)."""
        f = np.zeros(3)
        kernel.contact_force(
            self.plane_z_m, self.stiffness_n_m, self.damping_n_s_m, self.friction_coeff, self.slip_smoothing_m_s,
            np.asarray(tip_m, dtype=float), np.asarray(tip_vel_m_s, dtype=float), f,
        )  # fmt: skip
        return f


@dataclass(frozen=True)
class PlantOptions:
    """What the plant includes beyond the nominal model's pneumatics."""

    locked_joints: tuple[int, ...] = ()  #: joints (1..3) held still
    current_limit_ma: float | None = 10.0  #: driver saturation [mA]; None: only the D/A range limits
    table: TableContact | None = None
    effects: tuple[Effect, ...] = ()
    end_stop_n_m: float = 1.0e6  #: piston end-stop stiffness [N/m] (MODEL.md §8.4, 11)
    end_stop_n_s_m: float = 2.0e4  #: piston end-stop damping [N s/m]
    p_supply_pa: float | None = None  #: regulated supply; None: the parameters' nominal one


@dataclass
class Plant:
    """The simulated arm. ``derivative`` evaluates the whole model at one instant."""

    params: RobotParams
    arm: ArmModel
    options: PlantOptions = field(default_factory=PlantOptions)

    def __post_init__(self) -> None:
        o = self.options
        if any(j not in (1, 2, 3) for j in o.locked_joints):
            raise ValueError(f"locked_joints must be in 1..3, got {o.locked_joints!r}")
        self.p_supply_pa = o.p_supply_pa if o.p_supply_pa is not None else self.params.air.p_supply_pa
        self.free = [j for j in range(N_JOINTS) if j + 1 not in o.locked_joints]
        self.effects = tuple(e.bind(self.params) for e in sorted(o.effects, key=lambda e: e.order))
        #: the arm the controllers know; ``arm`` is the truth, heavier by any payload
        self.nominal_arm = self.arm
        extra = sum(e.tip_mass_kg for e in self.effects)
        if extra:
            self.arm = ArmModel(self.arm.urdf_path, self.arm.gravity_m_s2, tip_mass_extra_kg=extra)
        self.offsets = []
        n = N_BASE_STATES
        for e in self.effects:
            self.offsets.append((n, n + e.n_states))
            n += e.n_states
        self.n_states = n
        self.coefficients = kernel.plant_coefficients(
            self.params, self.p_supply_pa, o.current_limit_ma, o.end_stop_n_m, o.end_stop_n_s_m, tuple(self.free), o.table
        )
        self.rigid_body = self.arm.coefficients
        packs = [e.pack() if isinstance(e, CompiledEffect) else np.zeros(0) for e in self.effects]
        self.effect_kinds = np.array([kernel.kind_of(e) for e in self.effects], np.int64)
        self.effect_offsets = np.array([a for a, _ in self.offsets], np.int64)
        self.effect_params_at = np.cumsum([0] + [len(q) for q in packs])[:-1].astype(np.int64)
        self.effect_params = np.concatenate(packs) if packs else np.zeros(0)
        #: every effect with hooks listed in the core: the whole derivative and RK4 run there; else the stages from Python
        self.compiled = all(
            k != kernel.PYTHON or not any(overrides(e, h) for h in HOOKS) for k, e in zip(self.effect_kinds, self.effects)
        )
        self._S = np.zeros(kernel.S_SIZE)
        self._sig = Signals()
        self._band = plant_band_pa(self.params.air, self.p_supply_pa)
        self.names = (
            [f"q{j}" for j in (1, 2, 3)]
            + [f"qd{j}" for j in (1, 2, 3)]
            + [f"pa{j}" for j in (1, 2, 3)]
            + [f"pb{j}" for j in (1, 2, 3)]
            + [f"{e.name}[{k}]" for e in self.effects for k in range(e.n_states)]
        )

    # --- set-up -----------------------------------------------------------------------------

    def initial_state(self, q_rad, pa_pa, pb_pa, qd_rad_s=(0.0, 0.0, 0.0)) -> list[float]:
        """A full state vector: the given base states, then each effect's initial states."""
        qd = [0.0 if j not in self.free else float(v) for j, v in enumerate(qd_rad_s)]
        x = [float(v) for v in q_rad] + qd + [float(v) for v in pa_pa] + [float(v) for v in pb_pa]
        base = list(x)
        for e in self.effects:
            x += e.initial_states(self.params, base)
        return x

    def min_inertia_kgm2(self, q_rad) -> float:
        """Smallest diagonal inertia of the free joints at ``q_rad`` (for rate estimates)."""
        if not self.free:
            return math.inf
        m = self.arm.mass_matrix(q_rad)
        return float(min(m[j, j] for j in self.free))

    def max_rate_per_s(self, q_rad) -> float:
        """The fastest rate of the dynamics (MODEL.md §8.2), from which the step is chosen."""
        air, ps = self.params.air, self.p_supply_pa
        lo, hi = plant_band_pa(air, ps)
        rates = []
        for cyl, valve in zip(self.params.cylinders, self.params.valves):
            v0 = min(cyl.dead_volume_a_m3, cyl.dead_volume_b_m3)
            slopes = []
            for c in (valve.fill_a_w, valve.fill_b_w, valve.exhaust_a_w, valve.exhaust_b_w):
                slopes += [abs(c[1] + 2.0 * c[2] * p) for p in (lo, hi)]
            rates.append((air.k - 1.0) / v0 * max(slopes))  # h(s) <= 1
        m_min = self.min_inertia_kgm2(q_rad)
        if self.free:
            for j in self.free:
                cyl = self.params.cylinders[j]
                ra = cyl.pulley_radius_m * cyl.area_m2
                v0 = min(cyl.dead_volume_a_m3, cyl.dead_volume_b_m3)
                k_air = air.k * ra * ra * 2.0 * hi / v0  # both chambers at the top of the band, V -> V0
                k_stop = self.options.end_stop_n_m * cyl.pulley_radius_m**2
                rates.append(math.sqrt((k_air + k_stop) / m_min))
                rates.append(self.options.end_stop_n_s_m * cyl.pulley_radius_m**2 / m_min)
            t = self.options.table
            if t is not None:
                m_tip = self._tip_mass_kg(q_rad)
                rates += [
                    math.sqrt(t.stiffness_n_m / m_tip),
                    t.damping_n_s_m / m_tip,
                    t.friction_coeff * t.max_normal_force_n / t.slip_smoothing_m_s / m_tip,
                ]
        rates += [e.max_rate_per_s(self.params, m_min) for e in self.effects]
        return max(rates)

    def _tip_mass_kg(self, q_rad) -> float:
        jac = self.arm.tip_jacobian(q_rad)[:, self.free]
        m = self.arm.mass_matrix(q_rad)[np.ix_(self.free, self.free)]
        lam_inv = jac @ np.linalg.solve(m, jac.T)
        return float(1.0 / np.max(np.linalg.eigvalsh(lam_inv)))

    # --- the model --------------------------------------------------------------------------

    def derivative(self, t: float, x, i_cmd_ma) -> list[float]:
        """dx/dt at time ``t`` [s] with the held command ``i_cmd_ma`` [mA]."""
        x = np.asarray(x, dtype=float)
        i_cmd = np.asarray(i_cmd_ma, dtype=float)
        dx = np.zeros(self.n_states)
        if self.compiled:
            kernel.derivative(t, x, i_cmd, *self._arrays(), self._S, dx)
        else:
            self._staged_derivative(t, x, i_cmd, dx)
        return dx.tolist()

    def _arrays(self) -> tuple:
        return (self.coefficients, self.rigid_body, self.effect_kinds, self.effect_offsets, self.effect_params_at,
                self.effect_params)  # fmt: skip

    def _staged_derivative(self, t: float, x: np.ndarray, i_cmd: np.ndarray, dx: np.ndarray) -> None:
        """:func:`lab.sim.kernel.derivative`'s stages from Python, with the Python effects' hooks."""
        P, RB, S = self.coefficients, self.rigid_body, self._S
        kernel.begin(t, x, P, S, dx)
        self._hooks(kernel.SUPPLY, x, dx)
        kernel.driver_limit(P, i_cmd, S)
        self._hooks(kernel.CURRENT, x, dx)
        kernel.valve_flows(P, S)
        self._hooks(kernel.FLOWS, x, dx)
        kernel.pressure_rates(P, S, dx)
        kernel.joint_torques(P, S)
        self._hooks(kernel.TORQUES, x, dx)
        kernel.motion(P, RB, S, dx)

    def _hooks(self, hook: int, x: np.ndarray, dx: np.ndarray) -> None:
        name, S, sig = kernel.HOOK_NAMES[hook], self._S, self._sig
        for n, e in enumerate(self.effects):
            if not overrides(e, name):
                continue
            a, b = self.offsets[n]
            if isinstance(e, CompiledEffect):  # its own compiled hook, listed in the core or not
                type(e).compiled_hook(hook, x, a, self.effect_params, self.effect_params_at[n], self.coefficients, S, dx)
                continue
            sig.load(S)
            de = [0.0] * (b - a)
            getattr(e, name)(sig, x[a:b].tolist(), de)
            S[:] = sig.to_array()
            dx[a:b] = de

    def supply_pressure_pa(self, t: float, x) -> float:
        """The supply pressure at the valve inlets in state ``x`` [Pa] (effects may make it sag)."""
        if not any(overrides(e, "supply") for e in self.effects):
            return self.p_supply_pa
        x = np.asarray(x, dtype=float)
        kernel.begin(t, x, self.coefficients, self._S, np.zeros(self.n_states))
        self._hooks(kernel.SUPPLY, x, np.zeros(self.n_states))
        return float(self._S[kernel.S_PS])

    def tip_force_n(self, q, qd) -> np.ndarray:
        """Force the table applies to the tip [N], base frame (zeros with no table or no contact)."""
        f = np.zeros(3)
        kernel.table_force(self.coefficients, self.rigid_body, np.asarray(q, dtype=float), np.asarray(qd, dtype=float), f)
        return f

    # --- checks -------------------------------------------------------------------------------

    def check_state(self, t: float, x) -> int:
        """Raise :class:`SimulationDiverged` naming the time and state if ``x`` left the physical
        range; return the number of pressures more than 2 % outside [P_atm, P_s] (a warning)."""
        x = np.asarray(x, dtype=float)
        warn, problem, n = kernel.state_check(x, self.coefficients)
        if problem == 0:
            return warn
        air, ps = self.params.air, self.p_supply_pa
        if problem == 1:
            bad = f"{self.names[n]} = {x[n]}"
        elif problem == 2:
            bad = f"{self.names[n]} = {x[n]:.0f} Pa, far outside [{air.p_atm_pa:.0f}, {ps:.0f}] Pa"
        elif problem == 3:
            bad = f"qd{n + 1} = {x[3 + n]:.1f} rad/s is absurd"
        else:
            cyl = self.params.cylinders[n]
            bad = f"q{n + 1} = {x[n]:.3f} rad crushes a chamber (stroke {cyl.q_a_end_rad:.3f}..{cyl.q_b_end_rad:.3f} rad)"
        raise SimulationDiverged(f"simulation diverged at t = {t:.4f} s: {bad}; state: {self.describe(x)}")

    def describe(self, x: list[float]) -> str:
        """A one-line summary of the base state."""
        f = ", ".join
        return (
            f"q = [{f(f'{v:.4f}' for v in x[0:3])}] rad, qd = [{f(f'{v:.3g}' for v in x[3:6])}] rad/s, "
            f"pa = [{f(f'{v:.0f}' for v in x[6:9])}] Pa, pb = [{f(f'{v:.0f}' for v in x[9:12])}] Pa"
        )


def rk4_step(plant: Plant, t: float, x, i_cmd_ma, h: float, n_sub: int) -> list[float]:
    """Advance ``n_sub`` classical RK4 steps of ``h`` [s] with the current held (ZOH, §8.2)."""
    x = np.asarray(x, dtype=float)
    i_cmd = np.asarray(i_cmd_ma, dtype=float)
    if plant.compiled:
        return kernel.rk4(t, x, i_cmd, h, n_sub, *plant._arrays(), plant._S).tolist()

    def f(t, y):
        dx = np.zeros(plant.n_states)
        plant._staged_derivative(t, y, i_cmd, dx)
        return dx

    hh, h6 = 0.5 * h, h / 6.0
    for _ in range(n_sub):
        k1 = f(t, x)
        k2 = f(t + hh, x + hh * k1)
        k3 = f(t + hh, x + hh * k2)
        k4 = f(t + h, x + h * k3)
        x = x + h6 * (k1 + 2.0 * (k2 + k3) + k4)
        t += h
    return x.tolist()
