"""The candidate effects of DIAGNOSIS.md, each a few-parameter correction of the level it acts on.

Every candidate is fitted on the fitted part of the runs (per joint where the effect is a
joint's own) *on top of the bundle's base model* (:attr:`Bundle.model`: the nominal model,
the known effects and the effects already chosen, see :mod:`lab.diagnosis.model`) and
returns its prediction errors on every window or sample, with its fitted parameters applied
on every joint; :mod:`lab.diagnosis.core` then tests and scores them on the held-out part
against the base model's errors.

Chamber level (H-step simulation of :mod:`lab.diagnosis.chamber`):

- ``valve_dynamics``: a second-order spool lag (damping 0.707) on the command, its natural
  frequency searched per joint;
- ``delay``: a transport delay of the command, searched per joint;
- ``flow_saturation``: the flow stops growing beyond +-i_sat, searched per joint;
- ``heat_transfer``: a film coefficient h per joint, the chamber air temperature integrated
  along the run (MODEL.md §2.2(b)), which also makes the exhaust carry the air's enthalpy;
- ``leakage``: cross-piston C_LP (P_a - P_b) and seal C_LC (P - P_atm) mass flows, linear
  least squares (non-negative) per joint;
- ``supply_pressure_drop``: the measured ``ps`` column in place of the sidecar's constant
  supply (no parameter), or, without the column, a 1 L supply volume fed by a regulator of
  searched conductance (MODEL.md §7.4).

Rigid-body level: ``friction`` tau_C s + b qd per joint (non-negative least squares), with
s either a smoothed Coulomb law tanh(qd/eps) or the Dahl state of :func:`dahl_state` (a
LuGre-like presliding spring), the law and its one shape parameter picked from short lists,
and
``payload``, a point mass m at the tip (its gravity and inertia, least squares).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import nnls

from lab.diagnosis.bundle import CHAMBER_JOINT, Bundle, ChamberResult, heat_extra
from lab.diagnosis.model import WHOLE_ARM, Model, Term

VALVE_GRID_HZ = (6.0, 10.0, 15.0, 22.0, 33.0, 50.0, 75.0, 110.0, 170.0, 260.0)
DELAY_GRID_S = (0.0005, 0.001, 0.0015, 0.0025, 0.004, 0.006, 0.009, 0.014, 0.02, 0.03)
SATURATION_GRID_MA = (1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5, 8.5, 9.5)
FILM_GRID = (2.0, 4.0, 8.0, 15.0, 30.0, 60.0, 120.0, 250.0)
CONDUCTANCE_GRID = (3e-8, 6e-8, 1.2e-7, 2.5e-7, 5e-7, 1e-6, 2e-6, 4e-6)
FRICTION_SMOOTHING_RAD_S = (0.003, 0.01, 0.03, 0.1)  #: Coulomb law tanh(qd / eps)
FRICTION_KAPPA_PER_RAD = (20.0, 60.0, 200.0, 600.0)  #: Dahl law, 1 / presliding travel
LEAK_REF = 5e-12  #: coefficient at which the leak regressors are simulated [kg/(s Pa)]


@dataclass
class Candidate:
    """One fitted candidate: its term (``term.params`` maps a joint index, 0-based, or -1 for
    an effect of the whole arm, to its parameters) and the base model with it on every
    joint it fits; errors hold every joint corrected."""

    term: Term
    level: str  #: "chamber" or "rigid"
    per_joint: bool
    model: Model  #: the base model plus this term
    chamber: ChamberResult | None = None
    rigid_errors: list[np.ndarray] | None = None
    curve: dict = field(default_factory=dict)  #: for the report: parameter grid and fit cost per joint

    @property
    def effect(self) -> str:
        return self.term.effect

    @property
    def params(self) -> dict:
        return self.term.params


# --------------------------------------------------------------------------- chamber


def _inputs(bundle: Bundle, model: Model) -> list[dict]:
    return [model.chamber_inputs(bundle, n) for n in range(len(bundle.runs))]


def _fit_cost(bundle: Bundle, sse: list[np.ndarray]) -> np.ndarray:
    """(3,) sum of squared fit-part errors of each joint's two chambers (scaled)."""
    out = np.zeros(3)
    for c, e in zip(bundle.chambers, sse):
        sq = np.sum(e[c.fit], axis=0)
        out += sq[:3] + sq[3:]
    return out / bundle.chamber_scale**2


def _grid_search(bundle: Bundle, name: str, grid, term, log: bool = True) -> tuple[np.ndarray, dict]:
    """Per-joint 1-D search of ``term(theta)`` (theta (3,), nan: no effect on that joint) on
    top of the base model: the grid, then a parabola through the best point and its two
    neighbours (in log of the parameter). Returns (best parameter per joint, the report
    curve). A joint whose best cost is not below the base model's gets nan."""
    grid = np.asarray(grid, dtype=float)
    base = _fit_cost(bundle, bundle.base.sse)

    def cost(theta):
        return _fit_cost(bundle, bundle.chamber_sse(_inputs(bundle, bundle.model.plus(term(theta)))))

    costs = np.array([cost(np.full(3, g)) for g in grid])
    x = np.log(grid) if log else grid
    best = np.argmin(costs, axis=0)
    theta = grid[best].copy()
    for j in range(3):
        b = best[j]
        if 0 < b < len(grid) - 1:
            y0, y1, y2 = costs[b - 1, j], costs[b, j], costs[b + 1, j]
            den = y0 - 2.0 * y1 + y2
            if den > 0:
                step = 0.5 * (y0 - y2) / den
                xb = x[b] + step * (x[b + 1] - x[b])
                theta[j] = float(np.exp(xb) if log else xb)
    refined = cost(theta)
    coarse = costs[best, np.arange(3)]
    use_refined = refined <= coarse
    theta = np.where(use_refined, theta, grid[best])
    best_cost = np.where(use_refined, refined, coarse)
    theta = np.where(best_cost < base, theta, np.nan)
    curve = {"param": name, "grid": grid.tolist(), "cost": costs.T.tolist(), "nominal": base.tolist()}
    return theta, curve


def _per_joint_term(effect: str, key: str):
    def term(theta) -> Term:
        return Term(effect, {j: {key: float(theta[j])} for j in range(3) if np.isfinite(theta[j])})

    return term


def _chamber_candidate(bundle: Bundle, term: Term, per_joint: bool = True, curve: dict | None = None) -> Candidate:
    model = bundle.model.plus(term)
    result = bundle.chamber_result(_inputs(bundle, model))
    return Candidate(term, "chamber", per_joint, model, chamber=result, curve=curve or {})


def _searched(bundle: Bundle, effect: str, key: str, grid, log: bool = True, keep=None) -> Candidate:
    make = _per_joint_term(effect, key)
    theta, curve = _grid_search(bundle, key, grid, make, log)
    if keep is not None:
        theta = np.where(keep(theta), theta, np.nan)
    return _chamber_candidate(bundle, make(theta), curve=curve)


def valve_dynamics(bundle: Bundle) -> Candidate:
    return _searched(bundle, "valve_dynamics", "bandwidth_hz", VALVE_GRID_HZ)


def delay(bundle: Bundle) -> Candidate:
    return _searched(bundle, "delay", "delay_s", DELAY_GRID_S)


def flow_saturation(bundle: Bundle) -> Candidate:
    peak = np.max([np.max(np.abs(c.i), axis=0) for c in bundle.chambers], axis=0)
    # a limit the current never reached is no effect
    return _searched(bundle, "flow_saturation", "i_sat_ma", SATURATION_GRID_MA, log=False, keep=lambda th: th < peak)


def heat_transfer(bundle: Bundle) -> Candidate:
    # the grid's temperatures in one pass per run (every film at once), into the bundle's cache
    for n, c in enumerate(bundle.chambers):
        u = bundle.valve_flows(n)
        temps = c.temperatures(np.asarray(FILM_GRID), u)
        for k, h in enumerate(FILM_GRID):
            key = (n, (float(h),) * 3)
            if key not in bundle._heat:
                bundle._heat[key] = heat_extra(c, u, np.full(6, h), temps[:, :, k])
    return _searched(bundle, "heat_transfer", "film_w_m2_k", FILM_GRID)


def leakage(bundle: Bundle) -> Candidate:
    ones, zeros = np.full(3, LEAK_REF), np.zeros(3)
    reg = []
    for cr, at in ((ones, zeros), (zeros, ones)):
        ref = Term("leakage", {j: {"cross_coeff_kg_s_pa": cr[j], "atm_coeff_kg_s_pa": at[j]} for j in range(3)})
        errs = bundle.chamber_errors(_inputs(bundle, bundle.model.plus(ref)))
        reg.append([(e0 - e1) / LEAK_REF for e0, e1 in zip(bundle.base_errors, errs)])
    coef = np.zeros((3, 2))
    for j in range(3):
        cols = CHAMBER_JOINT == j
        x_rows, y_rows = [], []
        for n, c in enumerate(bundle.chambers):
            y_rows.append(bundle.base_errors[n][c.fit][:, cols].ravel())
            x_rows.append(np.column_stack([reg[k][n][c.fit][:, cols].ravel() for k in range(2)]))
        x, y = np.vstack(x_rows), np.concatenate(y_rows)
        if len(y) and np.any(x):
            scale = np.maximum(np.sqrt(np.mean(x**2, axis=0)), 1e-30)
            sol, _ = nnls(x / scale, y)
            coef[j] = sol / scale
    term = Term(
        "leakage",
        {
            j: {"cross_coeff_kg_s_pa": float(coef[j, 0]), "atm_coeff_kg_s_pa": float(coef[j, 1])}
            for j in range(3)
            if coef[j].any()
        },
    )
    return _chamber_candidate(bundle, term)


def supply_pressure_drop(bundle: Bundle) -> Candidate:
    measured = [c.ps_meas for c in bundle.chambers]
    if all(m is not None for m in measured):
        drops = np.concatenate([c.ps_nom - m for c, m in zip(bundle.chambers, measured)])
        params = {"source": "measured ps", "mean_drop_pa": float(np.mean(drops)), "max_drop_pa": float(np.max(drops))}
        return _chamber_candidate(bundle, Term("supply_pressure_drop", {WHOLE_ARM: params}), per_joint=False)
    for n in range(len(bundle.runs)):  # every conductance in one pass per run, into the bundle's cache
        paths = bundle.supply_paths(n, CONDUCTANCE_GRID)
        for k, g in enumerate(CONDUCTANCE_GRID):
            bundle._supply.setdefault((n, float(g), 1.0e-3, 0.02), paths[:, k])

    def term(g: float) -> Term:
        return Term(
            "supply_pressure_drop", {WHOLE_ARM: {"source": "fitted supply volume", "volume_m3": 1.0e-3, "conductance_kg_s_pa": g}}
        )

    costs = np.array(
        [_fit_cost(bundle, bundle.chamber_sse(_inputs(bundle, bundle.model.plus(term(g))))).sum() for g in CONDUCTANCE_GRID]
    )
    best = term(CONDUCTANCE_GRID[int(np.argmin(costs))])
    curve = {"param": "conductance_kg_s_pa", "grid": list(CONDUCTANCE_GRID), "cost": [costs.tolist()] * 3}
    return _chamber_candidate(bundle, best, per_joint=False, curve=curve)


# --------------------------------------------------------------------------- rigid body


def _friction_shapes(g, j: int) -> list[tuple[dict, np.ndarray]]:
    """The unit friction laws tried on joint index ``j``: (description, (n,) shape) pairs."""
    qd = g.qd[:, j]
    out = [({"law": "coulomb", "smoothing_rad_s": eps}, np.tanh(qd / eps)) for eps in FRICTION_SMOOTHING_RAD_S]
    out += [({"law": "dahl", "presliding_rad": 1.0 / kappa}, g.dahl(j, kappa)) for kappa in FRICTION_KAPPA_PER_RAD]
    return out


def _rigid_candidate(bundle: Bundle, term: Term, per_joint: bool) -> Candidate:
    model = bundle.model.plus(term)
    return Candidate(term, "rigid", per_joint, model, rigid_errors=model.rigid_errors(bundle))


def friction(bundle: Bundle) -> Candidate:
    params: dict[int, dict] = {}
    for j in range(3):
        users = [(n, g) for n, g in enumerate(bundle.rigids) if g.usable and j in g.free]
        if not users:
            continue
        shapes = {n: _friction_shapes(g, j) for n, g in users}
        best = None
        for m in range(len(shapes[users[0][0]])):
            x = np.vstack([np.column_stack([shapes[n][m][1][g.fit], g.qd[g.fit, j]]) for n, g in users])
            y = np.concatenate([bundle.base_rigid[n][g.fit, j] for n, g in users])
            scale = np.maximum(np.sqrt(np.mean(x**2, axis=0)), 1e-12)
            sol, res = nnls(x / scale, y)
            if best is None or res < best[0]:
                best = (res, m, sol / scale)
        if not best[2].any():
            continue
        _, m, (tc, b) = best
        params[j] = {"coulomb_nm": float(tc), "viscous_nm_s": float(b), **shapes[users[0][0]][m][0]}
    return _rigid_candidate(bundle, Term("friction", params), per_joint=True)


def payload(bundle: Bundle) -> Candidate:
    xs, ys = [], []
    for g, e in zip(bundle.rigids, bundle.base_rigid):
        if not g.usable:
            continue
        rows = g.fit
        xs.append(g.payload[rows][:, g.free].ravel())
        ys.append(e[rows][:, g.free].ravel())
    mass = 0.0
    if xs:
        x, y = np.concatenate(xs), np.concatenate(ys)
        mass = max(float(np.dot(x, y) / np.dot(x, x)), 0.0) if np.dot(x, x) > 0 else 0.0
    return _rigid_candidate(bundle, Term("payload", {WHOLE_ARM: {"mass_kg": mass}} if mass > 0 else {}), per_joint=False)


CHAMBER_CANDIDATES = (valve_dynamics, delay, flow_saturation, heat_transfer, leakage, supply_pressure_drop)
RIGID_CANDIDATES = (friction, payload)
