"""Hybrid position/force control (36)-(37) after Lewis et al., and the tip force estimated
from the chamber pressures through the Jacobian (MODEL.md §5.6): no force sensor in the loop."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.model.arm import ArmModel


@dataclass(frozen=True)
class HybridGains:
    """In-plane PD of (37) [1/s^2, 1/s]; MODEL.md §5.6's 900 / 60 (100 / 20 loses 3-10 cm to table friction)."""

    kp_per_s2: float = 900.0
    kv_per_s: float = 60.0


class HybridForce:
    """tau_d = M J^-1 (a - J' qd) + C qd + G + J^T f, Eq. (36), with a and f of (37).

    x and y track the reference by the PD of (37); z gets no acceleration and the force
    f = (0, 0, -F_n) is exerted on the table open-loop.
    """

    name = "hybrid_force"

    def __init__(self, arm: ArmModel, gains: HybridGains = HybridGains()) -> None:
        if not (gains.kp_per_s2 >= 0 and gains.kv_per_s >= 0):
            raise ValueError(f"hybrid gains must be >= 0, got {gains}")
        self.arm, self.gains = arm, gains

    def gain_dict(self) -> dict:
        return {"kp_per_s2": self.gains.kp_per_s2, "kv_per_s": self.gains.kv_per_s}

    def torque_ref(self, q, qd, x_d, xd_d, xdd_d, normal_force_n: float) -> np.ndarray:
        arm, g = self.arm, self.gains
        jac = arm.tip_jacobian(q)
        x = arm.tip_position(q)
        xd = jac @ np.asarray(qd)
        a = np.asarray(xdd_d) + g.kv_per_s * (np.asarray(xd_d) - xd) + g.kp_per_s2 * (np.asarray(x_d) - x)
        a[2] = 0.0
        f = np.array([0.0, 0.0, -normal_force_n])
        qdd = np.linalg.solve(jac, a - arm.tip_jacobian_dot_qd(q, qd))
        return arm.mass_matrix(q) @ qdd + arm.nonlinear_effects(q, qd) + jac.T @ f


def estimate_tip_force_n(arm: ArmModel, q, qd, tau_hat_nm) -> np.ndarray:
    """F_hat = J^-T (tau_hat - C qd - G): the force the tip exerts on the environment [N],
    base frame, from the pressure torques tau_hat = r A (P_a - P_b) (MODEL.md §5.6, without
    the M qdd term, whose acceleration estimate would be noisy)."""
    return np.linalg.solve(arm.tip_jacobian(q).T, np.asarray(tau_hat_nm) - arm.nonlinear_effects(q, qd))
