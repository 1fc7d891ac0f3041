"""The experiments that move the arm: E3's five-pose trajectory and E4's circle pressed on the
table (MODEL.md §6), each a settings dataclass and a runner returning the result and sidecar."""

from __future__ import annotations

import math
from dataclasses import dataclass

from lab.control.hierarchy import TorqueHierarchy
from lab.control.hybrid import HybridForce, HybridGains
from lab.control.references import FivePoseTrajectory, TableCircle, clip_to_limits
from lab.control.tracking import ComputedTorque, ComputedTorqueGains, SlotineLi, SlotineLiGains
from lab.sim.experiments import (
    PlantSettings,
    _finite_positive,
    _require,
    balanced_pressures,
    check_torque_loop,
    make_plant,
    make_simulator,
    make_torque_loop,
    sidecar,
)
from lab.sim.plant import TableContact
from lab.sim.simulator import SimResult

OUTER_LOOPS = ("computed_torque", "slotine_li")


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

    def __post_init__(self) -> None:
        _require(self.outer in OUTER_LOOPS, "outer", self.outer, f"must be one of {', '.join(OUTER_LOOPS)}")
        check_torque_loop(self)
        for name in ("omega_rad_s", "lambda_per_s", "kd_scale"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v >= 0, name, v, "must be a finite number >= 0")
        _finite_positive("duration_s", self.duration_s)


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

    def __post_init__(self) -> None:
        _require(math.isfinite(self.force_n) and 0 <= self.force_n <= 400.0, "force_n", self.force_n, "must be in 0..400 N")
        check_torque_loop(self)
        for name in ("laps", "kp_per_s2", "kv_per_s", "table_friction"):
            v = getattr(self, name)
            _require(math.isfinite(v) and v >= 0, name, v, "must be a finite number >= 0")
        _finite_positive("duration_s", self.duration_s)


def e4_table(circle: TableCircle, max_force_n: float, friction_coeff: float = 0.1) -> TableContact:
    """E4's table under ``circle``: Teflon on the table; the step is chosen for ``max_force_n`` [N]."""
    return TableContact(plane_z_m=circle.plane_z_m, friction_coeff=friction_coeff, max_normal_force_n=1.3 * max_force_n + 20.0)


def run_trajectory(s: TrajectorySettings, ps: PlantSettings, seed: int = 0) -> tuple[SimResult, dict]:
    """E3 through the hierarchy: outer law (28) or (33), torque loop (17)."""
    plant = make_plant(ps, ())
    arm, params = plant.nominal_arm, plant.params  # the controllers know the nominal arm
    traj = FivePoseTrajectory()
    q0 = traj.start_rad()
    x0 = plant.initial_state(q0, *balanced_pressures(plant, q0, plant.arm.gravity(q0)))
    if s.outer == "computed_torque":
        outer = ComputedTorque(arm, ComputedTorqueGains(s.omega_rad_s))
    else:
        outer = SlotineLi(arm, SlotineLiGains(s.lambda_per_s, tuple(s.kd_scale * k for k in (8.0, 15.0, 4.0))))
    torque_loop = make_torque_loop(params, s)
    level1 = TorqueHierarchy(torque_loop, arm.effort_nm)
    lo, hi = arm.q_lower_rad, arm.q_upper_rad

    def policy(m):
        q_d, qd_d, qdd_d = clip_to_limits(*traj.sample(m.t), lo, hi)  # references never leave the joint limits
        qd = level1.joint_velocity(m)
        currents, tau = level1.currents(m, qd, outer.torque_ref(m.q, qd, q_d, qd_d, qdd_d))
        return currents, [*q_d.tolist(), *tau]

    names = ("q_ref1", "q_ref2", "q_ref3", "tau_ref1", "tau_ref2", "tau_ref3")
    result = make_simulator(plant, ps, seed).run(x0, s.duration_s, policy, names)
    meta = sidecar(
        "trajectory",
        ps,
        plant,
        {"name": f"{outer.name}+{torque_loop.name}", "gains": {**outer.gain_dict(), **torque_loop.gains()}},
        "E3 five-pose trajectory (a)-(e)-(a), 2 s quintic moves, 0.5 s dwells",
    )
    return result, meta


def run_hybrid_force(s: HybridSettings, ps: PlantSettings, seed: int = 0) -> tuple[SimResult, dict]:
    """E4: hybrid control (36)-(37) with the F/T sensor only monitored."""
    circle = TableCircle(force_n=s.force_n, laps=s.laps)
    table = e4_table(circle, s.force_n, s.table_friction)
    plant = make_plant(ps, (), table=table)
    arm, params = plant.nominal_arm, plant.params
    q0 = arm.tip_inverse_kinematics(circle.start_m(), [0.0, math.radians(20.0), math.radians(-100.0)])  # elbow up
    x0 = plant.initial_state(q0, *balanced_pressures(plant, q0, plant.arm.gravity(q0)))
    outer = HybridForce(arm, HybridGains(s.kp_per_s2, s.kv_per_s))
    torque_loop = make_torque_loop(params, s)
    level1 = TorqueHierarchy(torque_loop, arm.effort_nm)

    def policy(m):
        x_d, xd_d, xdd_d = circle.sample(m.t)
        fn = circle.normal_force_n(m.t)
        qd = level1.joint_velocity(m)
        currents, tau = level1.currents(m, qd, outer.torque_ref(m.q, qd, x_d, xd_d, xdd_d, fn))
        return currents, [*x_d, -fn, *tau]

    names = ("x_ref", "y_ref", "z_ref", "fz_ref", "tau_ref1", "tau_ref2", "tau_ref3")
    result = make_simulator(plant, ps, seed).run(x0, min(s.duration_s, circle.duration_s), policy, names)
    meta = sidecar(
        "hybrid_force",
        ps,
        plant,
        {"name": f"{outer.name}+{torque_loop.name}", "gains": {**outer.gain_dict(), **torque_loop.gains()}},
        f"E4 circle on the table pressing {s.force_n:g} N; fz and fz_ref are the force on the table along base z "
        "(pressing down is negative)",
    )
    return result, meta
