"""The candidate effects of DIAGNOSIS.md, each a few-parameter correction of the level it acts on.

Every registered effect with a ``diagnosis`` (lab/sim/effects/, one file each) is a
candidate: its ``fit(tools, bundle)`` is called with this module as ``tools`` and fits it on
the fitted part of the runs (per joint where the effect is a joint's own) *on top of the
bundle's base model* (:attr:`Bundle.model`: the nominal model, the known effects and the
effects already chosen, see :mod:`lab.diagnosis.model`); it returns a :class:`Candidate`
with its prediction errors on every window or sample, its fitted parameters applied on every
joint; :mod:`lab.diagnosis.core` then tests and scores them on the held-out part against the
base model's errors. The fitting tools here: :func:`searched` (a per-joint 1-D grid search
with a parabolic refinement), :func:`chamber_candidate` and :func:`rigid_candidate` (a term's
errors at its level), :func:`fit_cost`, :func:`inputs`, and the names an effect's fit builds
with (:class:`Term`, ``WHOLE_ARM``, ``CHAMBER_JOINT``, :func:`heat_extra`).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np

from lab.diagnosis.bundle import CHAMBER_JOINT, Bundle, ChamberResult, heat_extra
from lab.diagnosis.model import WHOLE_ARM, Model, Term
from lab.sim.effects import EFFECTS

__all__ = ["CHAMBER_JOINT", "WHOLE_ARM", "Candidate", "Term", "heat_extra", "candidates", "fit"]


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


def inputs(bundle: Bundle, model: Model) -> list[dict]:
    return [model.chamber_inputs(bundle, n) for n in range(len(bundle.runs))]


def fit_cost(bundle: Bundle, sse: list[np.ndarray]) -> np.ndarray:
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
    base = fit_cost(bundle, bundle.base.sse)

    def cost(theta):
        return fit_cost(bundle, bundle.chamber_sse(inputs(bundle, bundle.model.plus(term(theta)))))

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


def chamber_candidate(bundle: Bundle, term: Term, per_joint: bool = True, curve: dict | None = None) -> Candidate:
    model = bundle.model.plus(term)
    result = bundle.chamber_result(inputs(bundle, model))
    return Candidate(term, "chamber", per_joint, model, chamber=result, curve=curve or {})


def searched(bundle: Bundle, effect: str, key: str, grid, log: bool = True, keep=None) -> Candidate:
    make = _per_joint_term(effect, key)
    theta, curve = _grid_search(bundle, key, grid, make, log)
    if keep is not None:
        theta = np.where(keep(theta), theta, np.nan)
    return chamber_candidate(bundle, make(theta), curve=curve)


# --------------------------------------------------------------------------- rigid body


def rigid_candidate(bundle: Bundle, term: Term, per_joint: bool) -> Candidate:
    model = bundle.model.plus(term)
    return Candidate(term, "rigid", per_joint, model, rigid_errors=model.rigid_errors(bundle))


def candidates(rigid: bool = True) -> list[str]:
    """The registered effects the diagnosis fits (chamber level first; the rigid-body level's
    only when ``rigid``: some run moves a joint)."""
    found = [(n, c.diagnosis) for n, c in EFFECTS.items() if c.diagnosis is not None]
    return [n for n, d in found if d.level == "chamber"] + ([n for n, d in found if d.level == "rigid"] if rigid else [])


def fit(bundle: Bundle, effect: str) -> Candidate:
    """The candidate ``effect`` fitted on top of the bundle's base model (its file's ``fit``)."""
    return EFFECTS[effect].diagnosis.fit(sys.modules[__name__], bundle)
