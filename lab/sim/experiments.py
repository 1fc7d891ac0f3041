"""The experiments ``python -m lab simulate`` runs, each a settings dataclass and a builder.

Every experiment returns the log columns and the LOG_FORMAT.md sidecar of its run. Settings
are plain frozen dataclasses so the command line can set any field by name (``--set``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from lab.control.open_loop import ConstantCurrent
from lab.control.torque import NonlinearTorque, ProportionalTorque
from lab.logs import FORMAT
from lab.model.arm import ArmModel
from lab.params import N_JOINTS, RobotParams, load_params
from lab.sim.effects import Friction, ValveDynamics
from lab.sim.plant import Plant, PlantOptions
from lab.sim.sensors import Sensors
from lab.sim.simulator import SimResult, Simulator

ALL_JOINTS = (1, 2, 3)


@dataclass(frozen=True)
class PlantSettings:
    """Plant and tick options common to every experiment."""

    rate_hz: float = 500.0  #: controller tick, 200..2000 Hz
    p_supply_pa: float = 790825.0  #: regulated supply, absolute [Pa]
    valve_dynamics: bool = False  #: 40 Hz second-order spool (MODEL.md §4.5)
    current_limit: bool = True  #: driver saturation at +-10 mA
    friction: bool = False  #: joint friction of MODEL.md §7.1's typical magnitudes
    sensor_noise: bool = True  #: pressure and force noise (encoders always quantise)
    substeps: int = 0  #: RK4 steps per tick; 0 chooses them from the dynamics' rates


@dataclass(frozen=True)
class ValveTestSettings:
    """E1: the chamber under test at its largest volume, the joint locked, a constant current."""

    joint: int = 1
    chamber: str = "a"  #: "a" or "b"
    current_ma: float = 6.0  #: magnitude; the sign follows from the chamber and fill/exhaust
    duration_s: float = 4.0


@dataclass(frozen=True)
class TorqueSineSettings:
    """E2: tau_d = A sin(2 pi f t) on one joint, the arm held still at mid-stroke."""

    joint: int = 1
    amplitude_nm: float = 10.0
    frequency_hz: float = 1.0
    k_tau_per_s: float = 40.0  #: nonlinear law's K (17)
    kp_ma_per_nm: float = 1.0  #: proportional law's K_P
    p_mean_fraction: float = 0.55  #: initial chamber pressures as a fraction of the supply
    duration_s: float = 3.0


EXPERIMENT_SETTINGS = {"valve_fill": ValveTestSettings, "valve_exhaust": ValveTestSettings, "torque_sine": TorqueSineSettings}
TORQUE_CONTROLLERS = {"nonlinear": NonlinearTorque, "proportional": ProportionalTorque}


def mid_stroke_q(params: RobotParams) -> list[float]:
    """Joint angles with every piston at mid-stroke [rad]."""
    return [c.q_a_end_rad + 0.5 * c.theta_max_rad for c in params.cylinders]


def make_plant(
    ps: PlantSettings, locked: tuple[int, ...], params: RobotParams | None = None, arm: ArmModel | None = None
) -> Plant:
    params = (params or load_params()).with_supply(ps.p_supply_pa)
    effects = []
    if ps.valve_dynamics:
        effects.append(ValveDynamics(params.spool.natural_hz, params.spool.damping, params.valves[0].i_max_ma))
    if ps.friction:
        effects.append(Friction())
    options = PlantOptions(
        locked_joints=locked,
        current_limit_ma=params.valves[0].i_max_ma if ps.current_limit else None,
        effects=tuple(effects),
        p_supply_pa=ps.p_supply_pa,
    )
    return Plant(params, arm or ArmModel(), options)


def make_simulator(plant: Plant, ps: PlantSettings, seed: int) -> Simulator:
    """The tick loop for ``plant`` with the sensor models of its parameters."""
    if ps.substeps < 0:
        raise ValueError(f"substeps must be >= 0 (0 = automatic), got {ps.substeps}")
    return Simulator(plant, Sensors(plant.params.sensors, seed, ps.sensor_noise), ps.rate_hz, ps.substeps or None)


def _sidecar(experiment: str, ps: PlantSettings, plant: Plant, controller: dict, description: str, **extra) -> dict:
    air = plant.params.air
    return {
        "format": FORMAT,
        "robot": "pneumatic_3r",
        "experiment": experiment,
        "sample_rate_hz": ps.rate_hz,
        "locked_joints": list(plant.options.locked_joints),
        "supply_pressure_pa": ps.p_supply_pa,
        "ambient": {"p_atm_pa": air.p_atm_pa, "T_K": air.t_supply_k},
        "contact": None,
        "controller": controller,
        "description": description,
        **extra,
    }


def run_valve_test(experiment: str, s: ValveTestSettings, ps: PlantSettings, seed: int = 0) -> tuple[SimResult, dict]:
    """E1 (valve_fill / valve_exhaust): returns the result and the sidecar."""
    if s.joint not in ALL_JOINTS or s.chamber not in ("a", "b"):
        raise ValueError(f"joint must be 1..3 and chamber 'a' or 'b', got joint={s.joint}, chamber={s.chamber!r}")
    if not 0.0 < s.current_ma <= 10.0:
        raise ValueError(f"current_ma must be in (0, 10] mA, got {s.current_ma}")
    fill = experiment == "valve_fill"
    sign = 1.0 if (s.chamber == "a") == fill else -1.0  # positive current fills A and exhausts B
    plant = make_plant(ps, ALL_JOINTS)
    params, air = plant.params, plant.params.air
    q = mid_stroke_q(params)
    cyl = params.cylinders[s.joint - 1]
    q[s.joint - 1] = cyl.q_b_end_rad if s.chamber == "a" else cyl.q_a_end_rad  # chamber under test largest
    p_mid = 0.5 * (air.p_atm_pa + ps.p_supply_pa)
    pa, pb = [p_mid] * N_JOINTS, [p_mid] * N_JOINTS
    start = air.p_atm_pa if fill else ps.p_supply_pa
    other = air.p_atm_pa  # the opposite chamber of the valve under test, at its smallest volume
    j = s.joint - 1
    pa[j], pb[j] = (start, other) if s.chamber == "a" else (other, start)
    x0 = plant.initial_state(q, pa, pb)
    command = ConstantCurrent(s.joint, sign * s.current_ma)
    sim = make_simulator(plant, ps, seed)
    held = command.currents_ma()
    result = sim.run(x0, s.duration_s, lambda m: (held, []))
    sent = float(result.columns[f"i{s.joint}"][0])
    meta = _sidecar(
        experiment,
        ps,
        plant,
        {"name": command.name, "gains": command.gains()},
        f"{'fill' if fill else 'exhaust'} of joint {s.joint} chamber {s.chamber} at {sent:+.4f} mA",
        valve_test={"joint": s.joint, "chamber": s.chamber, "current_ma": sent},
    )
    return result, meta


def run_torque_sine(
    s: TorqueSineSettings, ps: PlantSettings, controller: str = "nonlinear", seed: int = 0
) -> tuple[SimResult, dict]:
    """E2: a sine torque reference on one joint, every joint locked at mid-stroke."""
    if s.joint not in ALL_JOINTS:
        raise ValueError(f"joint must be 1..3, got {s.joint}")
    if controller not in TORQUE_CONTROLLERS:
        raise ValueError(f"controller must be one of {sorted(TORQUE_CONTROLLERS)}, got {controller!r}")
    plant = make_plant(ps, ALL_JOINTS)
    params = plant.params
    p0 = s.p_mean_fraction * ps.p_supply_pa
    x0 = plant.initial_state(mid_stroke_q(params), [p0] * N_JOINTS, [p0] * N_JOINTS)
    ctrl = NonlinearTorque(params, s.k_tau_per_s) if controller == "nonlinear" else ProportionalTorque(params, s.kp_ma_per_nm)
    w = 2.0 * math.pi * s.frequency_hz
    jt = s.joint - 1

    def policy(m):
        tau = [0.0] * N_JOINTS
        dtau = [0.0] * N_JOINTS
        tau[jt] = s.amplitude_nm * math.sin(w * m.t)
        dtau[jt] = s.amplitude_nm * w * math.cos(w * m.t)
        return ctrl.current_ma(m, tau, dtau), tau

    sim = make_simulator(plant, ps, seed)
    result = sim.run(x0, s.duration_s, policy, tuple(f"tau_ref{j + 1}" for j in range(N_JOINTS)))
    meta = _sidecar(
        "torque_sine",
        ps,
        plant,
        {"name": ctrl.name, "gains": ctrl.gains()},
        f"{s.amplitude_nm:g} N·m, {s.frequency_hz:g} Hz sine on joint {s.joint}, arm held stationary",
    )
    return result, meta


def settings_fields(cls) -> dict[str, type]:
    """Field name -> type of a settings dataclass (for the command line's --set)."""
    return {f.name: f.type for f in fields(cls)}
