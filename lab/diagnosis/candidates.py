"""The candidate effects of DIAGNOSIS.md, each a few-parameter correction of the level it acts on.

Every candidate is fitted on the fitted part of the runs (per joint where the effect is a
joint's own) and returns its prediction errors on every window or sample, with its fitted
parameters applied on every joint; :mod:`lab.diagnosis.core` then tests and scores them on
the held-out part.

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

from lab.diagnosis import transforms
from lab.diagnosis.bundle import CHAMBER_JOINT, Bundle, ChamberResult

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
    """One fitted candidate. ``params`` maps a joint index (0-based; -1 for an effect of the
    whole arm) to its parameters; errors hold every joint corrected."""

    effect: str
    level: str  #: "chamber" or "rigid"
    per_joint: bool
    params: dict[int, dict]
    chamber: ChamberResult | None = None
    rigid_errors: list[np.ndarray] | None = None
    curve: dict = field(default_factory=dict)  #: for the report: parameter grid and fit cost per joint
    inputs: object = None  #: chamber candidates: (run index, level) -> the simulator inputs of the fit


# --------------------------------------------------------------------------- chamber


def _chamber_sse(bundle: Bundle, inputs) -> list[np.ndarray]:
    return bundle.chamber_sse([inputs(n, c) for n, c in enumerate(bundle.chambers)])


def _fit_cost(bundle: Bundle, sse: list[np.ndarray]) -> np.ndarray:
    """(3,) sum of squared fit-part errors of each joint's two chambers (scaled)."""
    out = np.zeros(3)
    for c, e in zip(bundle.chambers, sse):
        sq = np.sum(e[c.fit], axis=0)
        out += sq[:3] + sq[3:]
    return out / bundle.chamber_scale**2


def _grid_search(bundle: Bundle, name: str, grid, inputs, log: bool = True) -> tuple[np.ndarray, np.ndarray, dict]:
    """Per-joint 1-D search: the grid, then a parabola through the best point and its two
    neighbours (in log of the parameter). Returns (best parameter per joint, its fit cost,
    the report curve). A joint whose best cost is not below the nominal one gets nan."""
    grid = np.asarray(grid, dtype=float)
    nominal = _fit_cost(bundle, bundle.nominal.sse)
    costs = np.array([_fit_cost(bundle, _chamber_sse(bundle, lambda n, c, g=g: inputs(n, c, np.full(3, g)))) for g in grid])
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
    refined = _fit_cost(bundle, _chamber_sse(bundle, lambda n, c: inputs(n, c, theta)))
    coarse = costs[best, np.arange(3)]
    use_refined = refined <= coarse
    theta = np.where(use_refined, theta, grid[best])
    cost = np.where(use_refined, refined, coarse)
    theta = np.where(cost < nominal, theta, np.nan)
    curve = {"param": name, "grid": grid.tolist(), "cost": costs.T.tolist(), "nominal": nominal.tolist()}
    return theta, cost, curve


def _final(bundle: Bundle, theta: np.ndarray, inputs, neutral: float):
    """(ChamberResult, inputs of the fitted model) with ``neutral`` where a joint has no fit."""
    values = np.where(np.isnan(theta), neutral, theta)

    def fitted(n, c):
        return inputs(n, c, values)

    return bundle.chamber_result([fitted(n, c) for n, c in enumerate(bundle.chambers)]), fitted


def _done(bundle: Bundle, theta, inputs, neutral) -> dict:
    result, fitted = _final(bundle, theta, inputs, neutral)
    return {"chamber": result, "inputs": fitted}


def valve_dynamics(bundle: Bundle) -> Candidate:
    def inputs(n, c, theta):
        return {"i_v": transforms.spool_lag(c.i, theta, c.dt, float(c.valves.i_max[0]))}

    theta, _, curve = _grid_search(bundle, "bandwidth_hz", VALVE_GRID_HZ, inputs)
    params = {j: {"bandwidth_hz": float(theta[j])} for j in range(3) if np.isfinite(theta[j])}
    return Candidate("valve_dynamics", "chamber", True, params, **_done(bundle, theta, inputs, np.inf), curve=curve)


def delay(bundle: Bundle) -> Candidate:
    def inputs(n, c, theta):
        return {"i_v": transforms.delayed(c.i, theta, c.dt)}

    theta, _, curve = _grid_search(bundle, "delay_s", DELAY_GRID_S, inputs)
    params = {j: {"delay_s": float(theta[j])} for j in range(3) if np.isfinite(theta[j])}
    return Candidate("delay", "chamber", True, params, **_done(bundle, theta, inputs, 0.0), curve=curve)


def flow_saturation(bundle: Bundle) -> Candidate:
    def inputs(n, c, theta):
        return {"i_v": transforms.saturated(c.i, theta)}

    theta, _, curve = _grid_search(bundle, "i_sat_ma", SATURATION_GRID_MA, inputs, log=False)
    peak = np.max([np.max(np.abs(c.i), axis=0) for c in bundle.chambers], axis=0)
    theta = np.where(theta < peak, theta, np.nan)  # a limit the current never reached is no effect
    params = {j: {"i_sat_ma": float(theta[j])} for j in range(3) if np.isfinite(theta[j])}
    return Candidate("flow_saturation", "chamber", True, params, **_done(bundle, theta, inputs, 1e9), curve=curve)


def heat_transfer(bundle: Bundle) -> Candidate:
    flows = [c.valve_flows() for c in bundle.chambers]
    grid_t = [c.temperatures(FILM_GRID, u) for c, u in zip(bundle.chambers, flows)]
    aw = [c.wetted_area() for c in bundle.chambers]

    def extra(n, c, film6, temp):
        tw = c.run.t_supply_k
        u = flows[n]
        return np.where(u < 0.0, u * (temp / tw - 1.0), 0.0) + film6 * aw[n] * (tw - temp)

    def inputs(n, c, theta):
        film6 = np.concatenate([theta, theta])
        off = np.isnan(film6) | (film6 <= 0.0)  # no heat transfer: the nominal, adiabatic, model
        film6 = np.where(off, 0.0, film6)
        hit = [np.isclose(FILM_GRID, h) for h in film6]
        if all(h.any() or o for h, o in zip(hit, off)):
            temp = np.stack(
                [np.full(c.n, c.run.t_supply_k) if off[col] else grid_t[n][:, col, int(np.argmax(hit[col]))] for col in range(6)],
                axis=1,
            )
        else:
            temp = bundle.chambers[n].temperatures(film6[:, None], flows[n])[:, :, 0]
        return {"u_extra": np.where(off[None, :], 0.0, extra(n, c, film6, temp))}

    theta, _, curve = _grid_search(bundle, "film_w_m2_k", FILM_GRID, inputs)
    params = {j: {"film_w_m2_k": float(theta[j])} for j in range(3) if np.isfinite(theta[j])}
    return Candidate("heat_transfer", "chamber", True, params, **_done(bundle, theta, inputs, np.nan), curve=curve)


def _leak_flows(c, cross, atm) -> np.ndarray:
    """(n, 6) leak enthalpy flows [W] for per-joint coefficients (3,) [kg/(s Pa)]."""
    pa, pb = c.p_est[:, :3], c.p_est[:, 3:]
    m_cross = cross * (pa - pb)
    ua = -m_cross - atm * (pa - c.p_atm)
    ub = m_cross - atm * (pb - c.p_atm)
    return c.cp_ts * np.hstack([ua, ub])


def leakage(bundle: Bundle) -> Candidate:
    ones, zeros = np.full(3, LEAK_REF), np.zeros(3)
    reg = []
    for kind in ("cross", "atm"):
        cr, at = (ones, zeros) if kind == "cross" else (zeros, ones)
        errs = bundle.chamber_errors([{"u_extra": _leak_flows(c, cr, at)} for c in bundle.chambers])
        reg.append([(e0 - e1) / LEAK_REF for e0, e1 in zip(bundle.nominal_errors, errs)])
    coef = np.zeros((3, 2))
    for j in range(3):
        cols = CHAMBER_JOINT == j
        x_rows, y_rows = [], []
        for n, c in enumerate(bundle.chambers):
            y_rows.append(bundle.nominal_errors[n][c.fit][:, cols].ravel())
            x_rows.append(np.column_stack([reg[k][n][c.fit][:, cols].ravel() for k in range(2)]))
        x, y = np.vstack(x_rows), np.concatenate(y_rows)
        if len(y) and np.any(x):
            scale = np.maximum(np.sqrt(np.mean(x**2, axis=0)), 1e-30)
            sol, _ = nnls(x / scale, y)
            coef[j] = sol / scale

    def fitted(n, c):
        return {"u_extra": _leak_flows(c, coef[:, 0], coef[:, 1])}

    result = bundle.chamber_result([fitted(n, c) for n, c in enumerate(bundle.chambers)])
    params = {
        j: {"cross_coeff_kg_s_pa": float(coef[j, 0]), "atm_coeff_kg_s_pa": float(coef[j, 1])} for j in range(3) if coef[j].any()
    }
    return Candidate("leakage", "chamber", True, params, chamber=result, inputs=fitted)


def supply_pressure_drop(bundle: Bundle) -> Candidate:
    measured = [c.ps_meas for c in bundle.chambers]
    if all(m is not None for m in measured):

        def fitted(n, c):
            return {"ps": measured[n]}

        result = bundle.chamber_result([fitted(n, c) for n, c in enumerate(bundle.chambers)])
        drops = np.concatenate([c.ps_nom - m for c, m in zip(bundle.chambers, measured)])
        params = {-1: {"source": "measured ps", "mean_drop_pa": float(np.mean(drops)), "max_drop_pa": float(np.max(drops))}}
        return Candidate("supply_pressure_drop", "chamber", False, params, chamber=result, inputs=fitted)
    air = bundle.params.air
    rt = air.r_gas_j_per_kg_k * air.t_supply_k
    paths = []
    for n, c in enumerate(bundle.chambers):
        if measured[n] is not None:
            paths.append(None)
            continue
        paths.append(
            transforms.supply_pressure(
                c.valves, c.i, c.p_est[:, :3], c.p_est[:, 3:], c.ps_nom, c.p_atm, np.asarray(CONDUCTANCE_GRID), c.dt, c.cp_ts, rt
            )
        )

    def inputs_for(k: int):
        def fitted(n, c):
            return {"ps": measured[n] if paths[n] is None else paths[n][:, k]}

        return fitted

    costs = np.array([_fit_cost(bundle, _chamber_sse(bundle, inputs_for(k))).sum() for k in range(len(CONDUCTANCE_GRID))])
    best = int(np.argmin(costs))
    g = CONDUCTANCE_GRID[best]
    fitted = inputs_for(best)
    result = bundle.chamber_result([fitted(n, c) for n, c in enumerate(bundle.chambers)])
    params = {-1: {"source": "fitted supply volume", "volume_m3": 1.0e-3, "conductance_kg_s_pa": g}}
    curve = {"param": "conductance_kg_s_pa", "grid": list(CONDUCTANCE_GRID), "cost": [costs.tolist()] * 3}
    return Candidate("supply_pressure_drop", "chamber", False, params, chamber=result, curve=curve, inputs=fitted)


# --------------------------------------------------------------------------- rigid body


def dahl_state(qd: np.ndarray, kappa: np.ndarray, dt: float) -> np.ndarray:
    """(n, m) normalised friction state s of the Dahl model along the measured speed ``qd``
    (n,), for each stiffness-to-Coulomb ratio kappa [1/rad] in ``kappa`` (m,):

        ds/dt = kappa (qd - |qd| s),  friction torque = tau_C s + b qd,

    integrated exactly over each row (speed held). s follows sgn(qd) after a travel of about
    1/kappa: large kappa is Coulomb friction, small kappa a presliding spring (LuGre-like)."""
    kappa = np.asarray(kappa, dtype=float)
    out = np.empty((len(qd), len(kappa)))
    state = np.zeros(len(kappa))
    for k in range(len(qd)):
        out[k] = state
        v = qd[k]
        target = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else state)
        state = target + (state - target) * np.exp(-kappa * abs(v) * dt)
    return out


def _friction_shapes(g, j: int) -> list[tuple[dict, np.ndarray]]:
    """The unit friction laws tried on joint index ``j``: (description, (n,) shape) pairs."""
    qd = g.qd[:, j]
    out = [({"law": "coulomb", "smoothing_rad_s": eps}, np.tanh(qd / eps)) for eps in FRICTION_SMOOTHING_RAD_S]
    dahl = dahl_state(qd, np.asarray(FRICTION_KAPPA_PER_RAD), g.run.dt)
    out += [({"law": "dahl", "presliding_rad": 1.0 / kappa}, dahl[:, m]) for m, kappa in enumerate(FRICTION_KAPPA_PER_RAD)]
    return out


def friction(bundle: Bundle) -> Candidate:
    errors = [e.copy() for e in bundle.nominal_rigid]
    params: dict[int, dict] = {}
    for j in range(3):
        users = [(n, g) for n, g in enumerate(bundle.rigids) if g.usable and j in g.free]
        if not users:
            continue
        shapes = {n: _friction_shapes(g, j) for n, g in users}
        best = None
        for m in range(len(shapes[users[0][0]])):
            x = np.vstack([np.column_stack([shapes[n][m][1][g.fit], g.qd[g.fit, j]]) for n, g in users])
            y = np.concatenate([bundle.nominal_rigid[n][g.fit, j] for n, g in users])
            scale = np.maximum(np.sqrt(np.mean(x**2, axis=0)), 1e-12)
            sol, res = nnls(x / scale, y)
            if best is None or res < best[0]:
                best = (res, m, sol / scale)
        if not best[2].any():
            continue
        _, m, (tc, b) = best
        params[j] = {"coulomb_nm": float(tc), "viscous_nm_s": float(b), **shapes[users[0][0]][m][0]}
        for n, g in users:
            errors[n][:, j] -= tc * shapes[n][m][1] + b * g.qd[:, j]
    return Candidate("friction", "rigid", True, params, rigid_errors=errors)


def payload(bundle: Bundle) -> Candidate:
    xs, ys = [], []
    for g, e in zip(bundle.rigids, bundle.nominal_rigid):
        if not g.usable:
            continue
        rows = g.fit
        xs.append(g.payload[rows][:, g.free].ravel())
        ys.append(e[rows][:, g.free].ravel())
    errors = [e.copy() for e in bundle.nominal_rigid]
    if not xs:
        return Candidate("payload", "rigid", False, {}, rigid_errors=errors)
    x, y = np.concatenate(xs), np.concatenate(ys)
    mass = max(float(np.dot(x, y) / np.dot(x, x)), 0.0) if np.dot(x, x) > 0 else 0.0
    for g, e in zip(bundle.rigids, errors):
        if g.usable:
            e -= mass * g.payload
    params = {-1: {"mass_kg": mass}} if mass > 0 else {}
    return Candidate("payload", "rigid", False, params, rigid_errors=errors)


CHAMBER_CANDIDATES = (valve_dynamics, delay, flow_saturation, heat_transfer, leakage, supply_pressure_drop)
RIGID_CANDIDATES = (friction, payload)
