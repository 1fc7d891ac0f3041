"""The experiments ``python -m lab simulate`` runs, each a settings dataclass and a builder.

Every experiment returns the log columns and the LOG_FORMAT.md sidecar of its run. Settings
are plain frozen dataclasses so the command line can set any field by name (``--set``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lab.control.law import ControlLaw
from lab.control.open_loop import ConstantCurrent
from lab.control.references import TorqueSine
from lab.control.torque import TORQUE_LOOPS, NonlinearTorque, ProportionalTorque
from lab.logs import FORMAT
from lab.model.arm import ArmModel
from lab.params import N_JOINTS, RobotParams, load_params
from lab.sim.effects import Friction, ValveDynamics, parse_effect
from lab.sim.plant import Plant, PlantOptions, TableContact
from lab.sim.sensors import Sensors
from lab.sim.simulator import MAX_SUBSTEPS, SimResult, Simulation, Simulator, start
from lab.valve_file import read_valve_file

ALL_JOINTS = (1, 2, 3)
#: Smallest current the 12-bit D/A can send but zero: half a code rounds up [mA].
MIN_VALVE_TEST_MA = 10.0 / 4095


def _require(ok: bool, field: str, value, why: str) -> None:
    if not ok:
        raise ValueError(f"{field} = {value!r}: {why}")


def _finite_positive(field: str, value: float) -> None:
    _require(math.isfinite(value) and value > 0, field, value, "must be a finite positive number")


TORQUE_CONTROLLERS = tuple(TORQUE_LOOPS)


def check_torque_loop(s) -> None:
    """Validate the torque-loop fields (controller, k_tau_per_s, kp_ma_per_nm) of a settings object."""
    _require(s.controller in TORQUE_CONTROLLERS, "controller", s.controller, f"must be one of {', '.join(TORQUE_CONTROLLERS)}")
    for name in ("k_tau_per_s", "kp_ma_per_nm"):
        v = getattr(s, name)
        _require(math.isfinite(v) and v >= 0, name, v, "must be a finite number >= 0")


def torque_loop_gains(s) -> dict:
    """The gains of the torque loop a settings object names (fields of its ``Gains``)."""
    return {"k_tau_per_s": s.k_tau_per_s} if s.controller == "nonlinear" else {"kp_ma_per_nm": s.kp_ma_per_nm}


def make_torque_loop(params: RobotParams, s) -> NonlinearTorque | ProportionalTorque:
    """The torque loop a settings object names: the law (17) with K, or i = K_P (tau_d - tau)."""
    loop = TORQUE_LOOPS[s.controller]
    return loop(params, loop.Gains(**torque_loop_gains(s)))


def retune(law: ControlLaw, s) -> None:
    """The live settings ``s`` (of the experiment ``law`` was made for) into the running law, its
    state kept: each controller by ``with_gains`` (:mod:`lab.control.gains`), the reference
    made again from ``s`` (a sine's amplitude, a force). The dashboard's sliders land here."""
    parts = {"reference": s.reference(), "torque_loop": law.torque_loop.with_gains(**torque_loop_gains(s))}
    if law.outer is not None:
        parts["outer"] = law.outer.with_gains(**s.outer_gains())
    law.update(**parts)


@dataclass(frozen=True)
class PlantSettings:
    """Plant and tick options common to every experiment."""

    rate_hz: float = 500.0  #: controller tick, 200..2000 Hz
    p_supply_pa: float = 790825.0  #: regulated supply, absolute [Pa]
    valve_dynamics: bool = False  #: 40 Hz second-order spool (MODEL.md §4.5)
    current_limit_ma: float = 10.0  #: driver saturation +-i [mA], at most the valve's rated 10 mA
    friction: bool = False  #: joint friction of MODEL.md §7.1's typical magnitudes
    sensor_noise: bool = True  #: pressure and force noise (encoders always quantise)
    substeps: int = 0  #: RK4 steps per tick; 0 chooses them from the dynamics' rates
    valve_file: str = ""  #: a valve.json (identify-valve) replacing the datasheet's surfaces, plant and controllers
    effects: tuple[str, ...] = ()  #: unmodelled effects in the plant, e.g. "friction:joints=2,coulomb_nm=1.5"

    def __post_init__(self) -> None:
        _require(200.0 <= self.rate_hz <= 2000.0, "rate_hz", self.rate_hz, "must be in 200..2000 Hz")
        _require(2.0e5 <= self.p_supply_pa <= 1.2e6, "p_supply_pa", self.p_supply_pa, "must be an absolute 2e5..1.2e6 Pa")
        _require(0.0 < self.current_limit_ma <= 10.0, "current_limit_ma", self.current_limit_ma, "must be in (0, 10] mA")
        _require(0 <= self.substeps <= MAX_SUBSTEPS, "substeps", self.substeps, f"must be in 0..{MAX_SUBSTEPS} (0 = automatic)")


@dataclass(frozen=True)
class ValveTestSettings:
    """E1: the chamber under test at its largest volume, the joint locked, a constant current."""

    joint: int = 1
    chamber: str = "a"  #: "a" or "b"
    current_ma: float = 6.0  #: magnitude; the sign follows from the chamber and fill/exhaust
    duration_s: float = 4.0

    def __post_init__(self) -> None:
        _require(self.joint in ALL_JOINTS, "joint", self.joint, "must be 1, 2 or 3")
        _require(self.chamber in ("a", "b"), "chamber", self.chamber, "must be 'a' or 'b'")
        _require(
            MIN_VALVE_TEST_MA <= self.current_ma <= 10.0,
            "current_ma",
            self.current_ma,
            f"must be a magnitude in {MIN_VALVE_TEST_MA:.5f}..10 mA (a non-zero D/A code)",
        )
        _finite_positive("duration_s", self.duration_s)


@dataclass(frozen=True)
class TorqueSineSettings:
    """E2: tau_d = offset + A sin(2 pi f t) on one joint, the arm held still (mid-stroke by default)."""

    joint: int = 1
    amplitude_nm: float = 10.0
    frequency_hz: float = 1.0
    offset_nm: float = 0.0  #: constant part of tau_d; with amplitude 0, a torque step at t = 0
    stroke_fraction: float = 0.5  #: piston position of the driven joint, 0 = A end .. 1 = B end
    controller: str = "nonlinear"  #: torque loop: nonlinear (17) or proportional
    k_tau_per_s: float = 40.0  #: nonlinear law's K (17)
    kp_ma_per_nm: float = 1.0  #: proportional law's K_P
    p_mean_fraction: float = 0.55  #: initial chamber pressures as a fraction of the supply
    duration_s: float = 3.0

    def __post_init__(self) -> None:
        _require(self.joint in ALL_JOINTS, "joint", self.joint, "must be 1, 2 or 3")
        check_torque_loop(self)
        _require(
            math.isfinite(self.amplitude_nm) and 0 <= self.amplitude_nm <= 110.0,
            "amplitude_nm",
            self.amplitude_nm,
            "must be in 0..110 N m (the joints' torque capacity is at most 101 N m)",
        )
        _require(
            math.isfinite(self.frequency_hz) and 0 <= self.frequency_hz <= 100.0,
            "frequency_hz",
            self.frequency_hz,
            "must be in 0..100 Hz",
        )
        _require(
            math.isfinite(self.offset_nm) and abs(self.offset_nm) <= 110.0,
            "offset_nm",
            self.offset_nm,
            "must be in -110..110 N m",
        )
        _require(0.0 <= self.stroke_fraction <= 1.0, "stroke_fraction", self.stroke_fraction, "must be in 0..1")
        _require(0.2 <= self.p_mean_fraction <= 0.95, "p_mean_fraction", self.p_mean_fraction, "must be in 0.2..0.95")
        _finite_positive("duration_s", self.duration_s)

    def reference(self) -> TorqueSine:
        return TorqueSine(self.joint, self.amplitude_nm, self.frequency_hz, self.offset_nm)


#: The two plants of the paper's story: the controller's own model, and the bench the paper
#: blames for its errors (40 Hz spool, the +-10 mA driver, seal friction of MODEL.md §7.1).
PLANTS = {"ideal": PlantSettings(), "bench": PlantSettings(valve_dynamics=True, friction=True)}


def balanced_pressures(plant: Plant, q_rad, tau_nm, p_mean_fraction: float = 0.55) -> tuple[list[float], list[float]]:
    """Chamber pressures giving torques ``tau_nm`` about a mean of ``p_mean_fraction`` P_s (MODEL.md §5.7)."""
    p0 = p_mean_fraction * plant.p_supply_pa
    ra = [c.pulley_radius_m * c.area_m2 for c in plant.params.cylinders]
    pa = [p0 + float(tau_nm[j]) / (2.0 * ra[j]) for j in range(N_JOINTS)]
    pb = [p0 - float(tau_nm[j]) / (2.0 * ra[j]) for j in range(N_JOINTS)]
    return pa, pb


def mid_stroke_q(params: RobotParams) -> list[float]:
    """Joint angles with every piston at mid-stroke [rad]."""
    return [c.q_a_end_rad + 0.5 * c.theta_max_rad for c in params.cylinders]


def make_plant(
    ps: PlantSettings,
    locked: tuple[int, ...],
    params: RobotParams | None = None,
    arm: ArmModel | None = None,
    table: TableContact | None = None,
    extra_effects: tuple = (),
) -> Plant:
    """The plant of ``ps``; ``extra_effects`` come first (a valve-law effect overwrites the flows)."""
    params = (params or load_params()).with_supply(ps.p_supply_pa)
    if ps.valve_file:
        params = read_valve_file(ps.valve_file, params)
    effects = list(extra_effects) + [parse_effect(spec, params) for spec in ps.effects]
    if ps.valve_dynamics:
        effects.append(ValveDynamics(params.spool.natural_hz, params.spool.damping, params.valves[0].i_max_ma))
    if ps.friction:
        effects.append(Friction.from_piston(params))
    options = PlantOptions(
        locked_joints=locked,
        current_limit_ma=ps.current_limit_ma,
        effects=tuple(effects),
        p_supply_pa=ps.p_supply_pa,
        table=table,
    )
    return Plant(params, arm or ArmModel(), options)


def make_simulator(plant: Plant, ps: PlantSettings, seed: int) -> Simulator:
    """The tick loop for ``plant`` with the sensor models of its parameters."""
    if ps.substeps < 0:
        raise ValueError(f"substeps must be >= 0 (0 = automatic), got {ps.substeps}")
    return Simulator(plant, Sensors(plant.params.sensors, seed, ps.sensor_noise), ps.rate_hz, ps.substeps or None)


def sidecar(experiment: str, ps: PlantSettings, plant: Plant, controller: dict, description: str, **extra) -> dict:
    air = plant.params.air
    return {
        "format": FORMAT,
        "robot": "pneumatic_3r",
        "experiment": experiment,
        "sample_rate_hz": ps.rate_hz,
        "locked_joints": list(plant.options.locked_joints),
        "supply_pressure_pa": ps.p_supply_pa,
        "ambient": {"p_atm_pa": air.p_atm_pa, "T_K": air.t_supply_k},
        "contact": None
        if plant.options.table is None
        else {"plane_z_m": plant.options.table.plane_z_m, "normal": [0.0, 0.0, 1.0]},
        "controller": controller,
        "description": description,
        **extra,
    }


@dataclass
class Setup:
    """One experiment ready to run, the one definition ``simulate``, ``reproduce``, the dashboard
    and the lessons share: the plant, its start state, the control law, how long, the sidecar's words."""

    experiment: str
    plant: Plant
    x0: list[float]
    law: ControlLaw
    duration_s: float
    description: str
    extra: dict = field(default_factory=dict)

    def sidecar(self, ps: PlantSettings) -> dict:
        """The LOG_FORMAT.md sidecar of a run of this setup (the law's gains as they are now)."""
        return sidecar(self.experiment, ps, self.plant, self.law.describe(), self.description, **self.extra)

    def start(self, ps: PlantSettings, seed: int) -> Simulation:
        """A live run of this setup (the dashboard steps it), the same as :meth:`run`'s."""
        sensors = Sensors(self.plant.params.sensors, seed, ps.sensor_noise)
        return start(self.plant, sensors, ps.rate_hz, self.x0, self.law, ps.substeps or None)

    def run(self, ps: PlantSettings, seed: int) -> tuple[SimResult, dict]:
        """The whole run (compiled unless the plant has a Python effect) and its sidecar."""
        result = make_simulator(self.plant, ps, seed).run(self.x0, self.duration_s, self.law)
        return result, self.sidecar(ps)


def valve_test_setup(experiment: str, s: ValveTestSettings, ps: PlantSettings, effects: tuple = ()) -> Setup:
    """E1 (valve_fill / valve_exhaust): the chamber under test at its largest volume, a constant current."""
    fill = experiment == "valve_fill"
    sign = 1.0 if (s.chamber == "a") == fill else -1.0  # positive current fills A and exhausts B
    plant = make_plant(ps, ALL_JOINTS, extra_effects=effects)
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
    law = ControlLaw(ConstantCurrent(s.joint, sign * s.current_ma))
    text = f"{'fill' if fill else 'exhaust'} of joint {s.joint} chamber {s.chamber}"
    return Setup(experiment, plant, x0, law, s.duration_s, text)


def run_valve_test(
    experiment: str, s: ValveTestSettings, ps: PlantSettings, seed: int = 0, effects: tuple = ()
) -> tuple[SimResult, dict]:
    """E1 (valve_fill / valve_exhaust): returns the result and the sidecar."""
    setup = valve_test_setup(experiment, s, ps, effects)
    result, _ = setup.run(ps, seed)
    sent = float(result.columns[f"i{s.joint}"][0])
    setup.description += f" at {sent:+.4f} mA"
    setup.extra = {"valve_test": {"joint": s.joint, "chamber": s.chamber, "current_ma": sent}}
    return result, setup.sidecar(ps)


def torque_sine_law(s: TorqueSineSettings, params: RobotParams) -> ControlLaw:
    """E2's law: the torque loop of ``s`` following its sine."""
    return ControlLaw(make_torque_loop(params, s), s.reference())


def torque_sine_setup(s: TorqueSineSettings, ps: PlantSettings, params: RobotParams | None = None, arm=None) -> Setup:
    """E2: a sine torque reference on one joint, every joint locked (the driven one at ``stroke_fraction``)."""
    plant = make_plant(ps, ALL_JOINTS, params, arm)
    p0 = s.p_mean_fraction * ps.p_supply_pa
    q = mid_stroke_q(plant.params)
    cyl = plant.params.cylinders[s.joint - 1]
    q[s.joint - 1] = cyl.q_a_end_rad + s.stroke_fraction * cyl.theta_max_rad
    x0 = plant.initial_state(q, [p0] * N_JOINTS, [p0] * N_JOINTS)
    law = torque_sine_law(s, plant.params)
    text = (
        f"{s.amplitude_nm:g} N·m, {s.frequency_hz:g} Hz sine (offset {s.offset_nm:g} N·m) on joint {s.joint} "
        f"at {100 * s.stroke_fraction:.0f} % stroke, arm held stationary"
    )
    return Setup("torque_sine", plant, x0, law, s.duration_s, text)


def run_torque_sine(s: TorqueSineSettings, ps: PlantSettings, seed: int = 0) -> tuple[SimResult, dict]:
    """E2: a sine torque reference on one joint, every joint locked (the driven one at ``stroke_fraction``)."""
    return torque_sine_setup(s, ps).run(ps, seed)
