"""Seal friction of measured cylinders: the lab's friction laws fitted and tested on a held-out pressure.

Each friction run holds the chamber at a constant gauge pressure ``p`` while the rod is pushed in
and pulled out; the load cell measures

    F = A_eff p + F_f(v, p),

with ``A_eff`` the effective piston area (fitted: the seal's contact line is not the bore) and
``F_f`` the seal friction of MODEL.md §7.1, evaluated by the plant's own function
:func:`lab.sim.effects.friction.stribeck_friction`:

    F_f = [F_C + mu_L |A_eff p| + (F_S - F_C) exp(-(v/v_s)^2)] tanh(v/v_eps) + b v.

The candidate models are Coulomb friction (``F_C`` and the tanh smoothing ``v_eps`` only, the
baseline) plus every combination of three physical effects: ``viscous`` (b: friction grows with
speed), ``stribeck`` (F_S >= F_C and v_s: friction falls from breakaway as speed grows) and
``load`` (mu_L: friction grows with pressure, the seal term of §7.1). Given ``v_eps`` and ``v_s``
the law is linear in (A_eff, F_C, F_S - F_C, b, mu_L A_eff); those are fitted by non-negative
least squares (a negative viscous or Stribeck term is not friction, and the plant rejects it), the
two speeds by a bounded search (a grid, then Nelder-Mead). Every pressure file weighs the same.

:func:`analyse_seal` fits every model on all pressures but the held-out one, predicts the force at
the held-out pressure, ranks the models by held-out RMS error, and says which effect, added alone
to Coulomb friction, removes most of the gap between Coulomb and the best model.
:func:`scaled_to_arm` scales a fitted seal to the arm's 76.2 mm bore (friction per unit of seal
perimeter) and turns it into joint torques with the plant's :class:`~lab.sim.effects.friction.Friction`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize, nnls

from lab.params import RobotParams, load_params
from lab.realdata.intervals import Z95, residual_inflation
from lab.realdata.readers import RealDataError, Resampled
from lab.sim.effects.friction import Friction, stribeck_friction

EFFECTS: tuple[str, ...] = ("viscous", "stribeck", "load")
EFFECT_WORDS: dict[str, str] = {
    "viscous": "friction grows with speed (viscous b v)",
    "stribeck": "friction falls from breakaway as speed grows (Stribeck F_S, v_s)",
    "load": "friction grows with pressure (seal term mu_L |A p| of MODEL.md §7.1)",
}
#: Every model: Coulomb friction plus a subset of EFFECTS, simplest first.
MODELS: tuple[tuple[str, ...], ...] = tuple(c for n in range(len(EFFECTS) + 1) for c in itertools.combinations(EFFECTS, n))
BASELINE = "coulomb"
SMOOTHING_BOUNDS_M_S = (5e-5, 2e-3)  #: tanh smoothing v_eps: 0.05-2 mm/s, below the sliding speeds (5-15 mm/s)
STRIBECK_BOUNDS_M_S = (1e-3, 2e-2)  #: v_s: 1-20 mm/s (MODEL.md §7.1: 5-10 mm/s)
SEARCH_STEP = 2  #: the speeds are searched on every 2nd sample (the differentiator smooths over 11), then all are fitted
MOVING_M_S = 1e-3  #: |v| above this is sliding, for the direction check and the plots
MIN_SHARE_EACH_WAY = 0.05  #: a run must slide each way for at least this share of its samples
ARM_BORE_M = 0.0762  #: our arm's bore, ROBOT_SPEC.md (checked against lab.params in the tests)
REPORT_SPEED_M_S = 0.01  #: piston speed of the scaled sliding torques [m/s]
DRIFT_NOTE = 0.1  #: a friction band that changes by more than this share over a run gets a note
AREA_SPREAD = 0.25  #: a file whose force/pressure ratio is this share off its seal's others (or the bore's) is flagged
CORRELATION_LIMIT = 0.95  #: two parameters correlated beyond this cannot be told apart by the data
HOLDOUT_RATIO = 10.0  #: a held-out error this many times the fit's (or the noise) gets a warning

#: MODEL.md §7.1's plausible ranges for the arm's piston seal (at the piston, and at the joints).
MODEL_RANGES: dict[str, tuple[float, float]] = {
    "coulomb_n": (40.0, 60.0),
    "static_n": (70.0, 100.0),
    "stribeck_m_s": (5e-3, 10e-3),
    "viscous_n_s_m": (100.0, 300.0),
    "load_coeff": (0.01, 0.03),
    "tau_c_nm_j1_j2": (1.3, 1.9),
    "tau_c_nm_j3": (0.6, 0.85),
}


def model_name(effects: tuple[str, ...]) -> str:
    return "+".join((BASELINE, *effects))


def model_effects(name: str) -> tuple[str, ...]:
    parts = tuple(name.split("+"))
    if parts[0] != BASELINE or any(p not in EFFECTS for p in parts[1:]):
        raise ValueError(f"unknown friction model {name!r}")
    return parts[1:]


class SealSkipped(RealDataError):
    """A seal whose runs cannot give a held-out test (no run at that pressure, too few others)."""


@dataclass(frozen=True)
class SealLaw:
    """A fitted seal: the effective area and the parameters of :func:`stribeck_friction` (SI)."""

    area_m2: float
    coulomb_n: float
    static_n: float
    stribeck_m_s: float
    viscous_n_s_m: float
    smoothing_m_s: float
    load_coeff: float  #: mu_L on |A_eff p| [-]

    def friction_n(self, v_m_s, gauge_pa):
        """F_f(v, p) by the plant's law (floats or arrays)."""
        return stribeck_friction(
            v_m_s,
            self.coulomb_n,
            self.static_n,
            self.stribeck_m_s,
            self.viscous_n_s_m,
            self.smoothing_m_s,
            self.load_coeff,
            self.area_m2 * gauge_pa,
        )

    def force_n(self, v_m_s, gauge_pa):
        """The rod force the load cell sees: A_eff p + F_f(v, p)."""
        return self.area_m2 * gauge_pa + self.friction_n(v_m_s, gauge_pa)

    def sliding_n(self, gauge_pa: float) -> float:
        """Coulomb level at pressure ``p``: F_C + mu_L A_eff p [N]."""
        return self.coulomb_n + self.load_coeff * abs(self.area_m2 * gauge_pa)

    def as_dict(self) -> dict:
        return {
            "area_m2": self.area_m2,
            "coulomb_n": self.coulomb_n,
            "static_n": self.static_n,
            "stribeck_m_s": self.stribeck_m_s,
            "viscous_n_s_m": self.viscous_n_s_m,
            "smoothing_m_s": self.smoothing_m_s,
            "load_coeff": self.load_coeff,
        }


@dataclass(frozen=True)
class ModelFit:
    name: str
    effects: tuple[str, ...]
    law: SealLaw
    train_rms_n: float
    holdout_rms_n: float
    on_bound: tuple[str, ...]  #: the fitted speeds that ended on their search bound
    intervals: dict = field(default_factory=dict)  #: 95 % interval [lo, hi] of every fitted parameter (SealLaw names)
    not_identifiable: tuple = ()  #: ({"params": [a, b], "correlation": r, "why": ...}, ...)


@dataclass(frozen=True, eq=False)
class SealAnalysis:
    """What :func:`analyse_seal` found for one seal."""

    seal: str
    bore_mm: float | None  #: nominal bore, None when unknown
    bore_source: str  #: where the nominal bore came from
    runs: tuple[Resampled, ...]
    holdout_bar: float
    train_bar: tuple[float, ...]
    fits: dict[str, ModelFit]
    ranking: tuple[str, ...]  #: model names by held-out RMS, best first
    notes: tuple[str, ...]
    warnings: tuple[str, ...] = ()  #: inputs that look swapped or non-physical (the fit went on)
    noise_n: float = 0.0  #: the load cell's sample noise on the held-out runs [N]; smaller differences are none

    @property
    def best(self) -> ModelFit:
        return self.fits[self.ranking[0]]

    @property
    def baseline(self) -> ModelFit:
        return self.fits[BASELINE]

    @property
    def margin_n(self) -> float:
        """How much lower the best model's held-out RMS is than Coulomb friction's [N]."""
        return self.baseline.holdout_rms_n - self.best.holdout_rms_n

    @property
    def margin_pct(self) -> float:
        base = self.baseline.holdout_rms_n
        return 100.0 * self.margin_n / base if base > 0 else 0.0

    @property
    def beats_coulomb(self) -> bool:
        """Whether the best model's held-out error is lower than Coulomb's by more than the noise."""
        return self.margin_n > self.noise_n

    def reduction_alone_n(self, effect: str) -> float:
        """Held-out RMS of Coulomb minus that of Coulomb + ``effect`` [N] (> 0: the effect helps)."""
        return self.baseline.holdout_rms_n - self.fits[model_name((effect,))].holdout_rms_n

    @property
    def dominant_effect(self) -> str | None:
        """The effect that, added alone to Coulomb friction, lowers the held-out RMS most; None if none
        lowers it by more than the noise."""
        best = max(EFFECTS, key=self.reduction_alone_n)
        return best if self.reduction_alone_n(best) > self.noise_n else None

    def holdout_runs(self) -> list[Resampled]:
        return [r for r in self.runs if r.run.nominal_bar == self.holdout_bar]

    def train_runs(self) -> list[Resampled]:
        return [r for r in self.runs if r.run.nominal_bar != self.holdout_bar]

    @property
    def nominal_area_m2(self) -> float | None:
        return None if self.bore_mm is None else math.pi * (self.bore_mm * 1e-3) ** 2 / 4.0


# --------------------------------------------------------------------------------- fits


class _Data:
    """The stacked samples of some runs, each run weighted 1/n (every pressure weighs the same)."""

    def __init__(self, runs: list[Resampled], step: int = 1) -> None:
        self.v = np.concatenate([r.velocity_m_s[::step] for r in runs])
        self.p = np.concatenate([r.gauge_pa[::step] for r in runs])
        self.f = np.concatenate([r.force_n[::step] for r in runs])
        self.sw = np.concatenate([np.full(len(r.force_n[::step]), 1.0 / math.sqrt(r.n_samples)) for r in runs])


def _columns(effects: tuple[str, ...], v, p, eps: float, vs: float) -> np.ndarray:
    """The law's columns at these speeds, each made by stribeck_friction with one unit parameter:
    area (p), F_C, then F_S - F_C, b, mu_L A_eff as the effects ask."""
    cols = [p, stribeck_friction(v, 1.0, 1.0, vs, 0.0, eps)]
    if "stribeck" in effects:
        cols.append(stribeck_friction(v, 0.0, 1.0, vs, 0.0, eps))
    if "viscous" in effects:
        cols.append(stribeck_friction(v, 0.0, 0.0, vs, 1.0, eps))
    if "load" in effects:
        cols.append(stribeck_friction(v, 0.0, 0.0, vs, 0.0, eps, 1.0, p))
    return np.column_stack(cols)


def _solve(effects: tuple[str, ...], d: _Data, eps: float, vs: float) -> tuple[float, np.ndarray]:
    """Weighted non-negative least squares at fixed speeds: (weighted SSE, coefficients).

    Solved on the normal equations, scaled to unit diagonal: with G = R^T R (Cholesky), the
    least-squares problem is ||R c - R^-T X^T y||, which NNLS solves exactly as on X itself.
    """
    x = _columns(effects, d.v, d.p, eps, vs) * d.sw[:, None]
    y = d.f * d.sw
    gram, rhs = x.T @ x, x.T @ y
    scale = np.sqrt(np.diag(gram))
    scale[scale == 0] = 1.0
    gram_s, rhs_s = gram / np.outer(scale, scale), rhs / scale
    r = np.linalg.cholesky(gram_s + 1e-12 * np.eye(len(scale))).T
    c_s, _ = nnls(r, np.linalg.solve(r.T, rhs_s))
    sse = float(y @ y - 2.0 * c_s @ rhs_s + c_s @ gram_s @ c_s)
    return max(sse, 0.0), c_s / scale


def _law(effects: tuple[str, ...], c: np.ndarray, eps: float, vs: float) -> SealLaw:
    it = iter(c[2:])
    area, coulomb = float(c[0]), float(c[1])
    extra = float(next(it)) if "stribeck" in effects else 0.0
    viscous = float(next(it)) if "viscous" in effects else 0.0
    load = float(next(it)) if "load" in effects else 0.0
    return SealLaw(
        area_m2=area,
        coulomb_n=coulomb,
        static_n=coulomb + extra,
        stribeck_m_s=vs,
        viscous_n_s_m=viscous,
        smoothing_m_s=eps,
        load_coeff=load / area if area > 0 else 0.0,
    )


def fit_law(effects: tuple[str, ...], runs: list[Resampled]) -> tuple[SealLaw, tuple[str, ...]]:
    """Fit the model ``coulomb + effects`` to ``runs``; return the law and which speeds ended on a bound."""
    coarse, full = _Data(runs, SEARCH_STEP), _Data(runs)
    lo = np.log([SMOOTHING_BOUNDS_M_S[0], STRIBECK_BOUNDS_M_S[0]])
    hi = np.log([SMOOTHING_BOUNDS_M_S[1], STRIBECK_BOUNDS_M_S[1]])
    n = 2 if "stribeck" in effects else 1
    lo, hi = lo[:n], hi[:n]
    default_vs = math.sqrt(STRIBECK_BOUNDS_M_S[0] * STRIBECK_BOUNDS_M_S[1])  # unused without Stribeck

    def speeds(z) -> tuple[float, float]:
        z = np.clip(z, lo, hi)
        return float(np.exp(z[0])), float(np.exp(z[1])) if n == 2 else default_vs

    def cost(z) -> float:
        return _solve(effects, coarse, *speeds(z))[0]

    grid = itertools.product(*(np.linspace(a, b, k) for a, b, k in zip(lo, hi, (7, 6))))
    start = min((np.array(z) for z in grid), key=cost)
    options = {"xatol": 0.02, "fatol": 1e-6 * cost(start)}
    res = minimize(cost, start, method="Nelder-Mead", bounds=list(zip(lo, hi)), options=options)
    z = np.clip(res.x if res.fun <= cost(start) else start, lo, hi)
    eps, vs = speeds(z)
    _, c = _solve(effects, full, eps, vs)
    names = ("smoothing_m_s", "stribeck_m_s")[:n]
    on_bound = tuple(name for name, a, b, x in zip(names, lo, hi, z) if min(x - a, b - x) < 0.02)
    return _law(effects, c, eps, vs), on_bound


PARAM_WORDS = {
    "area_m2": "A_eff",
    "coulomb_n": "F_C",
    "static_n": "F_S",
    "viscous_n_s_m": "b",
    "load_coeff": "mu_L",
    "smoothing_m_s": "v_eps",
    "stribeck_m_s": "v_s",
}


def _coefficients(effects: tuple[str, ...], law: SealLaw) -> list[tuple[str, float]]:
    """The linear coefficients of :func:`_columns`, named, from a fitted law."""
    c = [("area_m2", law.area_m2), ("coulomb_n", law.coulomb_n)]
    if "stribeck" in effects:
        c.append(("static_extra_n", law.static_n - law.coulomb_n))
    if "viscous" in effects:
        c.append(("viscous_n_s_m", law.viscous_n_s_m))
    if "load" in effects:
        c.append(("load_n_per_pa", law.load_coeff * law.area_m2))
    return c


def law_intervals(effects: tuple[str, ...], law: SealLaw, runs: list[Resampled]) -> tuple[dict, tuple]:
    """95 % intervals of every fitted parameter of ``law`` on ``runs`` (its training runs), and the
    pairs the data cannot tell apart.

    From the fit's Jacobian: the linear columns of :func:`_columns` and, by finite differences, the
    log speeds v_eps (and v_s); ``cov = inflation s^2 (J^T J)^-1`` on the weighted residual, the
    inflation of :func:`residual_inflation` (the residual of a friction fit is smooth: neighbouring
    samples share it). A non-negative parameter's interval stops at 0. Two parameters whose
    correlation exceeds :data:`CORRELATION_LIMIT` are reported as not identifiable, with it.
    """
    d = _Data(runs)
    eps, vs = law.smoothing_m_s, law.stribeck_m_s
    named = _coefficients(effects, law)
    c = np.array([v for _, v in named])
    x = _columns(effects, d.v, d.p, eps, vs)
    pred = x @ c
    step = 1e-4
    cols = [x, ((_columns(effects, d.v, d.p, eps * math.exp(step), vs) @ c - pred) / step)[:, None]]
    names = [n for n, _ in named] + ["log_smoothing"]
    if "stribeck" in effects:
        cols.append(((_columns(effects, d.v, d.p, eps, vs * math.exp(step)) @ c - pred) / step)[:, None])
        names.append("log_stribeck")
    jac = np.column_stack(cols) * d.sw[:, None]
    res = (d.f - pred) * d.sw
    n, k = jac.shape
    scale = np.linalg.norm(jac, axis=0)
    scale[scale == 0] = 1.0
    js = jac / scale
    s2 = float(res @ res) / max(n - k, 1)
    cov = residual_inflation(d.f - pred, k) * s2 * np.linalg.pinv(js.T @ js) / np.outer(scale, scale)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    at = {name: i for i, name in enumerate(names)}

    def linear(i: int, value: float, nonneg: bool = True) -> list[float]:
        lo, hi = value - Z95 * sd[i], value + Z95 * sd[i]
        return [max(lo, 0.0) if nonneg else lo, hi]

    out = {"area_m2": linear(at["area_m2"], law.area_m2), "coulomb_n": linear(at["coulomb_n"], law.coulomb_n)}
    if "stribeck" in effects:
        i, j = at["coulomb_n"], at["static_extra_n"]
        sd_s = math.sqrt(max(cov[i, i] + cov[j, j] + 2 * cov[i, j], 0.0))
        out["static_n"] = [max(law.static_n - Z95 * sd_s, 0.0), law.static_n + Z95 * sd_s]
        g = at["log_stribeck"]
        out["stribeck_m_s"] = [vs * math.exp(-Z95 * sd[g]), vs * math.exp(Z95 * sd[g])]
        if not law.static_n > law.coulomb_n:  # no Stribeck hump: v_s does nothing, any value fits as well
            out["stribeck_m_s"] = list(STRIBECK_BOUNDS_M_S)
    if "viscous" in effects:
        out["viscous_n_s_m"] = linear(at["viscous_n_s_m"], law.viscous_n_s_m)
    if "load" in effects:
        i, a = at["load_n_per_pa"], at["area_m2"]
        grad = np.zeros(k)
        if law.area_m2 > 0:
            grad[i], grad[a] = 1.0 / law.area_m2, -law.load_coeff / law.area_m2
        sd_l = math.sqrt(max(float(grad @ cov @ grad), 0.0))
        out["load_coeff"] = [max(law.load_coeff - Z95 * sd_l, 0.0), law.load_coeff + Z95 * sd_l]
    g = at["log_smoothing"]
    out["smoothing_m_s"] = [eps * math.exp(-Z95 * sd[g]), eps * math.exp(Z95 * sd[g])]
    flagged = []
    if "stribeck" in effects and not law.static_n > law.coulomb_n:
        flagged.append({"params": ["stribeck_m_s"], "correlation": None, "why": "F_S = F_C: v_s has no effect on the force"})
    public = {"area_m2": "area_m2", "coulomb_n": "coulomb_n", "static_extra_n": "static_n", "viscous_n_s_m": "viscous_n_s_m"}
    public |= {"load_n_per_pa": "load_coeff", "log_smoothing": "smoothing_m_s", "log_stribeck": "stribeck_m_s"}
    for i, j in itertools.combinations(range(k), 2):
        if "log_stribeck" in (names[i], names[j]) and flagged:
            continue  # v_s already reported as without effect
        den = math.sqrt(cov[i, i] * cov[j, j])
        r = float(cov[i, j] / den) if den > 0 else 0.0
        if abs(r) > CORRELATION_LIMIT:
            a, b = public[names[i]], public[names[j]]
            why = (
                "the piston slides at nearly one speed, so a constant force and one growing with speed look the same"
                if {a, b} == {"coulomb_n", "viscous_n_s_m"}
                else "the data move them together"
            )
            flagged.append({"params": [a, b], "correlation": r, "why": why})
    return out, tuple(flagged)


def rms_n(law: SealLaw, runs: list[Resampled]) -> float:
    """RMS of measured minus predicted force over all samples of ``runs`` [N]."""
    err = np.concatenate([r.force_n - law.force_n(r.velocity_m_s, r.gauge_pa) for r in runs])
    return float(np.sqrt(np.mean(err**2)))


def check_motion(r: Resampled) -> None:
    """Raise unless the piston slides both ways in the run (friction needs both signs of v)."""
    v = r.velocity_m_s
    for sign, word in ((1, "in"), (-1, "out")):
        share = float(np.mean(sign * v > MOVING_M_S))
        if share < MIN_SHARE_EACH_WAY:
            raise RealDataError(
                f"{r.run.path}: column 5 (position_mm): the piston slides {word} during only {share:.1%} of the samples "
                f"(faster than {MOVING_M_S * 1e3:g} mm/s); a friction run must push in and pull out"
            )


def force_noise_n(runs: list[Resampled]) -> float:
    """The load cell's sample noise [N]: a robust spread of the sample-to-sample force steps (MAD of
    the first differences within segments, over sqrt 2); the force itself moves little in 10 ms."""
    steps = np.concatenate([np.diff(seg.force_n) for r in runs for seg in r.segments])
    if steps.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(steps - np.median(steps))) / math.sqrt(2.0))


def check_inputs(seal: str, runs: list[Resampled], bore_mm: float | None) -> list[str]:
    """Refuse runs without a force signal or whose force falls with pressure everywhere (RealDataError);
    return warnings for files whose force/pressure ratio is off the seal's others or the bore's."""
    for r in runs:
        f = r.run.force_n
        if float(np.ptp(f)) == 0.0:
            raise RealDataError(f"{r.run.path}: column 7 (force_n) is {f[0]:g} N in every row: no load-cell signal to fit")
    ratios = {}
    for r in runs:
        p = float(np.median(r.run.gauge_pa))
        if p > 0.2e5:  # below 0.2 bar gauge the pressure force is too small to compare
            ratios[r.run.path] = float(np.median(r.run.force_n)) / p
    if ratios and all(v <= 0 for v in ratios.values()):
        raise RealDataError(
            f"seal {seal!r}: column 7 (force_n): the rod force falls as the pressure rises in every file "
            f"(median force {min(float(np.median(r.run.force_n)) for r in runs):.1f} N): is its sign flipped?"
        )
    warnings = []
    nominal = None if bore_mm is None else math.pi * (bore_mm * 1e-3) ** 2 / 4.0
    for r in runs:
        median = float(np.median(r.gauge_pa)) / 1e5
        if abs(median - r.run.nominal_bar) > 0.25 + 0.1 * r.run.nominal_bar:
            warnings.append(
                f"{r.run.path.name}: the median gauge pressure (column 6) is {median:.2f} bar, its name says "
                f"{r.run.nominal_bar:g}: wrong file name, or the columns swapped?"
            )
        if r.run.path not in ratios:
            continue
        ratio = ratios[r.run.path]
        others = [v for k, v in ratios.items() if k != r.run.path and v > 0]
        ref, what = (float(np.median(others)), "the seal's other files") if len(others) >= 2 else (nominal, "the nominal bore")
        if ratio <= 0:
            warnings.append(
                f"{r.run.path.name}: the median rod force (column 7) is {float(np.median(r.run.force_n)):.1f} N at "
                f"{float(np.median(r.run.gauge_pa)) / 1e5:.2f} bar: the force falls as the pressure rises (sign flipped?)"
            )
        elif ref is not None and abs(ratio / ref - 1.0) > AREA_SPREAD:
            warnings.append(
                f"{r.run.path.name}: force over pressure (columns 7 and 6) is {ratio * 1e6:.1f} mm², against "
                f"{ref * 1e6:.1f} mm² for {what}: swapped or scaled columns?"
            )
    return warnings


def analyse_seal(seal: str, runs: list[Resampled], holdout_bar: float, bore_mm: float | None, bore_source: str) -> SealAnalysis:
    """Fit every model of :data:`MODELS` on the pressures but ``holdout_bar``, predict that one (module docstring)."""
    files = ", ".join(str(r.run.path) for r in runs)
    for r in runs:  # the held-out pressure as the names write it
        if math.isclose(r.run.nominal_bar, holdout_bar, rel_tol=0.0, abs_tol=1e-9):
            holdout_bar = r.run.nominal_bar
    held = [r for r in runs if r.run.nominal_bar == holdout_bar]
    train = [r for r in runs if r.run.nominal_bar != holdout_bar]
    have = sorted({r.run.nominal_bar for r in runs})
    if not held:
        raise SealSkipped(f"seal {seal!r}: no run at the held-out {holdout_bar:g} bar (it has {_bars(have)} bar: {files})")
    train_bar = tuple(sorted({r.run.nominal_bar for r in train}))
    if len(train_bar) < 2:
        raise SealSkipped(
            f"seal {seal!r}: the fit needs runs at two or more pressures besides the held-out {holdout_bar:g} bar "
            f"(it has {_bars(have)} bar: {files})"
        )
    for r in runs:
        check_motion(r)
    warnings = check_inputs(seal, runs, bore_mm)
    notes: list[str] = []
    fits: dict[str, ModelFit] = {}
    for effects in MODELS:
        law, on_bound = fit_law(effects, train)
        if not law.area_m2 > 0:
            raise RealDataError(
                f"seal {seal!r} ({files}): column 7 (force_n): the rod force does not grow with the pressure "
                f"(the fitted effective area is {law.area_m2:g} m^2): is the force's sign flipped, or the columns swapped?"
            )
        name = model_name(effects)
        intervals, flagged = law_intervals(effects, law, train)
        fits[name] = ModelFit(name, effects, law, rms_n(law, train), rms_n(law, held), on_bound, intervals, flagged)
    ranking = tuple(sorted(fits, key=lambda n: (round(fits[n].holdout_rms_n, 3), len(fits[n].effects))))  # ties: simpler first
    noise = force_noise_n(held)
    a = SealAnalysis(seal, bore_mm, bore_source, tuple(runs), holdout_bar, train_bar, fits, ranking, (), (), noise)
    if a.best.holdout_rms_n > HOLDOUT_RATIO * max(a.best.train_rms_n, noise):
        warnings.append(
            f"the held-out {holdout_bar:g} bar run is predicted {a.best.holdout_rms_n / max(a.best.train_rms_n, noise):.0f}x "
            f"worse than the fitted ones ({a.best.holdout_rms_n:.1f} against {a.best.train_rms_n:.2f} N RMS): "
            "is it the same seal, are its columns right?"
        )
    area = a.best.law.area_m2
    if a.nominal_area_m2 is not None:
        ratio = area / a.nominal_area_m2
        if abs(ratio - 1.0) > 0.1:
            notes.append(
                f"the fitted effective area is {100 * (ratio - 1):+.1f} % off the nominal {bore_mm:g} mm bore: is the bore right?"
            )
    for r in runs:
        drift = band_drift(r)
        if drift is not None and abs(drift) > DRIFT_NOTE:
            notes.append(
                f"{r.run.path.name}: the friction band (push minus pull, halved) changes by {100 * drift:+.0f} % from the "
                "first to the last fifth of the run: the seal is not stationary (running in, warming)"
            )
    shown = list(dict.fromkeys((BASELINE, a.best.name)))
    smooth = [n for n in shown if "smoothing_m_s" in fits[n].on_bound]
    if smooth:
        notes.append(
            f"the tanh smoothing v_eps ended on its bound ({1e3 * SMOOTHING_BOUNDS_M_S[1]:g} mm/s) in {' and '.join(smooth)}: "
            "the measured reversals are smoother than a velocity law allows (pre-sliding over 0.2-0.4 mm, SOURCE.md; "
            "MODEL.md §7.1's LuGre or Karnopp models would describe them)"
        )
    for n in shown:
        if "stribeck_m_s" in fits[n].on_bound:
            notes.append(f"{n}: the Stribeck speed v_s ended on its search bound {list(STRIBECK_BOUNDS_M_S)} m/s")
    for n in shown:
        for flag in fits[n].not_identifiable:
            which = " and ".join(PARAM_WORDS[x] for x in flag["params"])
            r = "" if flag["correlation"] is None else f" (correlation {flag['correlation']:+.2f})"
            notes.append(f"{n}: {which} {'is' if len(flag['params']) == 1 else 'are'} not identifiable{r}: {flag['why']}")
    return SealAnalysis(
        seal, bore_mm, bore_source, tuple(runs), holdout_bar, train_bar, fits, ranking, tuple(notes), tuple(warnings), noise
    )


def band_drift(r: Resampled) -> float | None:
    """Relative change of the friction half-band (median push force minus median pull force, halved:
    free of the area) from the first to the last fifth of the run; None without sliding both ways."""
    t, v, f = r.t_s, r.velocity_m_s, r.force_n
    edges = np.quantile(t, [0.0, 0.2, 0.8, 1.0])
    bands = []
    for lo, hi in ((edges[0], edges[1]), (edges[2], edges[3])):
        sel = (t >= lo) & (t <= hi)
        push, pull = f[sel & (v > MOVING_M_S)], f[sel & (v < -MOVING_M_S)]
        if len(push) < 10 or len(pull) < 10:
            return None
        bands.append(0.5 * (float(np.median(push)) - float(np.median(pull))))
    return bands[1] / bands[0] - 1.0 if bands[0] > 0 else None


def _bars(values) -> str:
    return ", ".join(f"{v:g}" for v in values)


# ------------------------------------------------------------------------- our arm's bore


def scaling_bore_m(a: SealAnalysis, law: SealLaw) -> tuple[float, str]:
    """The bore the seal's perimeter is taken from: the nominal one, else the circle of A_eff."""
    if a.bore_mm is not None:
        return a.bore_mm * 1e-3, "nominal bore"
    return math.sqrt(4.0 * law.area_m2 / math.pi), "circle of the fitted effective area"


def scaled_to_arm(law: SealLaw, bore_m: float, pressures_bar, params: RobotParams | None = None) -> dict:
    """The seal scaled to the arm's bore, friction per unit of seal perimeter (s = D_arm / D):

    F_C, F_S and b scale by s; mu_L (friction over the pressure force, which grows as D^2) by 1/s;
    v_s and v_eps stay. The result is turned into the plant's joint friction with
    :meth:`Friction.from_piston` (tau = r F at each joint) and reported beside MODEL.md §7.1's ranges.
    """
    params = params or load_params()
    d_arm = params.cylinders[0].bore_m
    area_arm = params.cylinders[0].area_m2
    s = d_arm / bore_m
    scaled = {
        "coulomb_n": s * law.coulomb_n,
        "static_n": s * law.static_n,
        "stribeck_m_s": law.stribeck_m_s,
        "viscous_n_s_m": s * law.viscous_n_s_m,
        "smoothing_m_s": law.smoothing_m_s,
        "load_coeff": law.load_coeff / s,
    }
    effect = Friction.from_piston(params, **scaled)
    radii = [c.pulley_radius_m for c in params.cylinders]
    sliding = {}
    for bar in pressures_bar:
        dp = bar * 1e5
        torques = [effect.joint_torque_nm(j, REPORT_SPEED_M_S / radii[j], radii[j] * area_arm * dp) for j in range(len(radii))]
        sliding[f"{bar:g}"] = {
            "force_n": torques[0] / radii[0],  # the piston's friction at that speed and pressure difference
            "torque_nm": torques,
        }
    return {
        "bore_m": bore_m,
        "arm_bore_m": d_arm,
        "scale": s,
        "per_perimeter_n_per_m": law.coulomb_n / (math.pi * bore_m),
        "piston": scaled,
        "tau_c_nm": list(effect.coulomb_nm),  # type: ignore[arg-type]
        "pulley_radius_m": radii,
        "sliding_at_bar": sliding,
        "sliding_speed_m_s": REPORT_SPEED_M_S,
        "model_ranges": MODEL_RANGES,
    }
