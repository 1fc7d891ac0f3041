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
from lab.diagnosis import where as where_mod
from lab.diagnosis.bundle import CHAMBER_JOINT, Bundle
from lab.diagnosis.candidates import Candidate
from lab.diagnosis.data import FIT_FRACTION, RunData, load_run
from lab.diagnosis.significance import HeldOutTest as Test
from lab.params import RobotParams, load_params

FORMAT = "pneumatic-diagnosis/1"
METRIC = (
    "normalised RMS prediction error beyond sensor noise, root sum of squares over levels (chamber: pressures "
    "simulated over 0.5 s windows from the logged currents; rigid body: pressure torque vs inverse dynamics; "
    "tip force: pressure-based estimate vs sensor)"
)


def _chamber_test(bundle: Bundle, cand: Candidate, joints: Sequence[int]) -> Test:
    cols = np.isin(CHAMBER_JOINT, joints)
    s2 = bundle.chamber_scale**2
    imp = noise = 0.0
    for c, s0, s1, fl in zip(bundle.chambers, bundle.nominal.sse, cand.chamber.sse, bundle.floor):
        rows = c.held[:, None] & cols[None, :]
        imp += float(np.sum(s0[rows] - s1[rows]))
        noise += float(np.sum(fl[rows]))
    var = bundle.chamber_noise_var(cand.chamber.weights, cols)
    before = bundle.chamber_gap(bundle.nominal.sse, joints=tuple(joints))
    after = bundle.chamber_gap(cand.chamber.sse, joints=tuple(joints))
    return Test(imp / s2, 2.0 * np.sqrt(var) / s2, noise / s2, before, after)


def _rigid_test(bundle: Bundle, cand: Candidate, joints: Sequence[int]) -> Test:
    s2 = bundle.rigid_scale**2
    imp = noise = var = 0.0
    for g, e0, e1 in zip(bundle.rigids, bundle.nominal_rigid, cand.rigid_errors):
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
    before = bundle.rigid_gap(bundle.nominal_rigid, joints=tuple(joints))
    after = bundle.rigid_gap(cand.rigid_errors, joints=tuple(joints))
    return Test(imp / s2, 2.0 * np.sqrt(var) / s2, noise / s2, before, after)


def _test(bundle: Bundle, cand: Candidate, joints: Sequence[int]) -> Test:
    return _chamber_test(bundle, cand, joints) if cand.level == "chamber" else _rigid_test(bundle, cand, joints)


def _composite(bundle: Bundle, cand: Candidate, joints: Sequence[int]) -> tuple[list, list]:
    """Nominal errors with the candidate's on ``joints`` (all of a whole-arm candidate's)."""
    ch, rb = bundle.nominal.sse, bundle.nominal_rigid
    if cand.level == "chamber":
        cols = np.isin(CHAMBER_JOINT, joints) if cand.per_joint else np.ones(6, dtype=bool)
        ch = [np.where(cols[None, :], e1, e0) for e0, e1 in zip(ch, cand.chamber.sse)]
    else:
        if cand.per_joint:
            rb = [np.where(np.isin(np.arange(3), joints)[None, :], e1, e0) for e0, e1 in zip(rb, cand.rigid_errors)]
        else:
            rb = cand.rigid_errors
    return ch, rb


def _params_json(cand: Candidate, joints: Sequence[int]) -> dict:
    if not cand.per_joint:
        return dict(cand.params.get(-1, {}))
    chosen = [j for j in joints if j in cand.params]
    if len(chosen) == 1:
        return dict(cand.params[chosen[0]])
    keys = sorted({k for j in chosen for k in cand.params[j]})
    return {k: {str(j + 1): cand.params[j][k] for j in chosen if k in cand.params[j]} for k in keys}


def _score(bundle: Bundle, cand: Candidate, gap_before: float, excess_before: float) -> dict:
    """Joint tests, the chosen joints, and the candidate's entry of diagnosis.json."""
    levels_joints = sorted({j for r in bundle.runs for j in (r.free if cand.level == "rigid" else range(3))})
    tests = {j: _test(bundle, cand, [j]) for j in levels_joints}
    if cand.per_joint:
        sig = [j for j, t in tests.items() if t.significant and j in cand.params]
        chosen = sig or [j for j, t in tests.items() if t.improvement > 0 and j in cand.params]
        overall = _test(bundle, cand, chosen) if chosen else None
        significant = bool(sig)
    else:
        overall = _test(bundle, cand, levels_joints) if cand.params else None
        significant = bool(overall and overall.significant)
        sig = [j for j, t in tests.items() if t.significant] if significant else []
        chosen = sig
    if overall is None or (cand.per_joint and not chosen):
        gaps_after, excess = gap_before, excess_before
    else:
        ch, rb = _composite(bundle, cand, chosen)
        after = bundle.gaps(ch, rb)
        gaps_after, excess = after["total"], after["excess"]
    shrink = 1.0 - gaps_after / gap_before if gap_before > 0 else 0.0
    entry = {
        "effect": cand.effect,
        "joints": [j + 1 for j in (sig if significant else chosen)],
        "params": _params_json(cand, chosen) if (chosen or not cand.per_joint) else {},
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
    return entry


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def validation_text(runs: list[RunData]) -> str:
    return f"held out: last {round(100 * (1 - FIT_FRACTION))} % of each run (fitted on the first {round(100 * FIT_FRACTION)} %)"


def diagnose(
    run_paths: Sequence[str | Path],
    out_dir: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
    params: RobotParams | None = None,
) -> dict:
    """Diagnose the runs; return the diagnosis.json document (DIAGNOSIS.md).

    With ``out_dir``, also write ``diagnosis.json`` and ``report.html`` there (atomically,
    the report rendered first). ``progress`` receives one-line messages as work proceeds.
    Raises :class:`lab.diagnosis.data.DiagnosisInputError` (a LogFormatError) naming the file
    of a run that cannot be used; nothing is written then.
    """
    say = progress or (lambda msg: None)
    params = params or load_params()
    paths = [Path(p) for p in run_paths]
    if not paths:
        raise ValueError("no runs given")
    runs = []
    for p in paths:
        say(f"reading {p}")
        runs.append(load_run(p))
    rates = {round(r.dt, 9) for r in runs}
    result, details = _diagnose_runs(runs, params, say)
    if len(rates) > 1:
        result.setdefault("notes", []).append("runs have different sample rates; each is analysed at its own")
    if out_dir is not None:
        from lab.diagnosis.report import write_outputs

        say("writing the report")
        write_outputs(result, details, out_dir)
    return result


def _diagnose_runs(runs: list[RunData], params: RobotParams, say) -> tuple[dict, dict]:
    say("nominal model: chamber windows, rigid-body torques, noise levels")
    bundle = Bundle(runs, params, progress=say)
    fitted: list[Candidate] = []
    makers = list(cands.CHAMBER_CANDIDATES) + (list(cands.RIGID_CANDIDATES) if bundle.has_rigid else [])
    for make in makers:
        say(f"candidate {make.__name__}: fitting on {round(100 * FIT_FRACTION)} % of each run")
        fitted.append(make(bundle))
    say("testing the candidates on the held-out data")
    # The chamber level's noise floor is estimated; a significant model whose held-out error
    # falls below it shows the floor was set too high: lower it to that model's level, then
    # score again (the floor cannot lie above what a model reaches).
    for _ in range(2):
        nominal = bundle.gaps(bundle.nominal.sse, bundle.nominal_rigid)
        entries = [_score(bundle, cand, nominal["total"], nominal["excess"]) for cand in fitted]
        below = [
            bundle.chamber_gap(_composite(bundle, cand, [j - 1 for j in e["joints"]])[0], signed=True)
            for cand, e in zip(fitted, entries)
            if e["significant"] and cand.level == "chamber"
        ]
        lowest = min([0.0] + [b for b in below if b is not None])
        if lowest >= 0.0:
            break
        bundle.shift += lowest
    gap_before = nominal["total"]
    # best first: the lowest held-out excess mean square (the shrink saturates at 1 once a
    # candidate brings the error down to the noise; the excess keeps ranking below it)
    order = sorted(range(len(entries)), key=lambda k: (entries[k]["excess_after"], entries[k]["effect"]))
    entries = [entries[k] for k in order]
    fitted = [fitted[k] for k in order]
    best = next((k for k, e in enumerate(entries) if e["significant"]), None)
    if best is None:
        verdict = {"effect": "none", "joints": [], "shrink": 0.0}
    else:
        e = entries[best]
        verdict = {"effect": e["effect"], "joints": e["joints"], "shrink": e["shrink"]}
    say("where: bands and operating conditions")
    where = where_mod.locate(bundle, nominal)
    result = {
        "format": FORMAT,
        "runs": [r.name for r in runs],
        "validation": validation_text(runs),
        "gap": {
            "metric": METRIC,
            "total": gap_before,
            "by_subsystem": nominal["by_subsystem"],
            "by_joint": nominal["by_joint"],
        },
        "where": where,
        "candidates": entries,
        "verdict": verdict,
    }
    details = {"bundle": bundle, "candidates": fitted, "best": best, "nominal": nominal}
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
