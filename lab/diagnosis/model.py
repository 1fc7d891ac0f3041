"""The model a diagnosis judges the runs against: the paper's nominal model plus effects.

A :class:`Model` is a tuple of :class:`Term` s, each an effect of DIAGNOSIS.md with its
parameters per joint. It starts as the nominal model with the effects the user says are
known (``--known``, :func:`known_terms`: the baseline), and the forward selection of
:mod:`lab.diagnosis.core` adds the effects the data need, one term at a time. A model tells

- the chamber level what to simulate (:meth:`Model.chamber_inputs`): the current the valve
  acts on (the command delayed, through a spool lag, clipped at a flow saturation or a
  driver limit, in the plant's order), the supply pressure and extra enthalpy flows (leaks,
  heat exchange with the walls);
- the rigid-body level which torques to add to the inverse dynamics
  (:meth:`Model.rigid_errors`): friction and a payload.

What each effect does at its level is its own file's (``lab/sim/effects/``, its
``diagnosis``: the stage it acts at and how, how terms compose, how to fit it); the model
applies the registered effects' terms stage by stage in the plant's order. Terms of one effect
compose as the effect says: delays and leaks add, saturations take the lowest limit, friction
and payload torques add, a spool lag follows an earlier one (a cascade, as in the plant); a
later film coefficient or supply replaces an earlier one on the joints it names.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.params import RobotParams
from lab.sim.effects import EFFECTS

#: a known-only name: the valve driver clips the command at +-current_limit_ma (below 10 mA)
DRIVER_LIMIT = "driver_limit"
WHOLE_ARM = -1  #: the joint key of an effect of the whole arm


class KnownEffectError(ValueError):
    """A ``--known`` specification that cannot be used (one line naming it)."""


@dataclass(frozen=True)
class Term:
    """One effect in a model: ``params`` maps a joint index (0-based; -1 for the whole arm)
    to that joint's parameters (diagnosis.json's names)."""

    effect: str
    params: dict
    known: bool = False
    spec: str = ""  #: a known term's ``--known`` text

    def on(self, joints) -> Term:
        """The same term on ``joints`` (0-based) only; an effect of the whole arm is kept whole."""
        if WHOLE_ARM in self.params:
            return self
        return Term(self.effect, {j: p for j, p in self.params.items() if j in joints}, self.known, self.spec)

    @property
    def joints(self) -> list[int]:
        return sorted(j for j in self.params if j != WHOLE_ARM)


@dataclass(frozen=True)
class Model:
    terms: tuple[Term, ...] = ()

    def plus(self, term: Term) -> Model:
        return Model(self.terms + (term,))

    def without(self, term: Term) -> Model:
        return Model(tuple(t for t in self.terms if t is not term))

    def replaced(self, old: Term, new: Term) -> Model:
        return Model(tuple(new if t is old else t for t in self.terms))

    @property
    def known(self) -> tuple[Term, ...]:
        return tuple(t for t in self.terms if t.known)

    @property
    def added(self) -> tuple[Term, ...]:
        return tuple(t for t in self.terms if not t.known)

    def joint_params(self, effect: str, terms: tuple[Term, ...] | None = None) -> dict[str, np.ndarray]:
        """{parameter: (3,) per joint} of the model's terms of ``effect`` (or of ``terms``; nan
        on joints it does not act on), composed as the effect's ``diagnosis.combine`` says (the
        later replaces by default); a whole-arm term's value is every joint's."""
        rules = EFFECTS[effect].diagnosis.combine if effect in EFFECTS else {}
        out: dict[str, np.ndarray] = {}
        for t in self.terms if terms is None else terms:
            if t.effect != effect:
                continue
            for j, p in t.params.items():
                for key, value in p.items():
                    if not isinstance(value, (int, float)):
                        continue
                    arr = out.setdefault(key, np.full(3, np.nan))
                    for jj in range(3) if j == WHOLE_ARM else [j]:
                        old, rule = arr[jj], rules.get(key)
                        if np.isnan(old) or rule is None:
                            arr[jj] = value
                        else:
                            arr[jj] = old + value if rule == "add" else min(old, value)
        return out

    def _present(self, stage: str) -> list:
        """The registered effects of ``stage`` with terms in the model, in the plant's order."""
        names = {t.effect for t in self.terms if t.params}
        found = [c for n, c in EFFECTS.items() if n in names and c.diagnosis is not None and c.diagnosis.stage == stage]
        return sorted(found, key=lambda c: c.order)

    # ------------------------------------------------------------------ chamber level
    def current(self, c) -> np.ndarray | None:
        """(n, 3) the current the valve acts on, or None for the logged command: the driver's
        limit, then each current-stage effect on what the previous one left (the plant's order)."""
        i = c.i
        limit = self.joint_params(DRIVER_LIMIT).get("current_limit_ma")
        if limit is not None:
            top = np.where(np.isnan(limit), np.inf, limit)
            i = np.clip(i, -top, top)
        for cls in self._present("current"):
            terms = [t for t in self.terms if t.effect == cls.name and t.params]
            # a cascading effect's terms act one after the other (a lag on top of a known spool)
            for group in [(t,) for t in terms] if cls.diagnosis.cascade else [tuple(terms)]:
                i = cls.diagnosis.apply(i, self.joint_params(cls.name, group), c)
        return None if i is c.i else i

    def chamber_inputs(self, bundle, n: int) -> dict:
        """The simulator inputs of run ``n`` (``i_v``, ``ps``, ``u_extra``); {} for the nominal."""
        c = bundle.chambers[n]
        out = {}
        i_v = self.current(c)
        if i_v is not None:
            out["i_v"] = i_v
        u = None
        for cls in self._present("flows"):
            extra = cls.diagnosis.apply(bundle, n, self.joint_params(cls.name))
            if extra is not None:
                u = extra if u is None else u + extra
        if u is not None:
            out["u_extra"] = u
        for cls in self._present("supply"):  # a later supply replaces an earlier one
            p = [t for t in self.terms if t.effect == cls.name and t.params][-1].params[WHOLE_ARM]
            out["ps"] = cls.diagnosis.apply(bundle, n, p)
        return out

    # ------------------------------------------------------------------ rigid level
    def rigid_torques(self, g) -> np.ndarray:
        """(n, 3) torque the model's rigid-body effects (friction, payload) add to the inverse dynamics [N m]."""
        out = np.zeros((g.run.n, 3))
        for t in self.terms:
            d = EFFECTS[t.effect].diagnosis if t.effect in EFFECTS else None
            if d is not None and d.stage == "torques" and t.params:
                out += d.apply(g, t.params)
        return out

    def rigid_errors(self, bundle) -> list[np.ndarray]:
        return [g.err - self.rigid_torques(g) if g.usable else g.err for g in bundle.rigids]

    # ------------------------------------------------------------------ the document
    def describe(self) -> list[dict]:
        return [
            {
                "effect": t.effect,
                "joints": [j + 1 for j in t.joints],
                "params": params_json(t),
                **({"spec": t.spec} if t.spec else {}),
            }
            for t in self.terms
        ]


def params_json(term: Term) -> dict:
    """A term's parameters as diagnosis.json gives them: flat for one joint or the whole arm,
    ``{name: {joint: value}}`` for several."""
    if WHOLE_ARM in term.params:
        return dict(term.params[WHOLE_ARM])
    js = term.joints
    if len(js) == 1:
        return dict(term.params[js[0]])
    keys = sorted({k for j in js for k in term.params[j]})
    return {k: {str(j + 1): term.params[j][k] for j in js if k in term.params[j]} for k in keys}


def _effect_term(eff, spec: str) -> Term:
    """The term of a plant effect object (lab.sim.effects) with its exact parameters (its
    file's ``diagnosis.known``)."""
    d = type(eff).diagnosis
    if d is None:
        raise KnownEffectError(f"--known {spec}: {eff.name} cannot be a known effect")
    try:
        params = d.known(eff, spec)
    except ValueError as e:
        raise KnownEffectError(str(e)) from None
    return Term(eff.name, params, known=True, spec=spec)


def known_terms(specs, params: RobotParams) -> list[Term]:
    """Terms of the ``--known`` specifications: ``EFFECT[:key=value,...]`` as ``simulate
    --effect`` takes them (lab.sim.effects.parse_effect), or ``driver_limit:current_limit_ma=X``
    for a valve driver that clips the command at +-X mA. KnownEffectError names a bad one."""
    from lab.sim.effects import parse_effect

    out = []
    for spec in specs:
        spec = str(spec).strip()
        name, _, rest = spec.partition(":")
        if name.strip() == DRIVER_LIMIT:
            key, eq, value = rest.partition("=")
            try:
                limit = float(value)
            except ValueError:
                limit = float("nan")
            if key.strip() != "current_limit_ma" or not eq or not (0.0 < limit <= 10.0):
                raise KnownEffectError(f"--known {spec}: expected driver_limit:current_limit_ma=X with X in (0, 10] mA")
            out.append(Term(DRIVER_LIMIT, {j: {"current_limit_ma": limit} for j in range(3)}, known=True, spec=spec))
            continue
        try:
            eff = parse_effect(spec, params)
        except ValueError as e:
            raise KnownEffectError(str(e).replace("--effect", "--known", 1)) from None
        out.append(_effect_term(eff, spec))
    return out


def plant_known(valve_dynamics: bool = True, friction: bool = True, current_limit_ma: float = 10.0) -> list[str]:
    """The ``known`` specifications of a plant built from PlantSettings' switches (the bench
    plant by default): the datasheet's spool, MODEL.md §7.1's seal friction, and a driver limit
    below the valve's 10 mA."""
    out = (["valve_dynamics"] if valve_dynamics else []) + (["friction"] if friction else [])
    if current_limit_ma < 10.0:
        out.append(f"{DRIVER_LIMIT}:current_limit_ma={current_limit_ma:g}")
    return out
