"""Joint-torque controllers of MODEL.md §5.1-5.2: proportional, and the nonlinear law (17).

Both run on measured signals only (encoder angles, chamber and supply pressures) at the
controller tick; the velocity in f comes from differencing the encoder angles.
"""

from __future__ import annotations

from dataclasses import astuple, dataclass
from typing import ClassVar

import numpy as np

from lab.control.gains import Controller, per_joint
from lab.control.measurement import Measurement
from lab.jit import kernel
from lab.model.actuator import C_VALVE, JOINT, actuator_coefficients, torque_nm
from lab.model.chamber import C_A, C_R, volumes
from lab.model.valve import back_solve
from lab.params import N_JOINTS, RobotParams

#: Torque-loop kinds of the compiled core.
NONLINEAR, PROPORTIONAL = 1, 2


#: Layout of an encoder-velocity state: seen (0/1), t of the last tick [s], the last angles (3).
VELOCITY_STATE = 5


@kernel
def encoder_velocity(state, t, q, qd):
    """Backward difference of the encoder angles into ``qd`` [rad/s] (zero on the first tick or
    when time did not advance); ``state`` (VELOCITY_STATE floats) keeps the last tick."""
    if state[0] == 0.0 or t <= state[1]:
        for j in range(3):
            qd[j] = 0.0
    else:
        dt = t - state[1]
        for j in range(3):
            qd[j] = (q[j] - state[2 + j]) / dt
    state[0], state[1] = 1.0, t
    for j in range(3):
        state[2 + j] = q[j]


class EncoderVelocity:
    """Backward difference of the encoder angles, (q[n] - q[n-1]) / T_c [rad/s]; zero on the first tick."""

    def __init__(self) -> None:
        self.state = np.zeros(VELOCITY_STATE)

    def update(self, t: float, q: list[float]) -> list[float]:
        qd = np.zeros(N_JOINTS)
        encoder_velocity(self.state, float(t), np.asarray(q, dtype=float), qd)
        return qd.tolist()


@kernel
def supply_is_lost(p_atm_pa, p_supply_nominal_pa, ps_pa):
    """The measured supply below 10 % of its gauge range (NaN counts as lost)."""
    return not ps_pa >= p_atm_pa + 0.1 * (p_supply_nominal_pa - p_atm_pa)


def supply_lost(params: RobotParams, ps_pa: float) -> bool:
    """Whether the measured supply has fallen below 10 % of its gauge range: the valves then
    have no authority, and the torque loops hold safe (all currents 0: the air stays trapped)."""
    return supply_is_lost(params.air.p_atm_pa, params.air.p_supply_pa, float(ps_pa))


def measured_torque_nm(params: RobotParams, m: Measurement) -> list[float]:
    """tau_hat = r A (P_a - P_b) from the transducers, Eq. (8)."""
    return [torque_nm(params.cylinders[j], m.pa[j], m.pb[j]) for j in range(N_JOINTS)]


@dataclass(frozen=True)
class ProportionalGains:
    """K_P of i = K_P (tau_d - tau) per joint [mA/(N m)]."""

    kp_ma_per_nm: float | tuple[float, ...] = 1.0

    def __post_init__(self) -> None:
        per_joint(self, "kp_ma_per_nm")


@dataclass(frozen=True)
class NonlinearGains:
    """K of law (17) per joint [1/s]: the torque error decays as exp(-K t), Eq. (19)."""

    k_tau_per_s: float | tuple[float, ...] = 40.0

    def __post_init__(self) -> None:
        per_joint(self, "k_tau_per_s")


class TorqueLoop(Controller):
    """A joint-torque loop on ``model`` (the RobotParams): its actuator coefficients and air
    constants for the compiled core, and ``current_ma`` for a tick from Python."""

    kind: ClassVar[int]

    def __init__(self, model: RobotParams, gains=None) -> None:
        super().__init__(model, gains)
        self.params = model
        self.act, self.air = actuator_coefficients(model), air_constants(model)
        self.velocity = EncoderVelocity()

    def pack(self) -> np.ndarray:
        """The per-joint gain (3) for the compiled core."""
        return np.asarray(astuple(self.gains), dtype=float).ravel()

    def current_ma(self, m: Measurement, tau_ref_nm: list[float], dtau_ref_nm_s: list[float], qd=None) -> list[float]:
        """Currents [mA]; ``qd`` [rad/s] is the caller's velocity estimate, else the encoder difference."""
        if qd is None:
            qd = self.velocity.update(m.t, m.q)
        return torque_loop_ma(self, m, tau_ref_nm, dtau_ref_nm_s, qd)


class ProportionalTorque(TorqueLoop):
    """i = K_P (tau_d - tau), MODEL.md §5.1; no flow inversion."""

    Gains, name, kind = ProportionalGains, "proportional_torque", PROPORTIONAL


@kernel
def proportional_currents(act, kp, pa, pb, tau_ref, out):
    """i = K_P (tau_d - r A (P_a - P_b)) for the three joints into ``out`` [mA] (compiled)."""
    for j in range(3):
        b = j * JOINT
        out[j] = kp[j] * (tau_ref[j] - act[b + C_R] * act[b + C_A] * (pa[j] - pb[j]))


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


class NonlinearTorque(TorqueLoop):
    """The paper's law (17): g_d = dtau_d/dt - f - K (tau - tau_d), then i from §4.4.

    With an exact model the torque error obeys de/dt + K e = 0, Eqs. (18)-(19).
    """

    Gains, name, kind = NonlinearGains, "nonlinear_torque", NONLINEAR


#: the torque loops by the name a settings object gives them
TORQUE_LOOPS = {"nonlinear": NonlinearTorque, "proportional": ProportionalTorque}


#: Layout of the constants a torque loop needs besides its gains: k, P_atm of the valves,
#: P_atm and the nominal supply of the air (for :func:`supply_is_lost`) [-, Pa, Pa, Pa].
AIR_SIZE = 4


def air_constants(params: RobotParams) -> np.ndarray:
    air = params.air
    return np.array([air.k, params.valves[0].p_atm_pa, air.p_atm_pa, air.p_supply_pa])


@kernel
def torque_loop_currents(kind, gains, act, air, q, qd, pa, pb, ps, tau_ref, dtau_ref, out):
    """The torque loop ``kind`` (NONLINEAR: law (17), PROPORTIONAL) into ``out`` [mA]; all zero
    when the supply is lost (safe hold). ``air``: :func:`air_constants`."""
    if supply_is_lost(air[2], air[3], ps):
        for j in range(3):
            out[j] = 0.0
    elif kind == NONLINEAR:
        nonlinear_currents(act, air[0], air[1], gains, q, qd, pa, pb, ps, tau_ref, dtau_ref, out)
    else:
        proportional_currents(act, gains, pa, pb, tau_ref, out)


def torque_loop_ma(loop, m: Measurement, tau_ref_nm, dtau_ref_nm_s, qd) -> list[float]:
    """One tick of a torque loop object (its ``kind``, ``pack()``, ``act``, ``air``) from Python."""
    out = np.zeros(N_JOINTS)
    f = np.asarray
    torque_loop_currents(
        loop.kind, loop.pack(), loop.act, loop.air, f(m.q, dtype=float),
        f(qd, dtype=float), f(m.pa, dtype=float), f(m.pb, dtype=float), float(m.ps), f(tau_ref_nm, dtype=float),
        f(dtau_ref_nm_s, dtype=float), out,
    )  # fmt: skip
    return out.tolist()
