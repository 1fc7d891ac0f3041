"""The plant: rigid arm, cylinders, valves and effects, integrated between controller ticks.

State (a flat list of floats): q1..q3 [rad], qd1..qd3 [rad/s], pa1..pa3, pb1..pb3 [Pa], then
each effect's own states in the order the effects are given. The held current enters as an
input; ``derivative`` is a pure function of (t, x, i_cmd). Locked joints keep q and qd fixed
(the paper's "robot held stationary"); an optional table plane pushes back on the tip with a
stiff spring-damper and Coulomb friction; pistons meet stiff end stops at the stroke ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lab.errors import SimulationDiverged
from lab.model.actuator import torque_nm
from lab.model.arm import ArmModel
from lab.model.chamber import pressure_rates_pa_s, volume_rate_a_m3_s, volumes_m3
from lab.model.valve import chamber_flows_w, plant_band_pa
from lab.params import N_JOINTS, RobotParams
from lab.sim.effects.base import Effect, Signals, overrides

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

    def force_on_tip_n(self, tip_m: np.ndarray, tip_vel_m_s: np.ndarray) -> np.ndarray:
        """Force the table applies to the tip, base frame [N]; zero out of contact."""
        depth = self.plane_z_m - tip_m[2]
        if depth <= 0.0:
            return np.zeros(3)
        fn = self.stiffness_n_m * depth - self.damping_n_s_m * tip_vel_m_s[2]
        if fn <= 0.0:
            return np.zeros(3)
        vx, vy = tip_vel_m_s[0], tip_vel_m_s[1]
        speed = math.hypot(vx, vy)
        if speed == 0.0:
            return np.array([0.0, 0.0, fn])
        ft = self.friction_coeff * fn * math.tanh(speed / self.slip_smoothing_m_s) / speed
        return np.array([-ft * vx, -ft * vy, fn])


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
        self._hooks = {
            h: [(getattr(e, h), a, b) for e, (a, b) in zip(self.effects, self.offsets) if overrides(e, h)] for h in HOOKS
        }
        self._sig = Signals()
        self._volume_q = [math.nan] * N_JOINTS
        self._volume_cache = [(0.0, 0.0)] * N_JOINTS
        self._band = plant_band_pa(self.params.air, self.p_supply_pa)
        # joint angles at which a chamber's volume reaches zero
        self._q_lo = [c.q_a_end_rad - c.dead_volume_a_m3 / (c.area_m2 * c.pulley_radius_m) for c in self.params.cylinders]
        self._q_hi = [c.q_b_end_rad + c.dead_volume_b_m3 / (c.area_m2 * c.pulley_radius_m) for c in self.params.cylinders]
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

    def derivative(self, t: float, x: list[float], i_cmd_ma: list[float]) -> list[float]:
        """dx/dt at time ``t`` [s] with the held command ``i_cmd_ma`` [mA]."""
        p = self.params
        k = p.air.k
        cyls, valves = p.cylinders, p.valves
        sig = self._sig
        hooks = self._hooks
        dx = [0.0] * self.n_states
        sig.t = t
        sig.q = q = x[0:3]
        sig.qd = qd = x[3:6]
        sig.pa = pa = x[6:9]
        sig.pb = pb = x[9:12]
        sig.ps = self.p_supply_pa
        if hooks["supply"]:
            _run_hooks(hooks["supply"], sig, x, dx)
        lim = self.options.current_limit_ma
        if lim is None or -lim <= min(i_cmd_ma) and max(i_cmd_ma) <= lim:
            sig.i_cmd = i_cmd_ma
        else:
            sig.i_cmd = [lim if i > lim else (-lim if i < -lim else i) for i in i_cmd_ma]
        if hooks["current"]:
            sig.i_valve = list(sig.i_cmd)
            _run_hooks(hooks["current"], sig, x, dx)
        else:
            sig.i_valve = sig.i_cmd
        ps = sig.ps
        lo, hi = self._band if ps == self.p_supply_pa else plant_band_pa(p.air, ps)
        ua, ub, va, vb, iv = sig.u_a, sig.u_b, sig.va, sig.vb, sig.i_valve
        vq, vcache = self._volume_q, self._volume_cache
        for j in range(N_JOINTS):
            if q[j] != vq[j]:  # locked joints compute their volumes once
                vq[j] = q[j]
                vcache[j] = volumes_m3(cyls[j], q[j])
            va[j], vb[j] = vcache[j]
            ua[j], ub[j] = chamber_flows_w(valves[j], iv[j], pa[j], pb[j], ps, lo, hi)
        if hooks["flows"]:
            _run_hooks(hooks["flows"], sig, x, dx)
        for j in range(N_JOINTS):
            dva = volume_rate_a_m3_s(cyls[j], qd[j]) if qd[j] else 0.0
            dx[6 + j], dx[9 + j] = pressure_rates_pa_s(k, va[j], vb[j], dva, ua[j], ub[j], pa[j], pb[j])
        if not (self.free or hooks["torques"]):
            return dx
        tau_ext = sig.tau_ext
        for j in range(N_JOINTS):
            sig.tau_air[j] = torque_nm(cyls[j], pa[j], pb[j])
            tau_ext[j] = self._end_stop_nm(j, q[j], qd[j]) if self.free else 0.0
        _run_hooks(hooks["torques"], sig, x, dx)
        if not self.free:
            return dx
        tau = [sig.tau_air[j] + tau_ext[j] for j in range(N_JOINTS)]
        if self.options.table is not None:
            f_tip = self.tip_force_n(q, qd)
            if f_tip[2] != 0.0:
                tau = list(np.asarray(tau) + self.arm.tip_jacobian(q).T @ f_tip)
        qdd = self.joint_acceleration(q, qd, tau)
        for j in self.free:
            dx[j] = qd[j]
            dx[3 + j] = qdd[j]
        return dx

    def supply_pressure_pa(self, t: float, x: list[float]) -> float:
        """The supply pressure at the valve inlets in state ``x`` [Pa] (effects may make it sag)."""
        if not self._hooks["supply"]:
            return self.p_supply_pa
        sig = self._sig
        sig.t, sig.ps = t, self.p_supply_pa
        _run_hooks(self._hooks["supply"], sig, x, [0.0] * self.n_states)
        return sig.ps

    def _end_stop_nm(self, j: int, q: float, qd: float) -> float:
        cyl = self.params.cylinders[j]
        if q < cyl.q_a_end_rad:
            pen = q - cyl.q_a_end_rad
        elif q > cyl.q_b_end_rad:
            pen = q - cyl.q_b_end_rad
        else:
            return 0.0
        r2 = cyl.pulley_radius_m**2
        return -r2 * (self.options.end_stop_n_m * pen + self.options.end_stop_n_s_m * qd)

    def tip_force_n(self, q, qd) -> np.ndarray:
        """Force the table applies to the tip [N], base frame (zeros with no table or no contact)."""
        t = self.options.table
        if t is None:
            return np.zeros(3)
        jac = self.arm.tip_jacobian(q)
        return t.force_on_tip_n(self.arm.tip_position(q), jac @ np.asarray(qd))

    def joint_acceleration(self, q, qd, tau) -> list[float]:
        """q'' of the free joints from (27); locked joints have q'' = 0."""
        if len(self.free) == N_JOINTS:
            return self.arm.forward_dynamics(q, qd, tau).tolist()
        f = self.free
        m = self.arm.mass_matrix(q)[np.ix_(f, f)]
        rhs = (np.asarray(tau) - self.arm.nonlinear_effects(q, qd))[f]
        qdd = [0.0] * N_JOINTS
        for j, a in zip(f, np.linalg.solve(m, rhs)):
            qdd[j] = float(a)
        return qdd

    # --- checks -------------------------------------------------------------------------------

    def check_state(self, t: float, x: list[float]) -> int:
        """Raise :class:`SimulationDiverged` naming the time and state if ``x`` left the physical
        range; return the number of pressures more than 2 % outside [P_atm, P_s] (a warning)."""
        air = self.params.air
        ps = self.p_supply_pa
        p = x[6:12]
        if (
            min(p) >= 0.98 * air.p_atm_pa
            and max(p) <= 1.02 * ps
            and max(map(abs, x[3:6])) <= 100.0
            and all(map(math.isfinite, x))
            and self._q_lo[0] < x[0] < self._q_hi[0]
            and self._q_lo[1] < x[1] < self._q_hi[1]
            and self._q_lo[2] < x[2] < self._q_hi[2]
        ):
            return 0
        warn = 0
        bad = None
        for n, v in enumerate(x):
            if not math.isfinite(v):
                bad = f"{self.names[n]} = {v}"
                break
        if bad is None:
            for n in range(6, 12):
                v = x[n]
                if v < 0.25 * air.p_atm_pa or v > 1.5 * ps:
                    bad = f"{self.names[n]} = {v:.0f} Pa, far outside [{air.p_atm_pa:.0f}, {ps:.0f}] Pa"
                    break
                if v < 0.98 * air.p_atm_pa or v > 1.02 * ps:
                    warn += 1
        if bad is None:
            for j in range(N_JOINTS):
                cyl = self.params.cylinders[j]
                if abs(x[3 + j]) > 100.0:
                    bad = f"qd{j + 1} = {x[3 + j]:.1f} rad/s is absurd"
                    break
                va, vb = volumes_m3(cyl, x[j])
                if va <= 0.0 or vb <= 0.0:
                    bad = f"q{j + 1} = {x[j]:.3f} rad crushes a chamber (stroke {cyl.q_a_end_rad:.3f}..{cyl.q_b_end_rad:.3f} rad)"
                    break
        if bad is not None:
            raise SimulationDiverged(f"simulation diverged at t = {t:.4f} s: {bad}; state: {self.describe(x)}")
        return warn

    def describe(self, x: list[float]) -> str:
        """A one-line summary of the base state."""
        f = ", ".join
        return (
            f"q = [{f(f'{v:.4f}' for v in x[0:3])}] rad, qd = [{f(f'{v:.3g}' for v in x[3:6])}] rad/s, "
            f"pa = [{f(f'{v:.0f}' for v in x[6:9])}] Pa, pb = [{f(f'{v:.0f}' for v in x[9:12])}] Pa"
        )


def _run_hooks(hooks: list, sig: Signals, x: list[float], dx: list[float]) -> None:
    for h, a, b in hooks:
        de = [0.0] * (b - a)
        h(sig, x[a:b], de)
        dx[a:b] = de


def rk4_step(plant: Plant, t: float, x: list[float], i_cmd_ma: list[float], h: float, n_sub: int) -> list[float]:
    """Advance ``n_sub`` classical RK4 steps of ``h`` [s] with the current held (ZOH, §8.2)."""
    f = plant.derivative
    hh, h6 = 0.5 * h, h / 6.0
    for _ in range(n_sub):
        k1 = f(t, x, i_cmd_ma)
        k2 = f(t + hh, [a + hh * b for a, b in zip(x, k1)], i_cmd_ma)
        k3 = f(t + hh, [a + hh * b for a, b in zip(x, k2)], i_cmd_ma)
        k4 = f(t + h, [a + h * b for a, b in zip(x, k3)], i_cmd_ma)
        x = [a + h6 * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
        t += h
    return x
