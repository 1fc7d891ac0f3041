"""Held-out validation of a valve identification: every current predicted by a fit that never saw it.

For each joint, each tested current magnitude is held out in turn (leave-one-current-out: all
the joint's runs at that current, fills and exhausts); the surfaces (15)-(16) (gamma refitted when
it is fitted) and the linear-area orifice law (14) are fitted on the other currents and predict the
held-out runs. Misfits are over **whole runs** (the flat ends included, where a surface that
lets air flow at the supply or at atmosphere is wrong), RMS, % of the peak |u| of the runs scored;
``train`` is the full fit scored on the same samples, ``datasheet`` the unfitted surfaces of
``params`` (the valve's datasheet), so the held-out figure says whether identifying helped.
"""

from __future__ import annotations

import numpy as np

from lab.identify import surfaces as sf
from lab.identify.fit import Identification, currents_of, fit_surfaces, group_paths
from lab.params import RobotParams
from lab.valve_file import VALVE_FIELDS

METHOD = "leave-one-current-out: each current magnitude of a joint held out in turn, the rest refitted"
MEASURE = "RMS of measured minus predicted u over whole runs (flat ends included), % of the peak |u| of the runs scored"


def _pooled_pct(residuals: list[np.ndarray], peaks: list[float]) -> float | None:
    if not residuals:
        return None
    r = np.concatenate(residuals)
    return sf.rms_pct(r, max(peaks))


def _by_current(runs, residuals: list[np.ndarray], peaks: dict[float, float]) -> dict:
    """RMS % of each current's peak, the runs' residuals grouped by current."""
    return {
        f"{c:g}": sf.rms_pct(np.concatenate([r for s, r in zip(runs, residuals) if s.i_abs_ma == c]), peak)
        for c, peak in peaks.items()
    }


def validate(ident: Identification, gamma: float | None, params: RobotParams) -> dict:
    """The ``validation`` entry of valve.json (module docstring); ``notes`` is popped by the caller."""
    ps0, z_atm = ident.p_supply_nominal_pa, ident.p_atm_pa / ident.p_supply_nominal_pa
    by_path = group_paths(ident.samples)
    out: dict = {"method": METHOD, "measure": MEASURE, "joints": {}}
    notes: list[str] = []
    for joint, jf in ident.joints.items():
        keys = [k for k in by_path if k[0] == joint]
        currents = currents_of([s for k in keys for s in by_path[k]])
        if len(currents) < 2:
            notes.append(f"joint {joint}: one current only, nothing to hold out: no held-out validation")
            continue
        grams = {k: [sf.RunGram.of(s, ps0, z_atm) for s in by_path[k]] for k in keys}
        rows = {k: sf.monotone_rows(k[2], z_atm) for k in keys}
        held: dict = {k: {"surf": {}, "orif": {}} for k in keys}
        for c in currents:
            train = {k: [rg for rg in grams[k] if rg.smp.i_abs_ma != c] for k in keys}
            fit_keys = [k for k in keys if train[k] and len(train[k]) < len(grams[k])]
            if not fit_keys:
                continue
            surf = fit_surfaces({k: train[k] for k in keys if train[k]}, rows, gamma)
            slope = sf.orifice_slope([rg.smp for k in keys for rg in train[k]])
            for k in fit_keys:
                poly = sf.to_poly_w(k[2], surf.ab[k], ps0, z_atm)
                for smp in by_path[k]:
                    if smp.i_abs_ma == c:
                        held[k]["surf"].setdefault(c, []).append(smp.u_w - sf.surface_w(smp, poly, surf.gamma, ps0))
                        held[k]["orif"].setdefault(c, []).append(smp.u_w - slope * abs(smp.current_ma) * smp.orifice_w_per_m2)
        v = params.valves[joint - 1]
        entry: dict = {}
        for k in keys:
            runs = by_path[k]
            pf = jf.paths[k[1:]]
            peaks = {c: max(float(np.max(np.abs(s.u_w))) for s in runs if s.i_abs_ma == c) for c in currents_of(runs)}
            surf_train = [s.u_w - sf.surface_w(s, pf.poly_w, jf.gamma, ps0) for s in runs]
            orif_train = [s.u_w - jf.orifice_area_m2_per_ma * abs(s.current_ma) * s.orifice_w_per_m2 for s in runs]
            sheet = [s.u_w - sf.surface_w(s, getattr(v, VALVE_FIELDS[k[1:]]), v.gamma, ps0) for s in runs]
            predicted = sorted(held[k]["surf"])
            hp = [peaks[c] for c in predicted]

            by_current = {
                kind: {f"{c:g}": sf.rms_pct(np.concatenate(held[k][kind][c]), peaks[c]) for c in predicted}
                for kind in ("surf", "orif")
            }

            all_peaks = list(peaks.values())
            entry.setdefault(k[1], {})[k[2]] = {
                "currents_ma": [float(c) for c in peaks],
                "held_out_currents_ma": [float(c) for c in predicted],
                "surfaces": {
                    "train_pct": _pooled_pct(surf_train, all_peaks),
                    "held_out_pct": _pooled_pct([r for c in predicted for r in held[k]["surf"][c]], hp),
                    "held_out_by_current_pct": by_current["surf"],
                    "train_by_current_pct": _by_current(runs, surf_train, peaks),
                },
                "orifice_14": {
                    "train_pct": _pooled_pct(orif_train, all_peaks),
                    "held_out_pct": _pooled_pct([r for c in predicted for r in held[k]["orif"][c]], hp),
                    "held_out_by_current_pct": by_current["orif"],
                    "train_by_current_pct": _by_current(runs, orif_train, peaks),
                },
                "datasheet_pct": _pooled_pct(sheet, all_peaks),
                "datasheet_by_current_pct": _by_current(runs, sheet, peaks),
                "datasheet_held_out_currents_pct": _pooled_pct([r for s, r in zip(runs, sheet) if s.i_abs_ma in predicted], hp),
            }
            if not predicted:
                notes.append(f"joint {joint} {k[1]} {k[2]}: one current only: no held-out figure for this path")
        out["joints"][str(joint)] = entry
    out["notes"] = notes
    return out
