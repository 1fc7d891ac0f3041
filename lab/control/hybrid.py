"""Hybrid position/force control (36)-(37) after Lewis et al., and the tip force estimated
from the chamber pressures through the Jacobian (MODEL.md §5.6): no force sensor in the loop."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.control.gains import ArmLaw, non_negative
from lab.control.torque import encoder_velocity
from lab.jit import kernel
from lab.model.arm import ArmModel
from lab.model.rigid_body import bodies, mass_of_bodies, matvec, pose_array, rnea, solve, tip_bias_of_bodies, tip_of_bodies


@kernel
def hybrid_force_torques(rb, q, qd, x_d, xd_d, xdd_d, normal_force_n, kp, kv, out):
    """Eq. (36) with a and f of (37) into ``out`` [N m] (compiled)."""
    vecs, mats, pose = np.zeros((7, 3)), np.zeros((2, 3, 3)), pose_array()
    pos, bias_acc, xd, a, qdd, bias, zero = vecs[0], vecs[1], vecs[2], vecs[3], vecs[4], vecs[5], vecs[6]
    jac, mass = mats[0], mats[1]
    bodies(rb, q, pose)  # once: the tip and the dynamics share the poses
    tip_of_bodies(pose, pos, jac)
    tip_bias_of_bodies(pose, qd, bias_acc)
    matvec(jac, qd, xd)
    for r in range(2):  # z gets no acceleration: the force is pushed open-loop
        a[r] = xdd_d[r] + kv * (xd_d[r] - xd[r]) + kp * (x_d[r] - pos[r]) - bias_acc[r]
    a[2] = -bias_acc[2]
    solve(jac, a, qdd)
    mass_of_bodies(rb, pose, mass)
    rnea(rb, pose, qd, zero, 1.0, bias)
    matvec(mass, qdd, out)
    for j in range(3):
        out[j] += bias[j] - jac[2, j] * normal_force_n


@dataclass(frozen=True)
class HybridGains:
    """In-plane PD of (37) [1/s^2, 1/s]; MODEL.md §5.6's 900 / 60 (100 / 20 loses 3-10 cm to table friction)."""

    kp_per_s2: float = 900.0
    kv_per_s: float = 60.0

    def __post_init__(self) -> None:
        non_negative(self, "kp_per_s2")
        non_negative(self, "kv_per_s")


class HybridForce(ArmLaw):
    """tau_d = M J^-1 (a - J' qd) + C qd + G + J^T f, Eq. (36), with a and f of (37).

    x and y track the reference by the PD of (37); z gets no acceleration and the force
    f = (0, 0, -F_n) is exerted on the table open-loop.
    """

    Gains, name = HybridGains, "hybrid_force"

    def pack(self) -> np.ndarray:
        """K_p, K_v of (37) for the compiled core."""
        return np.array([self.gains.kp_per_s2, self.gains.kv_per_s])

    def torque_ref(self, q, qd, x_d, xd_d, xdd_d, normal_force_n: float) -> np.ndarray:
        g, out = self.gains, np.zeros(3)
        v = [np.asarray(a, dtype=float) for a in (q, qd, x_d, xd_d, xdd_d)]
        hybrid_force_torques(self.arm.coefficients, *v, float(normal_force_n), g.kp_per_s2, g.kv_per_s, out)
        return out


@kernel
def tip_force_estimate(rb, q, qd, tau_hat, out):
    """F_hat = J^-T (tau_hat - C qd - G) [N] into ``out`` (compiled; see :func:`estimate_tip_force_n`)."""
    vecs, mats, pose = np.zeros((4, 3)), np.zeros((2, 3, 3)), pose_array()
    pos, bias, rhs, zero = vecs[0], vecs[1], vecs[2], vecs[3]
    jac, jac_t = mats[0], mats[1]
    bodies(rb, q, pose)  # once: the tip and C qd + G share the poses
    tip_of_bodies(pose, pos, jac)
    rnea(rb, pose, qd, zero, 1.0, bias)
    for r in range(3):
        rhs[r] = tau_hat[r] - bias[r]
        for c in range(3):
            jac_t[r, c] = jac[c, r]
    solve(jac_t, rhs, out)


@kernel
def pressure_force_estimate(rb, ra, velocity, t, q, pa, pb, out):
    """One logged row's tip force estimate [N] into ``out``: qd by the encoders' backward
    difference (``velocity``: its state), tau_hat = r A (P_a - P_b) (``ra``: r A per joint [m^3])."""
    qd, tau = np.zeros(3), np.zeros(3)
    encoder_velocity(velocity, t, q, qd)
    for j in range(3):
        tau[j] = ra[j] * (pa[j] - pb[j])
    tip_force_estimate(rb, q, qd, tau, out)


def estimate_tip_force_n(arm: ArmModel, q, qd, tau_hat_nm) -> np.ndarray:
    """F_hat = J^-T (tau_hat - C qd - G): the force the tip exerts on the environment [N],
    base frame, from the pressure torques tau_hat = r A (P_a - P_b) (MODEL.md §5.6, without
    the M qdd term, whose acceleration estimate would be noisy)."""
    out = np.zeros(3)
    f = np.asarray
    tip_force_estimate(arm.coefficients, f(q, dtype=float), f(qd, dtype=float), f(tau_hat_nm, dtype=float), out)
    return out
