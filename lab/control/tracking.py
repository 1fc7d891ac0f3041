"""Joint-space tracking laws that produce the torque reference of the torque loop (level 2 of
the hierarchy, MODEL.md §5.3-5.5): computed torque (28) and Slotine-Li (33)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.control.gains import ArmLaw, per_joint
from lab.jit import kernel
from lab.model.arm import ArmModel
from lab.model.rigid_body import bodies, coriolis_of_bodies, dynamics_terms, mass_of_bodies, matvec, pose_array, rnea


@kernel
def computed_torque(rb, q, qd, q_d, qd_d, qdd_d, kp, kv, out):
    """Eq. (28) into ``out`` [N m] on the rigid body ``rb`` (lab.model.rigid_body; compiled)."""
    mass, vecs = np.zeros((3, 3)), np.zeros((2, 3))
    bias, a = vecs[0], vecs[1]
    dynamics_terms(rb, q, qd, mass, bias)
    for j in range(3):
        a[j] = qdd_d[j] - kv[j] * (qd[j] - qd_d[j]) - kp[j] * (q[j] - q_d[j])
    matvec(mass, a, out)
    for j in range(3):
        out[j] += bias[j]


@kernel
def slotine_li(rb, q, qd, q_d, qd_d, qdd_d, lam, kd, out):
    """Eq. (33) into ``out`` [N m]: M qdd_r + C(q, qd) qd_r + G - K_D s (compiled)."""
    vecs, mass, pose = np.zeros((7, 3)), np.zeros((3, 3)), pose_array()
    qt, qtd, qd_r, qdd_r, cv, g, zero = vecs[0], vecs[1], vecs[2], vecs[3], vecs[4], vecs[5], vecs[6]
    for j in range(3):
        qt[j], qtd[j] = q[j] - q_d[j], qd[j] - qd_d[j]
        qd_r[j], qdd_r[j] = qd_d[j] - lam[j] * qt[j], qdd_d[j] - lam[j] * qtd[j]
    bodies(rb, q, pose)  # once: M, C qd_r and G share the poses
    mass_of_bodies(rb, pose, mass)
    coriolis_of_bodies(rb, pose, qd, qd_r, cv)
    rnea(rb, pose, zero, zero, 1.0, g)
    matvec(mass, qdd_r, out)
    for j in range(3):
        out[j] += cv[j] + g[j] - kd[j] * (qtd[j] + lam[j] * qt[j])


def _vec(v) -> np.ndarray:
    return np.asarray(v, dtype=float)


@dataclass(frozen=True)
class ComputedTorqueGains:
    """K_p = omega^2, K_v = 2 omega per joint (critically damped error dynamics (29)) [rad/s]."""

    omega_rad_s: float | tuple[float, float, float] = (10.0, 10.0, 15.0)

    def __post_init__(self) -> None:
        per_joint(self, "omega_rad_s")


class ComputedTorque(ArmLaw):
    """tau_d = M(q)(qdd_d - K_v e' - K_p e) + C(q, qd) qd + G(q), e = q - q_d, Eq. (28)."""

    Gains, name = ComputedTorqueGains, "computed_torque"

    def __init__(self, arm: ArmModel, gains: ComputedTorqueGains | None = None) -> None:
        super().__init__(arm, gains)
        omega = np.asarray(self.gains.omega_rad_s)
        self.kp, self.kv = omega**2, 2.0 * omega

    def pack(self) -> np.ndarray:
        """K_p (3), K_v (3) for the compiled core."""
        return np.concatenate([self.kp, self.kv])

    def torque_ref(self, q, qd, q_d, qd_d, qdd_d) -> np.ndarray:
        out = np.zeros(3)
        computed_torque(self.arm.coefficients, _vec(q), _vec(qd), _vec(q_d), _vec(qd_d), _vec(qdd_d), self.kp, self.kv, out)
        return out


#: MODEL.md §5.5's K_D of Slotine-Li [N m s/rad]
SLOTINE_LI_KD_NM_S = (8.0, 15.0, 4.0)


@dataclass(frozen=True)
class SlotineLiGains:
    """Lambda [1/s] and K_D [N m s/rad] of (33) per joint; defaults MODEL.md §5.5's."""

    lambda_per_s: float | tuple[float, float, float] = 8.0
    kd_nm_s: float | tuple[float, float, float] = SLOTINE_LI_KD_NM_S

    def __post_init__(self) -> None:
        per_joint(self, "lambda_per_s")
        per_joint(self, "kd_nm_s")


class SlotineLi(ArmLaw):
    """tau_d = M qdd_r + C qd_r + G - K_D s, qd_r = qd_d - Lambda q~, s = q~' + Lambda q~ (33)."""

    Gains, name = SlotineLiGains, "slotine_li"

    def pack(self) -> np.ndarray:
        """Lambda (3), K_D (3) for the compiled core."""
        return np.array(self.gains.lambda_per_s + self.gains.kd_nm_s)

    def torque_ref(self, q, qd, q_d, qd_d, qdd_d) -> np.ndarray:
        out, g = np.zeros(3), self.pack()
        slotine_li(self.arm.coefficients, _vec(q), _vec(qd), _vec(q_d), _vec(qd_d), _vec(qdd_d), g[:3], g[3:], out)
        return out


OUTER_LOOPS = {"computed_torque": ComputedTorque, "slotine_li": SlotineLi}
