"""``diagnose``: where the sim-to-real gap lies, which effect causes it, how far it shrinks.

1. every run is read and checked (:mod:`lab.diagnosis.data`);
2. each level of the hierarchy predicts its measured signal from the others' measurements
   (chamber: :mod:`lab.diagnosis.chamber`; rigid body and tip force: :mod:`lab.diagnosis.rigid`)
   and the gap of :mod:`lab.diagnosis.bundle` is taken on the held-out part of every run;
3. every candidate of :mod:`lab.diagnosis.candidates` is fitted on the fitted part, then
   tested and scored on the held-out part (:mod:`lab.diagnosis.significance`), joint by joint
   for a joint's own effect: its joints are those where it is significant;
4. candidates are ranked by their shrink of the total gap, and the verdict is the best
   significant one, or ``none``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from lab.diagnosis import candidates as cands
from lab.diagnosis import coverage as coverage_mod
from lab.diagnosis import where as where_mod
from lab.diagnosis.bundle import CHAMBER_JOINT, Bundle
from lab.diagnosis.candidates import Candidate
from lab.diagnosis.data import FIT_FRACTION, RunData, load_inputs
from lab.diagnosis.model import Model, known_terms, params_json
from lab.diagnosis.significance import MIN_JOINT_SHRINK, MIN_NOISE_FRACTION, MIN_SHRINK, Z_CRIT
from lab.diagnosis.significance import HeldOutTest as Test
from lab.params import RobotParams, load_params

FORMAT = "pneumatic-diagnosis/1"
MAX_EFFECTS = 4  #: at most this many effects in a verdict
METRIC = (
    "normalised RMS prediction error beyond sensor noise, root sum of squares over levels (chamber: pressures "
    "simulated over 0.5 s windows from the logged currents; rigid body: pressure torque vs inverse dynamics; "
    "tip force: pressure-based estimate vs sensor)"
)


def _chamber_test(bundle: Bundle, cand: Candidate, joints: Sequence[int]) -> Test:
    cols = np.isin(CHAMBER_JOINT, joints)
    s2 = bundle.chamber_scale**2
    imp = noise = 0.0
    for c, s0, s1, fl in zip(bundle.chambers, bundle.base.sse, cand.chamber.sse, bundle.floor):
        rows = c.held[:, None] & cols[None, :]
        imp += float(np.sum(s0[rows] - s1[rows]))
        noise += float(np.sum(fl[rows]))
    var = bundle.chamber_noise_var(cand.chamber.weights, cols)
    before = bundle.chamber_gap(bundle.base.sse, joints=tuple(joints))
    after = bundle.chamber_gap(cand.chamber.sse, joints=tuple(joints))
    return Test(imp / s2, 2.0 * np.sqrt(var) / s2, noise / s2, before, after)


def _rigid_test(bundle: Bundle, cand: Candidate, joints: Sequence[int]) -> Test:
    s2 = bundle.rigid_scale**2
    imp = noise = var = 0.0
    for g, e0, e1 in zip(bundle.rigids, bundle.base_rigid, cand.rigid_errors):
        if not g.usable:
            continue
        js = [j for j in joints if j in g.free]
        if not js:
            continue
        delta = np.zeros_like(e0)
        for j in js:
            x0, x1 = e0[g.held, j], e1[g.held, j]
            imp += float(np.sum(x0**2 - x1**2))
            noise += float(np.sum(g.noise_ms()[g.held, j]))
            delta[:, j] = e0[:, j] - e1[:, j]
        var += g.noise_var(delta, g.held)
    before = bundle.rigid_gap(bundle.base_rigid, joints=tuple(joints))
    after = bundle.rigid_gap(cand.rigid_errors, joints=tuple(joints))
    return Test(imp / s2, 2.0 * np.sqrt(var) / s2, noise / s2, before, after)


def _test(bundle: Bundle, cand: Candidate, joints: Sequence[int]) -> Test:
    return _chamber_test(bundle, cand, joints) if cand.level == "chamber" else _rigid_test(bundle, cand, joints)


def _composite(bundle: Bundle, cand: Candidate, joints: Sequence[int]) -> tuple[list, list]:
    """Base errors with the candidate's on ``joints`` (all of a whole-arm candidate's)."""
    ch, rb = bundle.base.sse, bundle.base_rigid
    if cand.level == "chamber":
        cols = np.isin(CHAMBER_JOINT, joints) if cand.per_joint else np.ones(6, dtype=bool)
        ch = [np.where(cols[None, :], e1, e0) for e0, e1 in zip(ch, cand.chamber.sse)]
    else:
        if cand.per_joint:
            rb = [np.where(np.isin(np.arange(3), joints)[None, :], e1, e0) for e0, e1 in zip(rb, cand.rigid_errors)]
        else:
            rb = cand.rigid_errors
    return ch, rb


def _score(bundle: Bundle, cand: Candidate, gap_before: float, excess_before: float) -> tuple[dict, list[int], bool]:
    """The candidate's entry of diagnosis.json, its joints (0-based), and whether the held-out
    test passes (on some joint for a joint's own effect, on the arm for a whole-arm one).

    Significant (the entry's flag): the test passes *and* the candidate shrinks the total gap
    by at least :data:`MIN_SHRINK` (a practical size, not only a detectable one)."""
    levels_joints = sorted({j for r in bundle.runs for j in (r.free if cand.level == "rigid" else range(3))})
    tests = {j: _test(bundle, cand, [j]) for j in levels_joints}
    if cand.per_joint:
        sig = [j for j, t in tests.items() if t.significant and j in cand.params]
        chosen = sig or [j for j, t in tests.items() if t.improvement > 0 and j in cand.params]
        overall = _test(bundle, cand, chosen) if chosen else None
        detected = bool(sig)
    else:
        overall = _test(bundle, cand, levels_joints) if cand.params else None
        detected = bool(overall and overall.significant)
        sig = [j for j, t in tests.items() if t.significant] if detected else []
        chosen = sig
    if overall is None or (cand.per_joint and not chosen):
        gaps_after, excess = gap_before, excess_before
    else:
        ch, rb = _composite(bundle, cand, chosen)
        after = bundle.gaps(ch, rb)
        gaps_after, excess = after["total"], after["excess"]
    shrink = 1.0 - gaps_after / gap_before if gap_before > 0 else 0.0
    significant = detected and shrink >= MIN_SHRINK
    joints = sig if significant else chosen
    term = cand.term.on(joints) if (chosen or not cand.per_joint) else cand.term.on([])
    entry = {
        "effect": cand.effect,
        "joints": [j + 1 for j in joints],
        "params": params_json(term),
        "gap_before": gap_before,
        "gap_after": gaps_after,
        "shrink": shrink,
        "significant": significant,
        "excess_after": excess,
        "z": None if overall is None else _finite(overall.z),
        "p_value": None if overall is None else overall.p_value(),
        "joint_tests": {
            str(j + 1): {"z": _finite(t.z), "shrink": t.shrink, "significant": t.significant} for j, t in tests.items()
        },
    }
    return entry, joints, detected


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def validation_text(runs: list[RunData]) -> str:
    return f"held out: last {round(100 * (1 - FIT_FRACTION))} % of each run (fitted on the first {round(100 * FIT_FRACTION)} %)"


def diagnose(
    run_paths: Sequence[str | Path],
    out_dir: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
    params: RobotParams | None = None,
    known: Sequence[str] = (),
) -> dict:
    """Diagnose the runs; return the diagnosis.json document (DIAGNOSIS.md).

    ``known``: effects the baseline model already has, as ``--known`` specifications
    (``EFFECT[:key=value,...]``, the syntax of ``simulate --effect``; see
    :func:`lab.diagnosis.model.known_terms`): candidates and the verdict are judged against
    that baseline, which the document's ``nominal`` entry names. With ``out_dir``, also write
    ``diagnosis.json`` and ``report.html`` there (atomically, the report rendered first).
    ``progress`` receives one-line messages as work proceeds. Raises
    :class:`lab.diagnosis.data.DiagnosisInputError` (a LogFormatError) naming the file of a
    run that cannot be used, :class:`lab.diagnosis.model.KnownEffectError` (a ValueError)
    naming a bad ``known`` specification; nothing is written then.
    """
    say = progress or (lambda msg: None)
    params = params or load_params()
    baseline = Model(tuple(known_terms(known, params)))
    paths = [Path(p) for p in run_paths]
    if not paths:
        raise ValueError("no runs given")
    say(f"reading {len(paths)} file(s)")
    runs = load_inputs(paths)
    rates = {round(r.dt, 9) for r in runs}
    result, details = _diagnose_runs(runs, params, say, baseline)
    if len(rates) > 1:
        result.setdefault("notes", []).append("runs have different sample rates; each is analysed at its own")
    if out_dir is not None:
        from lab.diagnosis.report import write_outputs

        say("writing the report")
        write_outputs(result, details, out_dir)
    return result


def _fit_all(bundle: Bundle, say, skip: set[str]) -> list[Candidate]:
    out = []
    for effect in cands.candidates(rigid=bundle.has_rigid):
        if effect in skip:
            continue
        say(f"candidate {effect}: fitting on {round(100 * FIT_FRACTION)} % of each run")
        out.append(cands.fit(bundle, effect))
    return out


def _ranked(bundle: Bundle, fitted: list[Candidate], lower_floor: bool) -> tuple[list[dict], list[Candidate], list[tuple]]:
    """Every candidate scored against the bundle's base model, best first, with (its joints,
    whether its held-out test passes)."""
    # The chamber level's noise floor is estimated; a significant model whose held-out error
    # falls below it shows the floor was set too high: lower it to that model's level, then
    # score again (the floor cannot lie above what a model reaches).
    for rnd in range(2 if lower_floor else 1):
        base = bundle.gaps(bundle.base.sse, bundle.base_rigid)
        scored = [_score(bundle, cand, base["total"], base["excess"]) for cand in fitted]
        if rnd == 1 or not lower_floor:
            break
        below = [
            bundle.chamber_gap(_composite(bundle, cand, js)[0], signed=True)
            for cand, (e, js, _) in zip(fitted, scored)
            if e["significant"] and cand.level == "chamber"
        ]
        lowest = min([0.0] + [b for b in below if b is not None])
        if lowest >= 0.0:
            break
        bundle.shift += lowest
    # best first: the lowest held-out excess mean square (the shrink saturates at 1 once a
    # candidate brings the error down to the noise; the excess keeps ranking below it)
    order = sorted(range(len(scored)), key=lambda k: (scored[k][0]["excess_after"], scored[k][0]["effect"]))
    return [scored[k][0] for k in order], [fitted[k] for k in order], [scored[k][1:] for k in order]


def _refit(bundle: Bundle, model: Model, term, say):
    """``term`` refitted on top of the rest of ``model`` (on the joints it holds)."""
    rest = model.without(term)
    bundle.set_model(rest)
    say(f"refitting {term.effect} with the others held")
    new = cands.fit(bundle, term.effect).term.on(term.joints if term.joints else [])
    return rest.plus(new) if new.params else model


def _select(bundle: Bundle, say) -> tuple[list[dict], list[Candidate], int | None, list[dict], list[dict]]:
    """Forward selection (DIAGNOSIS.md "Several effects at once"): the candidates against the
    baseline, the index of the best significant one, the steps: each a chosen term with the
    model and gaps after it (every earlier term refitted with it), and the last round's
    entries: the candidates left, scored against the model chosen (the baseline's if none)."""
    baseline = bundle.model
    entries, fitted, joints = _ranked(bundle, _fit_all(bundle, say, set()), lower_floor=True)
    gap0 = bundle.gaps(bundle.base.sse, bundle.base_rigid)  # with the floor as the ranking left it
    best = next((k for k, e in enumerate(entries) if e["significant"]), None)
    steps: list[dict] = []
    model, k, gaps = baseline, best, gap0
    round_entries, round_fitted, round_joints = entries, fitted, joints
    final = entries
    while k is not None and len(steps) < MAX_EFFECTS:
        e = round_entries[k]
        term = round_fitted[k].term.on(round_joints[k][0])
        added = model.plus(term)
        bundle.set_model(added)
        plain = bundle.gaps(bundle.base.sse, bundle.base_rigid)
        joint = added
        for earlier in added.added[:-1]:  # interactions: refit the earlier terms with the new one held
            joint = _refit(bundle, joint, earlier, say)
        bundle.set_model(joint)
        refit = bundle.gaps(bundle.base.sse, bundle.base_rigid)
        if refit["total"] > plain["total"]:  # the joint refit did not hold on held-out data
            joint, refit = added, plain
            bundle.set_model(added)
        model, previous, gaps = joint, gaps, refit
        steps.append({"effect": e["effect"], "model": model, "gaps": gaps, "gap_before": previous["total"], "z": e["z"]})
        say(f"chosen {e['effect']} on joint(s) {e['joints']}: gap {previous['total']:.4g} -> {gaps['total']:.4g}")
        skip = {s["effect"] for s in steps}
        round_fitted = _fit_all(bundle, say, skip)
        if not round_fitted:
            final = []
            break
        say("testing the further candidates on the held-out data")
        round_entries, round_fitted, round_joints = _ranked(bundle, round_fitted, lower_floor=False)
        final = round_entries
        # an addition is kept while its own held-out test passes (z, and its share of the
        # joints' own gap and of the noise power): its share of the *total* gap may be small
        # when the effects already chosen leave a larger remainder elsewhere
        k = next(
            (i for i, (_, passed) in enumerate(round_joints) if passed and round_entries[i]["gap_after"] < gaps["total"]), None
        )
    bundle.set_model(baseline)
    return entries, fitted, best, steps, final


def _verdict(steps: list[dict], gap0: float) -> dict:
    if not steps:
        return {"effect": "none", "joints": [], "shrink": 0.0, "effects": []}
    final = steps[-1]["model"]
    effects = []
    for s in steps:
        term = next(t for t in final.added if t.effect == s["effect"])
        effects.append(
            {
                "effect": s["effect"],
                "joints": [j + 1 for j in term.joints],
                "params": params_json(term),
                "gap_after": s["gaps"]["total"],
                "shrink_added": (s["gap_before"] - s["gaps"]["total"]) / gap0 if gap0 > 0 else 0.0,
                "z": s["z"],
            }
        )
    shrink = 1.0 - steps[-1]["gaps"]["total"] / gap0 if gap0 > 0 else 0.0
    return {"effect": effects[0]["effect"], "joints": effects[0]["joints"], "shrink": shrink, "effects": effects}


def _too_small(entries: list[dict], chosen: set[str]) -> list[dict]:
    """Candidates scored against the model chosen (the last round of the forward selection: a
    candidate that only mimics a chosen effect finds nothing left) whose held-out z passes
    :data:`Z_CRIT` but that are not significant: they improve the predictions beyond the
    noise, by too little to matter (the reason says which size they miss)."""
    out = []
    for e in entries:
        z = e["z"]
        if e["significant"] or e["effect"] in chosen or z is None or z < Z_CRIT:
            continue
        if e["shrink"] < MIN_SHRINK:
            removed = f"{100 * max(e['shrink'], 0.0):.2g} % of the gap ({e['gap_before']:.2g})"
            size = f"it removes {removed} where a verdict needs {100 * MIN_SHRINK:g} %"
        else:
            size = (
                f"on no joint does it remove {100 * MIN_JOINT_SHRINK:g} % of the joint's own gap and "
                f"{100 * MIN_NOISE_FRACTION:g} % of the noise power"
            )
        reason = f"fitted, {e['effect']} improves the held-out predictions (z {z:.1f}) but too little to matter: {size}"
        out.append({"effect": e["effect"], "joints": e["joints"], "z": z, "shrink": e["shrink"], "reason": reason})
    return out


def _same_effect(missing: dict, small: list[dict]) -> bool:
    """Whether a ``not_exercised`` entry speaks of an effect ``small`` found (on some of its joints)."""
    for s in small:
        if s["effect"] == missing["effect"]:
            joints = missing.get("joints")
            if not joints or not s["joints"] or set(joints) & set(s["joints"]):
                return True
    return False


def _split(bundle: Bundle, n: int) -> dict:
    """Which part of run ``n`` was fitted and which held out, and the levels it feeds."""
    r, g = bundle.runs[n], bundle.rigids[n]
    t_split = float(r.t[r.n_fit]) if r.n_fit < r.n else float(r.t[-1])
    levels = ["chamber"] + (["rigid_body"] if g.usable else []) + (["tip_force"] if g.usable and g.in_contact.any() else [])
    return {
        "run": r.name,
        "experiment": r.experiment,
        "fitted_s": [0.0, t_split],
        "held_out_s": [t_split, float(r.t[-1])],
        "levels": levels,
        "moving_joints": [j + 1 for j in r.free],
    }


def _nominal_entry(bundle: Bundle) -> dict:
    known = bundle.model.describe()
    name = "MODEL.md's paper model with ROBOT_SPEC.md's numbers"
    entry = {"model": name + (" and the known effects" if known else ""), "known": known}
    if known:
        entry["gap_without_known"] = bundle.gaps(bundle.paper_sse, [g.err for g in bundle.rigids])["total"]
    return entry


def _diagnose_runs(runs: list[RunData], params: RobotParams, say, baseline: Model | None = None) -> tuple[dict, dict]:
    say("baseline model: chamber windows, rigid-body torques, noise levels")
    bundle = Bundle(runs, params, progress=say, model=baseline)
    entries, fitted, best, steps, final = _select(bundle, say)
    base = bundle.gaps(bundle.base.sse, bundle.base_rigid)
    verdict = _verdict(steps, base["total"])
    say("coverage: what the runs could show")
    skip = {t.effect for t in bundle.model.terms} | {e["effect"] for e in verdict["effects"]}
    verdict["not_exercised"], table, exercised = coverage_mod.coverage(bundle, skip)
    # an effect coverage calls not exercised that the last round's test did see, too small to matter,
    # is listed as that instead (always present, [] when none)
    small = _too_small(final, {e["effect"] for e in verdict["effects"]})
    small = [t for t in small if any(_same_effect(m, [t]) for m in verdict["not_exercised"])]
    verdict["too_small"] = small
    verdict["not_exercised"] = [m for m in verdict["not_exercised"] if not _same_effect(m, small)]
    say("where: bands and operating conditions")
    where = where_mod.locate(bundle, base, found=bool(steps))
    result = {
        "format": FORMAT,
        "runs": [r.name for r in runs],
        "validation": validation_text(runs),
        "fitted_and_held_out": [_split(bundle, n) for n in range(len(runs))],
        "nominal": _nominal_entry(bundle),
        "gap": {
            "metric": METRIC,
            "total": base["total"],
            "by_subsystem": base["by_subsystem"],
            "by_joint": base["by_joint"],
        },
        "where": where,
        "candidates": entries,
        "verdict": verdict,
        "coverage": {"exercised": exercised, "effects": table},
    }
    details = {"bundle": bundle, "candidates": fitted, "best": best, "nominal": base, "steps": steps}
    return _plain(result), details


def _plain(x):
    """``x`` with numpy scalars turned into Python ones (the document is plain JSON)."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x
