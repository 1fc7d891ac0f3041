"""Joint-torque controllers of MODEL.md §5.1-5.2: proportional, and the nonlinear law (17).

Both run on measured signals only (encoder angles, chamber and supply pressures) at the
controller tick; the velocity in f comes from differencing the encoder angles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lab.control.measurement import Measurement
from lab.jit import kernel
from lab.model.actuator import C_VALVE, JOINT, actuator_coefficients, torque_nm
from lab.model.chamber import C_A, C_R, volumes
from lab.model.valve import back_solve
from lab.params import N_JOINTS, RobotParams


def _three(v: float | tuple[float, ...]) -> tuple[float, ...]:
    return (float(v),) * N_JOINTS if isinstance(v, (int, float)) else tuple(float(x) for x in v)


class EncoderVelocity:
    """Backward difference of the encoder angles, (q[n] - q[n-1]) / T_c [rad/s]; zero on the first tick."""

    def __init__(self) -> None:
        self._q: list[float] | None = None
        self._t = 0.0

    def update(self, t: float, q: list[float]) -> list[float]:
        if self._q is None or t <= self._t:
            qd = [0.0] * N_JOINTS
        else:
            dt = t - self._t
            qd = [(a - b) / dt for a, b in zip(q, self._q)]
        self._q, self._t = list(q), t
        return qd


def supply_lost(params: RobotParams, ps_pa: float) -> bool:
    """Whether the measured supply has fallen below 10 % of its gauge range: the valves then
    have no authority, and the torque loops hold safe (all currents 0: the air stays trapped)."""
    air = params.air
    return not ps_pa >= air.p_atm_pa + 0.1 * (air.p_supply_pa - air.p_atm_pa)


def measured_torque_nm(params: RobotParams, m: Measurement) -> list[float]:
    """tau_hat = r A (P_a - P_b) from the transducers, Eq. (8)."""
    return [torque_nm(params.cylinders[j], m.pa[j], m.pb[j]) for j in range(N_JOINTS)]


@dataclass
class ProportionalTorque:
    """i = K_P (tau_d - tau), MODEL.md §5.1; no flow inversion."""

    params: RobotParams
    kp_ma_per_nm: float | tuple[float, ...] = 1.0

    name = "proportional_torque"

    def __post_init__(self) -> None:
        self.kp_ma_per_nm = _three(self.kp_ma_per_nm)

    def gains(self) -> dict:
        return {"kp_ma_per_nm": list(self.kp_ma_per_nm)}

    def current_ma(self, m: Measurement, tau_ref_nm: list[float], dtau_ref_nm_s: list[float], qd=None) -> list[float]:
        if supply_lost(self.params, m.ps):
            return [0.0] * N_JOINTS
        tau = measured_torque_nm(self.params, m)
        return [self.kp_ma_per_nm[j] * (tau_ref_nm[j] - tau[j]) for j in range(N_JOINTS)]


@kernel
def nonlinear_currents(act, k, p_atm, k_tau, q, qd, pa, pb, ps, tau_ref, dtau_ref, out):
    """Law (17) for the three joints into ``out`` [mA]: g_d = dtau_d/dt - f - K (tau - tau_d) with
    f of (12), then the current of §4.4 (``act``: lab.model.actuator's array; compiled)."""
    for j in range(3):
        b = j * JOINT
        ra = act[b + C_R] * act[b + C_A]
        va, vb = volumes(act[b : b + C_VALVE], q[j])
        f = 0.0 if qd[j] == 0.0 else -k * ra * ra * (pa[j] / va + pb[j] / vb) * qd[j]
        g_d = dtau_ref[j] - f - k_tau[j] * (ra * (pa[j] - pb[j]) - tau_ref[j])
        out[j] = back_solve(act[b + C_VALVE : b + JOINT], g_d, (k - 1.0) * ra, va, vb, pa[j], pb[j], ps, p_atm, 1.0)


@dataclass
class NonlinearTorque:
    """The paper's law (17): g_d = dtau_d/dt - f - K (tau - tau_d), then i from §4.4.

    With an exact model the torque error obeys de/dt + K e = 0, Eqs. (18)-(19).
    """

    params: RobotParams
    k_tau_per_s: float | tuple[float, ...] = 40.0
    velocity: EncoderVelocity = field(default_factory=EncoderVelocity)

    name = "nonlinear_torque"

    def __post_init__(self) -> None:
        self.k_tau_per_s = _three(self.k_tau_per_s)
        self._act = actuator_coefficients(self.params)

    def gains(self) -> dict:
        return {"k_tau_per_s": list(self.k_tau_per_s)}

    def current_ma(self, m: Measurement, tau_ref_nm: list[float], dtau_ref_nm_s: list[float], qd=None) -> list[float]:
        """Currents [mA]; ``qd`` [rad/s] is the caller's velocity estimate, else the encoder difference."""
        p = self.params
        if qd is None:
            qd = self.velocity.update(m.t, m.q)
        if supply_lost(p, m.ps):
            return [0.0] * N_JOINTS
        out = np.zeros(N_JOINTS)
        nonlinear_currents(
            self._act, p.air.k, p.valves[0].p_atm_pa, np.asarray(self.k_tau_per_s, dtype=float), np.asarray(m.q, dtype=float),
            np.asarray(qd, dtype=float), np.asarray(m.pa, dtype=float), np.asarray(m.pb, dtype=float), float(m.ps),
            np.asarray(tau_ref_nm, dtype=float), np.asarray(dtau_ref_nm_s, dtype=float), out,
        )  # fmt: skip
        return out.tolist()
