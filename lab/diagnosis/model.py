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

Terms of one effect compose as the physics does: delays and leaks add, saturations take the
lowest limit, friction and payload torques add; a later spool lag, film coefficient or supply
replaces an earlier one on the joints it names.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.diagnosis import transforms
from lab.model.friction import stribeck_friction
from lab.params import RobotParams

CHAMBER_EFFECTS = ("valve_dynamics", "delay", "flow_saturation", "heat_transfer", "leakage", "supply_pressure_drop")
RIGID_EFFECTS = ("friction", "payload")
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

    def _per_joint(self, effect: str, key: str, default: float, combine) -> np.ndarray | None:
        out, hit = np.full(3, default), False
        for t in self.terms:
            if t.effect != effect:
                continue
            for j, p in t.params.items():
                if key in p:
                    js = range(3) if j == WHOLE_ARM else [j]
                    for jj in js:
                        out[jj] = combine(out[jj], float(p[key]))
                    hit = True
        return out if hit else None

    # ------------------------------------------------------------------ chamber level
    def current(self, c) -> np.ndarray | None:
        """(n, 3) the current the valve acts on, or None for the logged command."""
        i, changed = c.i, False
        delay = self._per_joint("delay", "delay_s", 0.0, lambda a, b: a + b)
        if delay is not None and np.any(delay > 0):
            i, changed = transforms.delayed(i, delay, c.dt), True
        hz = self._per_joint("valve_dynamics", "bandwidth_hz", np.inf, lambda a, b: b)
        if hz is not None and np.any(np.isfinite(hz)):
            zeta = self._per_joint("valve_dynamics", "damping", transforms.DAMPING, lambda a, b: b)
            zeta = np.full(3, transforms.DAMPING) if zeta is None else zeta
            i, changed = transforms.spool_lag(i, hz, c.dt, float(c.valves.i_max[0]), zeta), True
        top = np.full(3, np.inf)
        for effect, key in (("flow_saturation", "i_sat_ma"), (DRIVER_LIMIT, "current_limit_ma")):
            lim = self._per_joint(effect, key, np.inf, min)
            if lim is not None:
                top = np.minimum(top, lim)
        if np.any(np.isfinite(top)):
            i, changed = transforms.saturated(i, np.where(np.isfinite(top), top, 1e9)), True
        return i if changed else None

    def chamber_inputs(self, bundle, n: int) -> dict:
        """The simulator inputs of run ``n`` (``i_v``, ``ps``, ``u_extra``); {} for the nominal."""
        c = bundle.chambers[n]
        out = {}
        i_v = self.current(c)
        if i_v is not None:
            out["i_v"] = i_v
        u = None
        cross = self._per_joint("leakage", "cross_coeff_kg_s_pa", 0.0, lambda a, b: a + b)
        atm = self._per_joint("leakage", "atm_coeff_kg_s_pa", 0.0, lambda a, b: a + b)
        if cross is not None or atm is not None:
            u = leak_flows(c, np.zeros(3) if cross is None else cross, np.zeros(3) if atm is None else atm)
        film = self._per_joint("heat_transfer", "film_w_m2_k", 0.0, lambda a, b: b)
        if film is not None and np.any(film > 0):
            h = bundle.heat_flows(n, film)
            u = h if u is None else u + h
        if u is not None:
            out["u_extra"] = u
        supply = [t for t in self.terms if t.effect == "supply_pressure_drop" and t.params]
        if supply:
            p = supply[-1].params[WHOLE_ARM]
            out["ps"] = bundle.supply_path(n, p)
        return out

    # ------------------------------------------------------------------ rigid level
    def rigid_torques(self, g) -> np.ndarray:
        """(n, 3) torque the model's friction and payload add to the inverse dynamics [N m]."""
        out = np.zeros((g.run.n, 3))
        for t in self.terms:
            if t.effect == "payload" and WHOLE_ARM in t.params:
                out += float(t.params[WHOLE_ARM]["mass_kg"]) * g.payload
            elif t.effect == "friction":
                for j, p in t.params.items():
                    out[:, j] += friction_torque(g, j, p)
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


def leak_flows(c, cross, atm) -> np.ndarray:
    """(n, 6) linear leak enthalpy flows [W] for per-joint coefficients (3,) [kg/(s Pa)]:
    cross-piston C_LP (P_a - P_b) and seal C_LC (P - P_atm)."""
    pa, pb = c.p_est[:, :3], c.p_est[:, 3:]
    m_cross = cross * (pa - pb)
    ua = -m_cross - atm * (pa - c.p_atm)
    ub = m_cross - atm * (pb - c.p_atm)
    return c.cp_ts * np.hstack([ua, ub])


def friction_torque(g, j: int, p: dict) -> np.ndarray:
    """(n,) friction torque of joint index ``j`` under the law of ``p`` along the measured speed."""
    qd = g.qd[:, j]
    law = p.get("law")
    if law == "stribeck":
        return stribeck_friction(
            qd,
            p["coulomb_nm"],
            p["static_nm"],
            p["stribeck_rad_s"],
            p["viscous_nm_s"],
            p["smoothing_rad_s"],
            p["load_coeff"],
            g.tau[:, j],
        )
    if law == "dahl":
        shape = g.dahl(j, 1.0 / p["presliding_rad"])
    else:
        shape = np.tanh(qd / p["smoothing_rad_s"])
    return p["coulomb_nm"] * shape + p["viscous_nm_s"] * qd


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
    """The term of a plant effect object (lab.sim.effects) with its exact parameters."""
    name = eff.name
    js = [j - 1 for j in getattr(eff, "joints", ())]
    if name == "friction":
        params = {
            j: {
                "law": "stribeck",
                "coulomb_nm": eff.coulomb_nm[j],
                "static_nm": eff.static_nm[j],
                "stribeck_rad_s": eff.stribeck_rad_s[j],
                "viscous_nm_s": eff.viscous_nm_s[j],
                "smoothing_rad_s": eff.smoothing_rad_s,
                "load_coeff": eff.load_coeff[j],
            }
            for j in js
        }
    elif name == "valve_dynamics":
        params = {j: {"bandwidth_hz": eff.natural_hz, "damping": eff.damping} for j in js}
    elif name == "delay":
        params = {j: {"delay_s": eff.delay_s} for j in js}
    elif name == "flow_saturation":
        params = {j: {"i_sat_ma": eff.i_sat_ma[j]} for j in js}
    elif name == "leakage":
        if eff.law != "linear":
            raise KnownEffectError(f"--known {spec}: only the linear leak law can be a known effect, got law={eff.law}")
        params = {j: {"cross_coeff_kg_s_pa": eff.cross_coeff[j], "atm_coeff_kg_s_pa": eff.atm_coeff[j]} for j in js}
    elif name == "heat_transfer":
        if eff.wall_temperature_k is not None:
            raise KnownEffectError(f"--known {spec}: a known heat transfer takes walls at the supply temperature")
        film = eff.film_w_m2_k if isinstance(eff.film_w_m2_k, tuple) else (eff.film_w_m2_k,) * 3
        params = {j: {"film_w_m2_k": float(film[j])} for j in js}
    elif name == "supply_pressure_drop":
        if eff.p_set_pa is not None:
            raise KnownEffectError(f"--known {spec}: a known supply drop regulates to the run's supply_pressure_pa")
        params = {
            WHOLE_ARM: {
                "source": "known supply volume",
                "volume_m3": eff.volume_m3,
                "conductance_kg_s_pa": eff.conductance_kg_s_pa,
                "max_flow_kg_s": eff.max_flow_kg_s,
            }
        }
    elif name == "payload":
        params = {WHOLE_ARM: {"mass_kg": eff.mass_kg}}
    else:  # pragma: no cover - every DIAGNOSIS.md effect is handled above
        raise KnownEffectError(f"--known {spec}: {name} cannot be a known effect")
    return Term(name, params, known=True, spec=spec)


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
