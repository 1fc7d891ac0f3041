"""Joint-space tracking laws that produce the torque reference of the torque loop (level 2 of
the hierarchy, MODEL.md §5.3-5.5): computed torque (28) and Slotine-Li (33)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.model.arm import ArmModel


def _three(v) -> np.ndarray:
    a = np.broadcast_to(np.asarray(v, dtype=float), (3,)).copy()
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"gains must be finite and >= 0, got {v!r}")
    return a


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

    def torque_ref(self, q, qd, q_d, qd_d, qdd_d) -> np.ndarray:
        e = np.asarray(q) - q_d
        ed = np.asarray(qd) - qd_d
        a = np.asarray(qdd_d) - self.kv * ed - self.kp * e
        return self.arm.mass_matrix(q) @ a + self.arm.nonlinear_effects(q, qd)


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

    def torque_ref(self, q, qd, q_d, qd_d, qdd_d) -> np.ndarray:
        qt = np.asarray(q) - q_d
        qtd = np.asarray(qd) - qd_d
        qd_r = np.asarray(qd_d) - self.lam * qt
        qdd_r = np.asarray(qdd_d) - self.lam * qtd
        s = qtd + self.lam * qt
        arm = self.arm
        return arm.mass_matrix(q) @ qdd_r + arm.coriolis_matrix(q, qd) @ qd_r + arm.gravity(q) - self.kd * s


OUTER_LOOPS = {"computed_torque": ComputedTorque, "slotine_li": SlotineLi}
