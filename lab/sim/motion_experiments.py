"""The experiments that move the arm: E3's five-pose trajectory and E4's circle pressed on the
table (MODEL.md §6), each a settings dataclass and a runner returning the result and sidecar."""

from __future__ import annotations

import math
from dataclasses import dataclass

from lab.control.hybrid import HybridForce, HybridGains
from lab.control.law import ControlLaw
from lab.control.references import FivePoseTrajectory, TableCircle
from lab.control.tracking import OUTER_LOOPS as TRACKING_LAWS
from lab.control.tracking import SLOTINE_LI_KD_NM_S
from lab.model.arm import ArmModel
from lab.params import RobotParams
from lab.sim.experiments import (
    PlantSettings,
    Setup,
    _finite_positive,
    _require,
    balanced_pressures,
    check_torque_loop,
    make_plant,
    make_torque_loop,
)
from lab.sim.plant import TableContact
from lab.sim.simulator import SimResult

OUTER_LOOPS = tuple(TRACKING_LAWS)


@dataclass(frozen=True)
class TrajectorySettings:
    """E3: poses (a)-(e) and back, 2 s quintic moves with 0.5 s dwells (12.5 s)."""

    outer: str = "slotine_li"  #: computed_torque or slotine_li
    controller: str = "nonlinear"  #: torque loop: nonlinear (17) or proportional
    k_tau_per_s: float = 40.0  #: torque loop K of (17)
    kp_ma_per_nm: float = 1.0  #: proportional torque loop K_P
    omega_rad_s: float = 15.0  #: computed torque: K_p = omega^2, K_v = 2 omega
    lambda_per_s: float = 8.0  #: Slotine-Li Lambda
    kd_scale: float = 1.0  #: Slotine-Li K_D = kd_scale * (8, 15, 4) N m s/rad
    duration_s: float = 12.5
    repeat: bool = False  #: the tour starts again after (a) (the dashboard runs it on and on)
    hold: bool = False  #: the reference stays at pose (a): the arm held by the same hierarchy

    def __post_init__(self) -> None:
        _require(self.outer in OUTER_LOOPS, "outer", self.outer, f"must be one of {', '.join(OUTER_LOOPS)}")
        check_torque_loop(self)
        for name in ("omega_rad_s", "lambda_per_s", "kd_scale"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v >= 0, name, v, "must be a finite number >= 0")
        _finite_positive("duration_s", self.duration_s)

    def reference(self) -> FivePoseTrajectory:
        return FivePoseTrajectory(repeat=self.repeat, hold=self.hold)

    def outer_gains(self) -> dict:
        """The gains of the outer law ``outer`` names (fields of its ``Gains``)."""
        if self.outer == "computed_torque":
            return {"omega_rad_s": self.omega_rad_s}
        return {"lambda_per_s": self.lambda_per_s, "kd_nm_s": tuple(self.kd_scale * k for k in SLOTINE_LI_KD_NM_S)}


@dataclass(frozen=True)
class HybridSettings:
    """E4: the tip circles on the table (centre (0.42, 0) m, radius 0.1 m, 4 s a lap) pressing F_n."""

    force_n: float = 50.0  #: normal force on the table [N]
    laps: float = 3.0
    controller: str = "nonlinear"  #: torque loop: nonlinear (17) or proportional
    k_tau_per_s: float = 60.0
    kp_ma_per_nm: float = 1.0  #: proportional torque loop K_P
    kp_per_s2: float = 900.0
    kv_per_s: float = 60.0
    table_friction: float = 0.1  #: Teflon on the table
    duration_s: float = 13.5  #: 1 s force ramp, 1 s speed ramp, 3 laps
    table_slip_m_s: float = 5e-3  #: tanh smoothing velocity of the table's Coulomb friction [m/s]
    step_force_n: float = 0.0  #: the normal force the RK4 step is chosen for (0: force_n; the dashboard: its slider's top)

    def __post_init__(self) -> None:
        _require(math.isfinite(self.force_n) and 0 <= self.force_n <= 400.0, "force_n", self.force_n, "must be in 0..400 N")
        check_torque_loop(self)
        _require(
            math.isfinite(self.table_slip_m_s) and self.table_slip_m_s > 0, "table_slip_m_s", self.table_slip_m_s, "must be > 0"
        )
        for name in ("laps", "kp_per_s2", "kv_per_s", "table_friction", "step_force_n"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v >= 0, name, v, "must be a finite number >= 0")
        _finite_positive("duration_s", self.duration_s)

    def reference(self) -> TableCircle:
        return TableCircle(force_n=self.force_n, laps=self.laps)

    def outer_gains(self) -> dict:
        """The gains of (37) (fields of HybridGains)."""
        return {"kp_per_s2": self.kp_per_s2, "kv_per_s": self.kv_per_s}


def e4_table(circle: TableCircle, max_force_n: float, friction_coeff: float = 0.1, slip_m_s: float = 5e-3) -> TableContact:
    """E4's table under ``circle``: Teflon on the table; the step is chosen for ``max_force_n`` [N]."""
    return TableContact(
        plane_z_m=circle.plane_z_m, friction_coeff=friction_coeff, max_normal_force_n=1.3 * max_force_n + 20.0,
        slip_smoothing_m_s=slip_m_s,
    )  # fmt: skip


def trajectory_law(s: TrajectorySettings, params: RobotParams, arm: ArmModel) -> ControlLaw:
    """E3's law on the arm the controllers know: the tour, the outer law of ``s``, its torque loop."""
    law = TRACKING_LAWS[s.outer]
    return ControlLaw(make_torque_loop(params, s), s.reference(), law(arm, law.Gains(**s.outer_gains())))


def hybrid_law(s: HybridSettings, params: RobotParams, arm: ArmModel) -> ControlLaw:
    """E4's law on the arm the controllers know: the circle, (36)-(37), the torque loop of ``s``."""
    return ControlLaw(make_torque_loop(params, s), s.reference(), HybridForce(arm, HybridGains(**s.outer_gains())))


def trajectory_setup(
    s: TrajectorySettings, ps: PlantSettings, params: RobotParams | None = None, arm: ArmModel | None = None
) -> Setup:
    """E3 through the hierarchy: outer law (28) or (33), torque loop (17); the controllers know the nominal arm."""
    plant = make_plant(ps, (), params, arm)
    law = trajectory_law(s, plant.params, plant.nominal_arm)
    q0 = law.reference.start_rad()
    x0 = plant.initial_state(q0, *balanced_pressures(plant, q0, plant.arm.gravity(q0)))
    text = "E3 hold at pose (a)" if s.hold else "E3 five-pose trajectory (a)-(e)-(a), 2 s quintic moves, 0.5 s dwells"
    return Setup("free" if s.hold else "trajectory", plant, x0, law, s.duration_s, text)


def run_trajectory(s: TrajectorySettings, ps: PlantSettings, seed: int = 0) -> tuple[SimResult, dict]:
    """E3 through the hierarchy: outer law (28) or (33), torque loop (17)."""
    return trajectory_setup(s, ps).run(ps, seed)


def hybrid_setup(s: HybridSettings, ps: PlantSettings, params: RobotParams | None = None, arm: ArmModel | None = None) -> Setup:
    """E4: hybrid control (36)-(37) with the F/T sensor only monitored."""
    circle = s.reference()
    table = e4_table(circle, s.step_force_n or s.force_n, s.table_friction, s.table_slip_m_s)
    plant = make_plant(ps, (), params, arm, table=table)
    law = hybrid_law(s, plant.params, plant.nominal_arm)
    q0 = plant.nominal_arm.tip_inverse_kinematics(circle.start_m(), [0.0, math.radians(20.0), math.radians(-100.0)])  # elbow up
    x0 = plant.initial_state(q0, *balanced_pressures(plant, q0, plant.arm.gravity(q0)))
    text = (
        f"E4 circle on the table pressing {s.force_n:g} N; fz and fz_ref are the force on the table along base z "
        "(pressing down is negative)"
    )
    return Setup("hybrid_force", plant, x0, law, min(s.duration_s, circle.duration_s), text)


def run_hybrid_force(s: HybridSettings, ps: PlantSettings, seed: int = 0) -> tuple[SimResult, dict]:
    """E4: hybrid control (36)-(37) with the F/T sensor only monitored."""
    return hybrid_setup(s, ps).run(ps, seed)
