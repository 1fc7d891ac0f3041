"""Where the gap lies: subsystem, joints, frequency band and operating condition.

Everything is measured against the bundle's base model (the nominal model with any known
effects). The subsystem and joints come from the gap itself (the largest subsystem; the joints whose
gap is at least half the largest). The band and the condition come from the *one-step*
residual of that subsystem on those joints (the differentiated chamber pressure minus the
model's rate, or the torque error), over every sample of every run:

- band: the Welch spectrum of the residual minus that of the noise alone (the same filters
  applied to white noise at the estimated level); the band holds the central 80 % of the
  excess power;
- condition: samples are labelled by operating condition (high currents, fast changes of
  current, valve at null, velocity reversals, fast motion, rest, contact); the condition
  reported is the one whose samples carry the largest excess of mean square residual over
  the average, among those that cover at least 5 % of the samples.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import welch

from lab.diagnosis.bundle import CHAMBER_JOINT, Bundle
from lab.diagnosis.chamber import RATE_WINDOW_S
from lab.diagnosis.data import savgol

#: without an effect in the verdict, a largest subsystem gap below this is not located (half a
#: percent of the signal's spread beyond the sensor noise: where there is nothing to find)
MIN_GAP = 0.005

CONDITIONS = {
    "high_current": "high currents (|i| > 7 mA)",
    "fast_current": "fast changes of current",
    "null": "valve near null (|i| < 0.5 mA)",
    "reversal": "velocity reversals",
    "motion": "fast motion",
    "rest": "rest (joint still, valve near null)",
    "contact": "contact with the table",
}


def _conditions(bundle: Bundle, n: int, joints: list[int]) -> dict[str, np.ndarray]:
    run = bundle.runs[n]
    c = bundle.chambers[n]
    g = bundle.rigids[n]
    i = np.abs(run.i[:, joints])
    di = np.abs(savgol(run.i, 0.02, run.dt, deriv=1)[:, joints])
    fast_cut = np.quantile(np.concatenate([np.abs(savgol(r.i, 0.02, r.dt, deriv=1)).ravel() for r in bundle.runs]), 0.8)
    qd = np.abs(c.qd[:, joints])
    sign_change = np.zeros_like(qd, dtype=bool)
    lag = max(1, int(round(0.1 / run.dt)))
    for k, j in enumerate(joints):
        s = np.sign(c.qd[:, j])
        flips = np.nonzero(s[1:] * s[:-1] < 0)[0]
        for f in flips:
            sign_change[max(0, f - lag) : f + lag, k] = True
    moving = [j in run.free for j in joints]
    out = {
        "high_current": (i > 7.0).any(axis=1),
        "fast_current": (di > max(fast_cut, 1e-9)).any(axis=1),
        "null": (i < 0.5).all(axis=1),
        "reversal": (sign_change & np.array(moving)[None, :]).any(axis=1),
        "motion": ((qd > 0.3) & np.array(moving)[None, :]).any(axis=1),
        "rest": ((qd < 0.01).all(axis=1) & (i < 0.5).all(axis=1)),
        "contact": g.in_contact.copy(),
    }
    return out


def _residuals(bundle: Bundle, subsystem: str, joints: list[int]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Per run: (residual (n, k), noise-only residual (n, k), sample rate)."""
    out = []
    rng = np.random.default_rng(0)
    for n, (c, g) in enumerate(zip(bundle.chambers, bundle.rigids)):
        if subsystem in ("valve_flow", "chamber"):
            cols = np.isin(CHAMBER_JOINT, joints)
            res = c.rate_residual(**bundle.base_inputs[n])[:, cols]
            sigma = c.run.pressure_noise_pa[cols]
            noise = savgol(rng.standard_normal((c.n, int(cols.sum()))) * sigma, RATE_WINDOW_S, c.dt, deriv=1)
        else:
            js = [j for j in joints if j in g.free]
            if not g.usable or not js:
                continue
            err = bundle.base_rigid[n]
            res = err[:, js]
            if subsystem == "tip_force":
                res = g.tip_errors(err)
                res = np.where(np.isnan(res), 0.0, res)
            noise = np.zeros_like(res)
        valid = np.zeros(c.n, dtype=bool)
        edge = int(round(0.05 / c.dt)) + 1
        valid[edge:-edge] = True
        out.append((np.where(valid[:, None], res, 0.0), np.where(valid[:, None], noise, 0.0), 1.0 / c.dt))
    return out


def _band(series) -> list[float] | None:
    excess_f, excess_p = [], []
    for res, noise, fs in series:
        nper = int(min(len(res), 2 ** int(np.log2(max(2.0 * fs, 64)))))
        f, p = welch(res, fs=fs, nperseg=nper, axis=0)
        _, q = welch(noise, fs=fs, nperseg=nper, axis=0)
        excess_f.append(f)
        excess_p.append(np.maximum(p.sum(axis=1) - q.sum(axis=1), 0.0) * (f[1] - f[0]))
    if not excess_f:
        return None
    f = np.concatenate(excess_f)
    p = np.concatenate(excess_p)
    order = np.argsort(f)
    f, p = f[order], p[order]
    total = p.sum()
    if total <= 0:
        return None
    cum = np.cumsum(p) / total
    lo = float(f[np.searchsorted(cum, 0.1)])
    hi = float(f[min(np.searchsorted(cum, 0.9), len(f) - 1)])
    return [round(lo, 2), round(max(hi, lo), 2)]


def locate(bundle: Bundle, nominal: dict, found: bool = True) -> dict:
    """The ``where`` entry of diagnosis.json; ``found``: the verdict names an effect. Without
    one, a largest subsystem gap below :data:`MIN_GAP` is no notable departure: the entry names
    that subsystem (DIAGNOSIS.md's ``subsystem`` is one of the four), no joint, band or condition,
    and says so in ``note``."""
    subs = {k: v for k, v in nominal["by_subsystem"].items() if v is not None}
    nowhere = {"subsystem": None, "joints": [], "band_hz": None, "condition": None}
    if not subs or max(subs.values()) <= 0.0:
        return nowhere
    subsystem = max(subs, key=subs.get)
    if not found and subs[subsystem] < MIN_GAP:
        largest = f"{subsystem}'s {subs[subsystem]:.2g}"
        note = f"no notable departure from the baseline: the largest gap, {largest}, is below {MIN_GAP:g}"
        return {**nowhere, "subsystem": subsystem, "note": note}
    by_joint = {int(k) - 1: v for k, v in nominal["by_joint"].items() if v is not None}
    top = max(by_joint.values()) if by_joint else 0.0
    joints = sorted(j for j, v in by_joint.items() if top > 0 and v >= 0.5 * top)
    series = _residuals(bundle, subsystem, joints or [0, 1, 2])
    band = _band(series)
    # condition: mean square residual per condition, relative to the overall mean square
    score: dict[str, list[float]] = {k: [0.0, 0.0] for k in CONDITIONS}
    total_sq = total_n = 0.0
    k_series = 0
    for n in range(len(bundle.runs)):
        if subsystem not in ("valve_flow", "chamber"):
            g = bundle.rigids[n]
            if not g.usable or not [j for j in joints if j in g.free]:
                continue
        res, noise, _ = series[k_series]
        k_series += 1
        sq = np.maximum(np.sum(res**2, axis=1) - np.sum(noise**2, axis=1), 0.0)
        conds = _conditions(bundle, n, joints or [0, 1, 2])
        total_sq += float(sq.sum())
        total_n += len(sq)
        for name, mask in conds.items():
            score[name][0] += float(sq[mask].sum())
            score[name][1] += float(mask.sum())
    condition = None
    if total_sq > 0:
        mean = total_sq / total_n
        ratios = {k: (s / cnt) / mean for k, (s, cnt) in score.items() if cnt >= 0.05 * total_n}
        if ratios:
            best = max(ratios, key=ratios.get)
            condition = CONDITIONS[best] if ratios[best] > 1.2 else "throughout the runs"
    return {"subsystem": subsystem, "joints": [j + 1 for j in joints], "band_hz": band, "condition": condition}
