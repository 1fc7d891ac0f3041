"""What the runs exercise, and which effects they could not reveal (``verdict.not_exercised``).

For every effect of DIAGNOSIS.md the runs are summarised by the quantities that effect acts
on (current range per joint, speeds and velocity reversals, contact, the flow drawn from the
supply, held pressure differences and durations), and the effect's **smallest plausible
size** (:func:`lab.sim.mystery.smallest`, the weakest each registered effect draws) is put on
top of the baseline model on the runs' own inputs. If the baseline were right and that
effect present, the base model's held-out errors would be e = n + d, d the change the effect
makes in the prediction, and the held-out test of :mod:`lab.diagnosis.significance` would
expect

    z = <d, d> / (2 sqrt(Var <n, d>)),

computed exactly from the noise algebra (no random draw). An effect whose expected z stays
below :data:`Z_CRIT` on every joint (or whose change is below the test's practical floor)
could not have been shown by these runs: it goes in ``not_exercised`` with the numbers; a
joint's own effect that only some joints could show goes there with the ``joints`` it could
not be seen on.
"""

from __future__ import annotations

import numpy as np

from lab.diagnosis.bundle import CHAMBER_JOINT, Bundle
from lab.diagnosis.model import WHOLE_ARM, Model, known_terms
from lab.diagnosis.significance import MIN_NOISE_FRACTION, Z_CRIT
from lab.sim.effects import EFFECTS
from lab.sim.mystery import smallest


def _chamber_z(bundle: Bundle, model: Model) -> dict[int, tuple[float, float]]:
    """Per joint index: (expected z, <d,d> / noise power) of ``model`` against the base model."""
    inputs = [model.chamber_inputs(bundle, n) for n in range(len(bundle.runs))]
    run = bundle.chamber_run(inputs, scratch=True)
    result = bundle.chamber_result(inputs, run)
    held = [e0[c.held] - e1[c.held] for c, e0, e1 in zip(bundle.chambers, bundle.base_errors, run[0])]
    out = {}
    for j in range(3):
        cols = CHAMBER_JOINT == j
        dd = noise = 0.0
        for c, d_held, fl in zip(bundle.chambers, held, bundle.floor):
            d = d_held[:, cols]
            dd += float(np.sum(d * d))
            noise += float(np.sum(fl[c.held][:, cols]))
        var = bundle.chamber_noise_var(result.weights, cols)
        out[j] = (dd / (2.0 * np.sqrt(var)) if var > 0 else (np.inf if dd > 0 else 0.0), dd / noise if noise > 0 else 0.0)
    return out


def _rigid_z(bundle: Bundle, model: Model) -> dict[int, tuple[float, float]]:
    extra = model.without(model.terms[-1])
    out = {}
    for j in range(3):
        dd = noise = var = 0.0
        used = False
        for g in bundle.rigids:
            if not g.usable or j not in g.free:
                continue
            used = True
            d = np.zeros((g.run.n, 3))
            d[:, j] = model.rigid_torques(g)[:, j] - extra.rigid_torques(g)[:, j]
            dd += float(np.sum(d[g.held, j] ** 2))
            noise += float(np.sum(g.noise_ms()[g.held, j]))
            var += g.noise_var(d, g.held)
        if used:
            out[j] = (dd / (2.0 * np.sqrt(var)) if var > 0 else (np.inf if dd > 0 else 0.0), dd / noise if noise > 0 else 0.0)
    return out


def exercise(bundle: Bundle) -> dict:
    """The quantities each effect acts on, over all runs (for the reasons and the report)."""
    peak_i = np.max([np.max(np.abs(r.i), axis=0) for r in bundle.runs], axis=0)
    held_i = np.max([np.max(np.abs(r.i[r.n_fit :]), axis=0) for r in bundle.runs], axis=0)
    speed = np.zeros(3)
    reversals = np.zeros(3, dtype=int)
    for g in bundle.rigids:
        for j in g.free:
            qd = g.qd[g.valid, j]
            speed[j] = max(speed[j], float(np.max(np.abs(qd))) if len(qd) else 0.0)
            moving = qd[np.abs(qd) > 0.02]
            reversals[j] += int(np.sum(np.sign(moving[1:]) != np.sign(moving[:-1])))
    drawn = 0.0
    for c in bundle.chambers:
        fill = c.valves.fill_w(c.i, c.p_est[:, :3], c.p_est[:, 3:], c.ps_nom, *c.band).sum(axis=1) / c.cp_ts
        drawn = max(drawn, float(np.max(fill)))
    dp = max(float(np.max(np.abs(c.p_est[:, :3] - c.p_est[:, 3:]))) for c in bundle.chambers)
    return {
        "peak_current_ma": peak_i.tolist(),
        "held_out_peak_current_ma": held_i.tolist(),
        "peak_speed_rad_s": speed.tolist(),
        "velocity_reversals": reversals.tolist(),
        "moving_joints": sorted({j + 1 for g in bundle.rigids if g.usable for j in g.free}),
        "contact_samples": int(sum(int(g.in_contact.sum()) for g in bundle.rigids)),
        "peak_supply_flow_g_s": 1e3 * drawn,
        "peak_pressure_difference_kpa": dp / 1e3,
        "longest_run_s": max(float(r.t[-1]) for r in bundle.runs),
        "total_s": float(sum(r.t[-1] for r in bundle.runs)),
    }


def _reason(effect: str, ex: dict, z: float, frac: float, joints: list[int] | None = None) -> str:
    """Why the runs could not show ``effect`` (its file's words, ``diagnosis.unseen``), and the z
    or the share of the noise its smallest plausible size would reach."""
    moving = ex["moving_joints"]
    words = {
        "peaks_text": ", ".join(f"{x:.2g}" for x in ex["peak_current_ma"]),
        "dp_text": f"peak P_a - P_b {ex['peak_pressure_difference_kpa']:.0f} kPa",
        "motion_text": f"joints {moving} move at most {max(ex['peak_speed_rad_s']):.2g} rad/s",
    }
    what = EFFECTS[effect].diagnosis.unseen({**ex, **words}, joints)
    if z < Z_CRIT:
        size = f"would reach z = {z:.1f} here, below {Z_CRIT:g}"
    else:
        need = 100 * MIN_NOISE_FRACTION
        size = f"would reach z = {z:.1f} but remove {100 * frac:.2g} % of the noise power (the test needs {need:g} %)"
    return f"{what}; its smallest plausible size ({smallest()[effect]}) {size}"


def coverage(bundle: Bundle, skip: set[str]) -> tuple[list[dict], list[dict], dict]:
    """(not_exercised entries, every effect's detectability, the exercise summary) on the
    bundle's base model; effects in ``skip`` (known or chosen) are not examined."""
    ex = exercise(bundle)
    table, missing = [], []
    for effect, spec in smallest().items():
        if effect in skip or EFFECTS[effect].diagnosis is None:
            continue
        term = known_terms([spec], bundle.params)[0]
        model = bundle.model.plus(term)
        if EFFECTS[effect].diagnosis.level == "chamber":
            per = _chamber_z(bundle, model)
        elif bundle.has_rigid:
            per = _rigid_z(bundle, model)
        else:
            per = {}
        detectable = [j for j, (z, frac) in per.items() if z >= Z_CRIT and frac >= MIN_NOISE_FRACTION]
        z_best = max([z for z, _ in per.values()] + [0.0])
        row = {
            "effect": effect,
            "smallest": spec,
            "z": float(z_best) if np.isfinite(z_best) else None,
            "detectable_on_joints": [j + 1 for j in detectable],
        }
        table.append(row)
        if not detectable:
            zj, fj = max(per.values(), default=(0.0, 0.0))
            missing.append({"effect": effect, "reason": _reason(effect, ex, float(zj), float(fj))})
        elif WHOLE_ARM not in term.params and len(detectable) < len(per):
            # a joint's own effect these runs could show on some joints only
            blind = sorted(j for j in per if j not in detectable)
            zj, fj = max(per[j] for j in blind)
            shown = ", ".join(str(j + 1) for j in detectable)
            reason = f"on joint(s) {', '.join(str(j + 1) for j in blind)}: " + _reason(effect, ex, float(zj), float(fj), blind)
            missing.append({"effect": effect, "joints": [j + 1 for j in blind], "reason": f"{reason} (it would show on {shown})"})
    return missing, table, ex
