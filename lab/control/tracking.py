"""Joint-space tracking laws that produce the torque reference of the torque loop (level 2 of
the hierarchy, MODEL.md §5.3-5.5): computed torque (28) and Slotine-Li (33)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.jit import kernel
from lab.model.arm import ArmModel
from lab.model.rigid_body import bodies, coriolis_of_bodies, dynamics_terms, mass_of_bodies, matvec, pose_array, rnea


def _three(v) -> np.ndarray:
    a = np.broadcast_to(np.asarray(v, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"gains must be finite and >= 0, got {v!r}")
    return a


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
    """K_p = omega^2, K_v = 2 omega per joint (critically damped error dynamics (29))."""

    omega_rad_s: float | tuple[float, float, float] = (10.0, 10.0, 15.0)


class ComputedTorque:
    """tau_d = M(q)(qdd_d - K_v e' - K_p e) + C(q, qd) qd + G(q), e = q - q_d, Eq. (28)."""

    name = "computed_torque"

    def __init__(self, arm: ArmModel, gains: ComputedTorqueGains = ComputedTorqueGains()) -> None:
        self.arm, self.gains = arm, gains
        self.omega = _three(gains.omega_rad_s)
        self.kp, self.kv = self.omega**2, 2.0 * self.omega

    def gain_dict(self) -> dict:
        return {"omega_rad_s": self.omega.tolist()}

    def pack(self) -> np.ndarray:
        """K_p (3), K_v (3) for the compiled core."""
        return np.concatenate([self.kp, self.kv])

    def torque_ref(self, q, qd, q_d, qd_d, qdd_d) -> np.ndarray:
        out = np.zeros(3)
        computed_torque(self.arm.coefficients, _vec(q), _vec(qd), _vec(q_d), _vec(qd_d), _vec(qdd_d), self.kp, self.kv, out)
        return out


@dataclass(frozen=True)
class SlotineLiGains:
    """Lambda [1/s] and K_D [N m s/rad] of (33); defaults MODEL.md §5.5's."""

    lambda_per_s: float | tuple[float, float, float] = 8.0
    kd_nm_s: float | tuple[float, float, float] = (8.0, 15.0, 4.0)


class SlotineLi:
    """tau_d = M qdd_r + C qd_r + G - K_D s, qd_r = qd_d - Lambda q~, s = q~' + Lambda q~ (33)."""

    name = "slotine_li"

    def __init__(self, arm: ArmModel, gains: SlotineLiGains = SlotineLiGains()) -> None:
        self.arm, self.gains = arm, gains
        self.lam, self.kd = _three(gains.lambda_per_s), _three(gains.kd_nm_s)

    def gain_dict(self) -> dict:
        return {"lambda_per_s": self.lam.tolist(), "kd_nm_s": self.kd.tolist()}

    def pack(self) -> np.ndarray:
        """Lambda (3), K_D (3) for the compiled core."""
        return np.concatenate([self.lam, self.kd])

    def torque_ref(self, q, qd, q_d, qd_d, qdd_d) -> np.ndarray:
        out = np.zeros(3)
        slotine_li(self.arm.coefficients, _vec(q), _vec(qd), _vec(q_d), _vec(qd_d), _vec(qdd_d), self.lam, self.kd, out)
        return out


OUTER_LOOPS = {"computed_torque": ComputedTorque, "slotine_li": SlotineLi}
