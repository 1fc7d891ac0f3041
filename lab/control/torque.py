"""Joint-torque controllers of MODEL.md §5.1-5.2: proportional, and the nonlinear law (17).

Both run on measured signals only (encoder angles, chamber and supply pressures) at the
controller tick; the velocity in f comes from differencing the encoder angles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lab.model.actuator import kappa_m3, motion_term_f, torque_nm
from lab.model.chamber import volumes_m3
from lab.model.valve import back_solve_current_ma
from lab.params import N_JOINTS, RobotParams
from lab.sim.sensors import Measurement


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
        self._kappa = [kappa_m3(c, self.params.air.k) for c in self.params.cylinders]

    def gains(self) -> dict:
        return {"k_tau_per_s": list(self.k_tau_per_s)}

    def current_ma(self, m: Measurement, tau_ref_nm: list[float], dtau_ref_nm_s: list[float], qd=None) -> list[float]:
        """Currents [mA]; ``qd`` [rad/s] is the caller's velocity estimate, else the encoder difference."""
        p = self.params
        k = p.air.k
        if qd is None:
            qd = self.velocity.update(m.t, m.q)
        if supply_lost(p, m.ps):
            return [0.0] * N_JOINTS
        out = []
        for j in range(N_JOINTS):
            cyl = p.cylinders[j]
            pa, pb = m.pa[j], m.pb[j]
            va, vb = volumes_m3(cyl, m.q[j])
            f = motion_term_f(cyl, k, va, vb, qd[j], pa, pb)
            g_d = dtau_ref_nm_s[j] - f - self.k_tau_per_s[j] * (torque_nm(cyl, pa, pb) - tau_ref_nm[j])
            out.append(back_solve_current_ma(p.valves[j], g_d, self._kappa[j], va, vb, pa, pb, m.ps))
        return out
