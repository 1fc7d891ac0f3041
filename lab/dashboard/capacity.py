"""What the plant can deliver at a supply pressure: the largest sine torque on a joint and the
largest normal force on the table, so the page can say when a command asks for more.

A joint's torque is r A (P_a - P_b) (8), so at most r A (P_s - P_atm) with one chamber at the
supply and the other at atmosphere. Pressing the table with F_n at the tip takes
tau = G(q) - J_z(q)^T F_n (the table pushes back on the tip by F_n along +z); the largest F_n keeps every
joint within its capacity at every pose of the circle.
"""

from __future__ import annotations

import math

import numpy as np

from lab.control.references import TableCircle
from lab.model.arm import ArmModel
from lab.params import RobotParams


def torque_capacity_nm(params: RobotParams, p_supply_pa: float) -> np.ndarray:
    """Each joint's largest torque [N m]: r A (P_s - P_atm), (8)."""
    dp = p_supply_pa - params.air.p_atm_pa
    return np.array([c.pulley_radius_m * c.area_m2 * dp for c in params.cylinders])


def max_normal_force_n(arm: ArmModel, params: RobotParams, p_supply_pa: float, n_poses: int = 24) -> float:
    """The largest normal force [N] every joint can hold at every pose of E4's circle."""
    cap = torque_capacity_nm(params, p_supply_pa)
    circle = TableCircle()
    q = arm.tip_inverse_kinematics(circle.start_m(), [0.0, math.radians(20.0), math.radians(-100.0)])
    best = math.inf
    for phi in np.linspace(0.0, 2.0 * math.pi, n_poses, endpoint=False):
        x = [circle.center_m[0] + circle.radius_m * math.cos(phi), circle.center_m[1] + circle.radius_m * math.sin(phi), 0.0]
        q = arm.tip_inverse_kinematics(x, q)
        g, a = arm.gravity(q), -arm.tip_jacobian(q)[2, :3]  # tau_j = g_j + a_j F_n
        for gj, aj, cj in zip(g, a, cap, strict=True):
            if abs(aj) > 1e-9:
                best = min(best, ((cj if aj > 0 else -cj) - gj) / aj)
    return float(max(best, 0.0))
