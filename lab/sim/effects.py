"""Unmodelled effects plugged into the plant through one small interface.

An :class:`Effect` may own a few states and overrides any of four hooks, called in this order
inside every evaluation of the plant's derivative:

1. ``supply``  - set the supply pressure ``sig.ps`` (a supply volume, a regulator);
2. ``current`` - map the held command ``sig.i_cmd`` to the current the valve acts on,
   ``sig.i_valve`` (spool dynamics, delay, saturation);
3. ``flows``   - add to the enthalpy flows ``sig.u_a``, ``sig.u_b`` [W] after the valve law
   (leakage, heat into the air, which enters (1) exactly like u);
4. ``torques`` - add to the joint torques ``sig.tau_ext`` [N m] (friction, payload).

Each hook gets the shared :class:`Signals` of this evaluation, the effect's own states ``e``
and the list ``de`` to write their time derivatives into. Adding an effect never means
editing the integrator: the plant stacks the states and calls the hooks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lab.params import N_JOINTS, RobotParams


class Signals:
    """The quantities of one derivative evaluation, shared by the plant and its effects (SI, mA)."""

    __slots__ = ("t", "q", "qd", "pa", "pb", "ps", "i_cmd", "i_valve", "va", "vb", "u_a", "u_b", "tau_air", "tau_ext")

    def __init__(self) -> None:
        z = [0.0] * N_JOINTS
        self.t = 0.0
        self.q, self.qd, self.pa, self.pb = list(z), list(z), list(z), list(z)
        self.ps = 0.0  #: supply pressure at the valve inlets [Pa]
        self.i_cmd = list(z)  #: held command after the driver's limit [mA]
        self.i_valve = list(z)  #: current the flow surfaces act on [mA]
        self.va, self.vb = list(z), list(z)  #: chamber volumes [m^3]
        self.u_a, self.u_b = list(z), list(z)  #: enthalpy flows into A and B [W]
        self.tau_air = list(z)  #: pneumatic torque r A (P_a - P_b) [N m]
        self.tau_ext = list(z)  #: every other torque on the joints [N m]


class Effect:
    """Base class of a plant effect: no states, every hook a no-op."""

    name = "effect"
    n_states = 0

    def initial_states(self, params: RobotParams) -> list[float]:
        return []

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        """Fastest rate [1/s] the effect adds to the dynamics, for the choice of the step."""
        return 0.0

    def supply(self, sig: Signals, e: list[float], de: list[float]) -> None: ...

    def current(self, sig: Signals, e: list[float], de: list[float]) -> None: ...

    def flows(self, sig: Signals, e: list[float], de: list[float]) -> None: ...

    def torques(self, sig: Signals, e: list[float], de: list[float]) -> None: ...


def overrides(effect: Effect, hook: str) -> bool:
    """Whether ``effect`` implements ``hook`` (the plant calls only those)."""
    return getattr(type(effect), hook) is not getattr(Effect, hook)


def _per_joint(value: float | tuple[float, ...], name: str) -> tuple[float, ...]:
    if isinstance(value, (int, float)):
        return (float(value),) * N_JOINTS
    if len(value) != N_JOINTS:
        raise ValueError(f"{name}: expected {N_JOINTS} values, got {value!r}")
    return tuple(float(v) for v in value)


@dataclass(frozen=True)
class ValveDynamics(Effect):
    """Second-order spool lag, MODEL.md §4.5: i_v'' + 2 zeta w i_v' + w^2 i_v = w^2 i_cmd.

    The spool position is clipped to +-``i_max`` before it reaches the flow surfaces.
    States per joint: (i_v [mA], di_v/dt [mA/s]).
    """

    natural_hz: float = 40.0
    damping: float = 0.707
    i_max_ma: float = 10.0

    name = "valve_dynamics"
    n_states = 2 * N_JOINTS

    def initial_states(self, params: RobotParams) -> list[float]:
        return [0.0] * self.n_states

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        return 2.0 * math.pi * self.natural_hz

    def __post_init__(self) -> None:
        w = 2.0 * math.pi * self.natural_hz
        object.__setattr__(self, "_coef", (w * w, 2.0 * self.damping * w))

    def current(self, sig: Signals, e: list[float], de: list[float]) -> None:
        w2, two_zw = self._coef
        top = self.i_max_ma
        i_cmd, i_valve = sig.i_cmd, sig.i_valve
        for j in range(N_JOINTS):
            iv = e[2 * j]
            div = de[2 * j] = e[2 * j + 1]
            de[2 * j + 1] = w2 * (i_cmd[j] - iv) - two_zw * div
            i_valve[j] = top if iv > top else (-top if iv < -top else iv)


@dataclass(frozen=True)
class Friction(Effect):
    """Stribeck + Coulomb + viscous joint friction, MODEL.md §7.1, written at the joint:

    tau_f = [tau_C + (tau_S - tau_C) exp(-(qd/qd_s)^2)] tanh(qd/qd_eps) + b qd,

    subtracted from the joint torque as in (27). Per-joint tuples (or one value for all);
    ``joints`` lists the joints (1..3) it acts on.
    """

    joints: tuple[int, ...] = (1, 2, 3)
    coulomb_nm: float | tuple[float, ...] = 1.6
    static_nm: float | tuple[float, ...] = 2.7
    stribeck_rad_s: float | tuple[float, ...] = 0.22
    viscous_nm_s: float | tuple[float, ...] = 0.2
    smoothing_rad_s: float = 0.03

    name = "friction"

    def __post_init__(self) -> None:
        for f in ("coulomb_nm", "static_nm", "stribeck_rad_s", "viscous_nm_s"):
            object.__setattr__(self, f, _per_joint(getattr(self, f), f))
        if any(j not in (1, 2, 3) for j in self.joints):
            raise ValueError(f"friction: joints must be in 1..3, got {self.joints!r}")
        if self.smoothing_rad_s <= 0 or min(self.stribeck_rad_s) <= 0:  # type: ignore[arg-type]
            raise ValueError("friction: smoothing_rad_s and stribeck_rad_s must be positive")

    @classmethod
    def from_piston(
        cls,
        params: RobotParams,
        joints: tuple[int, ...] = (1, 2, 3),
        coulomb_n: float = 50.0,
        static_n: float = 85.0,
        stribeck_m_s: float = 7e-3,
        viscous_n_s_m: float = 200.0,
        smoothing_m_s: float = 1e-3,
    ) -> Friction:
        """MODEL.md §7.1's piston-seal law F(v), v = r qd, seen at each joint: tau = r F.

        Defaults are the middle of §7.1's ranges (F_C 40-60 N, F_S 70-100 N, v_s 5-10 mm/s,
        b_v 100-300 N s/m, tanh smoothing 1 mm/s as §8.2).
        """
        r = [c.pulley_radius_m for c in params.cylinders]
        return cls(
            joints=joints,
            coulomb_nm=tuple(x * coulomb_n for x in r),
            static_nm=tuple(x * static_n for x in r),
            stribeck_rad_s=tuple(stribeck_m_s / x for x in r),
            viscous_nm_s=tuple(x * x * viscous_n_s_m for x in r),
            smoothing_rad_s=smoothing_m_s / max(r),
        )

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        slope = max(self.static_nm) / self.smoothing_rad_s + max(self.viscous_nm_s)  # type: ignore[arg-type]
        return slope / min_inertia_kgm2

    def joint_torque_nm(self, j: int, qd: float) -> float:
        """Friction torque of joint index ``j`` (0-based) at velocity ``qd`` [N m], opposing motion."""
        tc, ts = self.coulomb_nm[j], self.static_nm[j]  # type: ignore[index]
        vs, b = self.stribeck_rad_s[j], self.viscous_nm_s[j]  # type: ignore[index]
        x = qd / vs
        return (tc + (ts - tc) * math.exp(-x * x)) * math.tanh(qd / self.smoothing_rad_s) + b * qd

    def torques(self, sig: Signals, e: list[float], de: list[float]) -> None:
        for jn in self.joints:
            j = jn - 1
            sig.tau_ext[j] -= self.joint_torque_nm(j, sig.qd[j])
