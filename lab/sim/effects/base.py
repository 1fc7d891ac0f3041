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

An effect is one file of this package (see the README's "Adding an effect"): the
:func:`register` ed class holds its plant behaviour (its hooks; for a :class:`CompiledEffect`
one compiled function ``compiled_hook`` and the parameters it reads, ``pack``), its
mystery-plant draw and smallest plausible size, its description, and its diagnosis
candidate (:class:`Diagnosis`). The compiled core lists the lab's compiled hooks
(``lab.sim.kernel.effect_hook``); a compiled effect it does not list yet, or an effect
written in Python (a test's variant law, a user's experiment), still plugs in: the plant
then chains the compiled stages from Python with its hooks in between, slowly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from lab.params import N_JOINTS, RobotParams
from lab.sim.signals import HOOK_NAMES, S_SIZE, SIGNAL_ARRAYS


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
        out = np.empty(S_SIZE)
        out[0], out[1] = self.t, self.ps
        for n, name in enumerate(SIGNAL_ARRAYS):
            out[2 + 3 * n : 5 + 3 * n] = getattr(self, name)
        return out

    def load(self, s: np.ndarray) -> None:
        """Take the values of a signal array (as lists: Python hooks index and assign them)."""
        self.t, self.ps = float(s[0]), float(s[1])
        for n, name in enumerate(SIGNAL_ARRAYS):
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
    #: what the effect is, in DIAGNOSIS.md's words (the report shows them)
    description = ""
    #: the ``--effect`` text of the smallest plausible size (the diagnosis's coverage asks
    #: whether the runs could have shown it); None: not examined
    smallest: str | None = None
    #: how the diagnosis fits and applies the effect; None: not a diagnosis candidate
    diagnosis: Diagnosis | None = None

    @staticmethod
    def draw(rng, joint: int) -> str | None:
        """A mystery plant's ``--effect`` text on ``joint`` within MODEL.md §7's magnitudes,
        from ``rng`` (a random.Random); None: never drawn."""
        return None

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
    """An effect whose hooks are one compiled function, ``compiled_hook(hook, x, off, EP, po,
    P, S, dx)`` (``lab.jit.kernel``): ``hook`` one of lab.sim.signals' SUPPLY..TORQUES, the
    effect's states ``x[off:]`` and their rates ``dx[off:]``, its parameters ``EP[po:]`` as
    :meth:`pack` lays them out (memory it may write to, such as a delay's history), the plant's
    coefficients ``P`` and the signals ``S``. ``hooks`` names the hooks it implements. The
    hook methods run that compiled function."""

    hooks: tuple[str, ...] = ()
    compiled_hook: Callable | None = None

    def pack(self) -> np.ndarray:
        """The effect's parameters as the compiled hook reads them."""
        raise NotImplementedError

    @property
    def kind(self) -> int:
        """The effect's number in the compiled core's listing (``lab.sim.kernel.PYTHON`` if unlisted)."""
        from lab.sim import kernel

        return kernel.kind_of(self)

    def _run(self, hook: str, sig: Signals, e: list[float], de: list[float]) -> None:
        if hook not in self.hooks:
            return
        if getattr(self, "_coefficients", None) is None:
            from lab.params import load_params

            self.bind(load_params())
        if getattr(self, "_packed", None) is None:  # packed once: the hook's memory lives there
            object.__setattr__(self, "_packed", self.pack())
        s = sig.to_array()
        x = np.array(e, dtype=float)
        dx = np.zeros(len(e))
        type(self).compiled_hook(HOOK_NAMES.index(hook), x, 0, self._packed, 0, self._coefficients, s, dx)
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


@dataclass(frozen=True)
class Diagnosis:
    """How the diagnosis (:mod:`lab.diagnosis`) fits and applies an effect. The callables get
    the diagnosis's own objects as arguments (``tools`` is :mod:`lab.diagnosis.candidates`),
    so an effect's file imports nothing of the diagnosis.

    - ``level``: "chamber" (the pressures' H-step simulation) or "rigid" (the inverse dynamics);
    - ``stage``: what it changes there: "current" (the current the valve acts on), "flows"
      (extra enthalpy flows into the chambers), "supply" (the supply pressure) or "torques";
    - ``fit(tools, bundle)``: the fitted candidate (``tools.Candidate``) on top of the bundle's
      base model, with its parameters' search grid or least squares;
    - ``apply``: by stage, ``current(i, params, context) -> i`` with ``params`` {key: (3,)
      per joint, nan where the effect is absent}, ``flows(bundle, n, params) -> (n, 6) W``,
      ``supply(bundle, n, params) -> (n,) Pa`` with the whole-arm parameters, or
      ``torques(g, params) -> (n, 3) N m`` with {joint index: params};
    - ``combine``: per parameter, how two terms of the effect compose ("add", "min"; others:
      the later replaces); ``cascade`` (current stage): each term acts on what the previous
      one left instead (a second spool lag follows the first, as in the plant);
    - ``known(effect, spec) -> {joint index or -1: params}``: a plant effect's exact parameters
      as a baseline term (raise ValueError for one it cannot take);
    - ``unseen(exercise, joints) -> str``: why the runs could not show it, in numbers;
    - ``regressor(chamber_level, columns)``: the quantity its signature is plotted against, with
      ``regressor_label``.
    """

    level: str
    stage: str
    fit: Callable
    apply: Callable
    known: Callable
    unseen: Callable
    combine: dict[str, str] = field(default_factory=dict)
    cascade: bool = False
    regressor: Callable | None = None
    regressor_label: str = ""


#: DIAGNOSIS.md's effect names -> the registered classes that model them, in registration order
EFFECTS: dict[str, type[Effect]] = {}


def register(cls: type[Effect]) -> type[Effect]:
    """Class decorator: the effect joins :data:`EFFECTS` under its ``name`` (the command line's
    ``--effect``, the mystery plant, the diagnosis's candidates and coverage read that registry)."""
    if cls.name in EFFECTS and EFFECTS[cls.name] is not cls:
        raise ValueError(f"effect {cls.name!r} is registered twice ({EFFECTS[cls.name].__module__}, {cls.__module__})")
    EFFECTS[cls.name] = cls
    return cls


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
