"""95 % intervals of every fitted valve parameter: a bootstrap over runs, else the fit's Jacobian.

**Bootstrap** (every path of the joint has :data:`MIN_RUNS` runs or more): the runs of each path
are drawn with replacement :data:`N_BOOT` times (a fixed seed: the same runs give the same
intervals), the joint refitted each time (gamma, the surfaces, the orifice slope), and the 2.5 and
97.5 percentiles taken. Runs, not samples, are resampled: samples of one run share its errors
(the differentiator's window, the valve's departure from the family), runs do not.

**Jacobian** (fewer runs): the surfaces are linear in ``(a, b)`` at fixed gamma, so
``cov = sigma^2 G^-1`` with ``sigma^2`` the weighted residual variance, inflated by the
differentiator's window (that many neighbouring samples share one error) and mapped to poly_w;
gamma's interval is where the profile SSE stays within ``3.84 sigma^2`` of its minimum.
A gamma the runs cannot determine (one current) is reported as fixed, without an interval.
"""

from __future__ import annotations

import numpy as np

from lab.identify import surfaces as sf
from lab.identify.fit import Identification, fit_surfaces, group_paths

N_BOOT = 200  #: bootstrap draws
MIN_RUNS = 3  #: runs per path, at least, for the bootstrap
SEED = 20261216
LEVEL = 0.95
CHI2_1_95 = 3.841  #: the 95 % point of chi-square with one degree of freedom


def _ci(x: np.ndarray) -> list:
    lo, hi = np.percentile(x, [50 * (1 - LEVEL), 50 * (1 + LEVEL)], axis=0)
    return np.stack([lo, hi], axis=-1).tolist()


def intervals(ident: Identification, gamma: float | None) -> dict:
    """The ``uncertainty`` entry of valve.json (module docstring); ``notes`` is popped by the caller."""
    ps0, z_atm = ident.p_supply_nominal_pa, ident.p_atm_pa / ident.p_supply_nominal_pa
    by_path = group_paths(ident.samples)
    out: dict = {"level": LEVEL, "joints": {}}
    notes: list[str] = []
    for joint, jf in ident.joints.items():
        keys = [k for k in by_path if k[0] == joint]
        grams = {k: [sf.RunGram.of(s, ps0, z_atm) for s in by_path[k]] for k in keys}
        rows = {k: sf.monotone_rows(k[2], z_atm) for k in keys}
        boot = all(len(grams[k]) >= MIN_RUNS for k in keys)
        entry = _bootstrap(ident, joint, keys, grams, rows, gamma) if boot else _jacobian(ident, joint, keys, grams, rows)
        if not jf.gamma_fitted:
            entry["gamma"] = {"value": jf.gamma, "fixed": True, "ci95": None}
        out["joints"][str(joint)] = entry
        if not boot:
            notes.append(
                f"joint {joint}: fewer than {MIN_RUNS} runs on a path: intervals from the fit's Jacobian, not a bootstrap "
                "over runs (they do not see how the valve departs from the family between currents)"
            )
    out["notes"] = notes
    return out


def _bootstrap(ident, joint, keys, grams, rows, gamma) -> dict:
    jf = ident.joints[joint]
    ps0, z_atm = ident.p_supply_nominal_pa, ident.p_atm_pa / ident.p_supply_nominal_pa
    rng = np.random.default_rng(SEED + joint)
    polys: dict = {k: [] for k in keys}
    gammas, slopes, skipped = [], [], 0
    for _ in range(N_BOOT):
        counts = {k: np.bincount(rng.integers(0, len(grams[k]), len(grams[k])), minlength=len(grams[k])) for k in keys}
        surf = fit_surfaces(grams, rows, gamma, counts)
        if gamma is None and jf.gamma_fitted and not surf.gamma_fitted:
            skipped += 1  # a draw of one current per path cannot refit gamma
            continue
        gammas.append(surf.gamma)
        for k in keys:
            polys[k].append(sf.to_poly_w(k[2], surf.ab[k], ps0, z_atm))
        smps = [rg.smp for k in keys for rg, n in zip(grams[k], counts[k]) for _ in range(int(n))]
        slopes.append(sf.orifice_slope(smps))
    entry: dict = {
        "method": f"bootstrap over runs ({len(gammas)} draws of each path's runs with replacement"
        + (f"; {skipped} draws with one current dropped" if skipped else "")
        + ")",
        "gamma": {"value": jf.gamma, "ci95": _ci(np.asarray(gammas))},
        "orifice_area_m2_per_ma": {"value": jf.orifice_area_m2_per_ma, "ci95": _ci(np.asarray(slopes))},
    }
    for k in keys:
        entry.setdefault(k[1], {})[k[2]] = {"poly_w": list(jf.paths[k[1:]].poly_w), "ci95": _ci(np.asarray(polys[k]))}
    return entry


def _jacobian(ident, joint, keys, grams, rows) -> dict:
    jf = ident.joints[joint]
    ps0, z_atm = ident.p_supply_nominal_pa, ident.p_atm_pa / ident.p_supply_nominal_pa
    z = 1.959964
    entry: dict = {"method": "the fit's Jacobian (linear least squares at the fitted gamma; samples correlated over the window)"}
    sse_total, n_total, window = 0.0, 0, 1
    for k in keys:
        gram, rhs, uu = sf.path_normal(grams[k], jf.gamma)
        ab = sf.fit_path(grams[k], jf.gamma, rows[k])[0]
        sse = max(float(uu - 2 * rhs @ ab + ab @ gram @ ab), 0.0)
        n = sum(rg.n for rg in grams[k])
        window = max(window, *(rg.smp.window for rg in grams[k]))
        sse_total, n_total = sse_total + sse, n_total + n
        cov_ab = window * sse / max(n - 2, 1) * np.linalg.pinv(gram)
        t = sf.poly_matrix(k[2], ps0, z_atm)
        sd = np.sqrt(np.maximum(np.diag(t @ cov_ab @ t.T), 0.0))
        poly = np.asarray(jf.paths[k[1:]].poly_w)
        entry.setdefault(k[1], {})[k[2]] = {"poly_w": poly.tolist(), "ci95": np.stack([poly - z * sd, poly + z * sd], 1).tolist()}
    # orifice slope: least squares through the origin, the same correlation inflation
    smps = [rg.smp for k in keys for rg in grams[k]]
    b = np.concatenate([abs(s.current_ma) * s.orifice_w_per_m2[s.moving] for s in smps])
    y = np.concatenate([s.u_w[s.moving] for s in smps])
    res = y - jf.orifice_area_m2_per_ma * b
    sd_slope = float(np.sqrt(window * float(res @ res) / max(len(y) - 1, 1) / max(float(b @ b), 1e-300)))
    entry["orifice_area_m2_per_ma"] = {
        "value": jf.orifice_area_m2_per_ma,
        "ci95": [jf.orifice_area_m2_per_ma - z * sd_slope, jf.orifice_area_m2_per_ma + z * sd_slope],
    }
    if jf.gamma_fitted:  # the profile of the summed SSE over gamma
        grid = np.linspace(*sf.GAMMA_SEARCH, 381)
        prof = np.array([sum(sf.fit_path(grams[k], g, rows[k])[1] for k in keys) for g in grid])
        sigma2 = sse_total / max(n_total - 2 * len(keys) - 1, 1)
        inside = grid[prof <= prof.min() + CHI2_1_95 * window * sigma2]
        entry["gamma"] = {"value": jf.gamma, "ci95": [float(min(inside.min(), jf.gamma)), float(max(inside.max(), jf.gamma))]}
    return entry
