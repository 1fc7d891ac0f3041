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

The lab's own effects are :class:`CompiledEffect`: their hooks are written once, in the
compiled core (``lab.sim.kernel.effect_hook``), and each effect only packs its parameters
(``pack``). Their Python hook methods call that same compiled code. An effect written in
Python (a test's variant law, a user's experiment) still plugs in: the plant then chains the
compiled stages from Python with its hooks in between, slowly.
"""

from __future__ import annotations

import math

import numpy as np

from lab.params import N_JOINTS, RobotParams

_ARRAYS = ("q", "qd", "pa", "pb", "i_cmd", "i_valve", "va", "vb", "u_a", "u_b", "tau_air", "tau_ext")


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

    def to_array(self) -> np.ndarray:
        """The compiled core's signal array (``lab.sim.kernel`` S layout)."""
        out = np.empty(2 + 3 * len(_ARRAYS))
        out[0], out[1] = self.t, self.ps
        for n, name in enumerate(_ARRAYS):
            out[2 + 3 * n : 5 + 3 * n] = getattr(self, name)
        return out

    def load(self, s: np.ndarray) -> None:
        """Take the values of a signal array (as lists: Python hooks index and assign them)."""
        self.t, self.ps = float(s[0]), float(s[1])
        for n, name in enumerate(_ARRAYS):
            setattr(self, name, s[2 + 3 * n : 5 + 3 * n].tolist())


class Effect:
    """Base class of a plant effect: no states, every hook a no-op.

    ``order`` places the effect among the others (lower first within a hook): the supply
    before the valve, a valve law before the leaks, heat transfer last among the flows (it
    turns the total enthalpy flow into mass flows). ``tip_mass_kg`` is a structural option:
    the plant carries that much more mass at the tip (a payload).
    """

    name = "effect"
    n_states = 0
    order = 50
    tip_mass_kg = 0.0

    def initial_states(self, params: RobotParams, x_base: list[float]) -> list[float]:
        """The effect's states at the start, given the plant's 12 base states ``x_base``."""
        return []

    def bind(self, params: RobotParams) -> Effect:
        """Called once by the plant with its parameters (effects that need them keep them)."""
        return self

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        """Fastest rate [1/s] the effect adds to the dynamics, for the choice of the step."""
        return 0.0

    def supply(self, sig: Signals, e: list[float], de: list[float]) -> None: ...

    def current(self, sig: Signals, e: list[float], de: list[float]) -> None: ...

    def flows(self, sig: Signals, e: list[float], de: list[float]) -> None: ...

    def torques(self, sig: Signals, e: list[float], de: list[float]) -> None: ...


class CompiledEffect(Effect):
    """An effect whose hooks live in the compiled core: ``kind`` selects them in
    ``lab.sim.kernel.effect_hook``, ``hooks`` names those it implements and :meth:`pack` gives its
    parameters in the layout that function reads. The hook methods run the compiled code."""

    kind = -1
    hooks: tuple[str, ...] = ()

    def pack(self) -> np.ndarray:
        """The effect's parameters as the compiled hooks read them."""
        raise NotImplementedError

    def _run(self, hook: str, sig: Signals, e: list[float], de: list[float]) -> None:
        from lab.sim import kernel

        if hook not in self.hooks:
            return
        s = sig.to_array()
        x = np.array(e, dtype=float)
        dx = np.zeros(len(e))
        coefficients = getattr(self, "_coefficients", None)
        if coefficients is None:
            coefficients = kernel.base_coefficients(getattr(self, "_params", None))
        kernel.effect_hook(kernel.HOOK_NAMES.index(hook), self.kind, x, 0, self.pack(), 0, coefficients, s, dx)
        sig.load(s)
        de[:] = dx.tolist()

    def bind(self, params: RobotParams) -> Effect:
        from lab.sim import kernel

        object.__setattr__(self, "_params", params)
        object.__setattr__(self, "_coefficients", kernel.base_coefficients(params))
        return self

    def supply(self, sig: Signals, e: list[float], de: list[float]) -> None:
        self._run("supply", sig, e, de)

    def current(self, sig: Signals, e: list[float], de: list[float]) -> None:
        self._run("current", sig, e, de)

    def flows(self, sig: Signals, e: list[float], de: list[float]) -> None:
        self._run("flows", sig, e, de)

    def torques(self, sig: Signals, e: list[float], de: list[float]) -> None:
        self._run("torques", sig, e, de)


def overrides(effect: Effect, hook: str) -> bool:
    """Whether ``effect`` implements ``hook`` (the plant calls only those)."""
    if isinstance(effect, CompiledEffect):
        return hook in effect.hooks
    return getattr(type(effect), hook) is not getattr(Effect, hook)


def joint_mask(joints: tuple[int, ...]) -> list[float]:
    """1.0 for the joints (1..3) an effect acts on, else 0.0 (the compiled hooks' form)."""
    return [1.0 if j + 1 in joints else 0.0 for j in range(N_JOINTS)]


def per_joint(value: float | tuple[float, ...], name: str, minimum: float | None = 0.0) -> tuple[float, ...]:
    """One value per joint from a scalar or a 3-sequence; ValueError naming ``name`` otherwise."""
    values = (value,) * N_JOINTS if isinstance(value, (int, float)) else tuple(value)
    if len(values) != N_JOINTS:
        raise ValueError(f"{name}: expected {N_JOINTS} values, got {value!r}")
    out = tuple(float(v) for v in values)
    if not all(math.isfinite(v) for v in out) or (minimum is not None and min(out) < minimum):
        raise ValueError(f"{name}: expected finite values >= {minimum}, got {value!r}")
    return out


def check_joints(joints: tuple[int, ...], name: str) -> tuple[int, ...]:
    """The joints an effect acts on (1..3, distinct, at least one)."""
    js = tuple(int(j) for j in joints)
    if not js or any(j not in (1, 2, 3) for j in js) or len(set(js)) != len(js):
        raise ValueError(f"{name}: joints must be distinct values in 1..3, got {joints!r}")
    return js
