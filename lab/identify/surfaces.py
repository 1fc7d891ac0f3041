"""The physically valid quadratic surfaces (15)-(16) and the orifice law (14), fitted to flow samples.

Per (joint, chamber, direction) path, in the nominal-supply frame (``x = p ps0/ps`` and
``u ps0/ps`` for a fill, MODEL.md §4.3's homogeneity; ``z = x / ps0``):

    fill:     u = h(s) (1 - z)        (a + b z)      zero at the supply pressure,
    exhaust:  u = h(s) (z - z_atm)   (a + b z)      zero at atmospheric pressure,

with ``h(s) = (1+gamma) s - gamma s^2``. Both are the paper's quadratic ``h(s)(c0 + c1 p + c2 p^2)``
with one root placed where no air can flow (MODEL.md's own (15)-(16) have it there); ``a`` and
``b`` [W] are fitted by least squares under the constraint that the flow is monotone in pressure
over [P_atm, P_s0] (falling for a fill, rising for an exhaust): the slope is linear in ``z``, so two
linear inequalities at the ends of the range, solved exactly (the 2-D active sets). A surface
so made never pushes a chamber past the supply or below atmosphere.

Every run weighs the same (each sample ``1/(n_k peak_k^2)``: ``n_k`` samples of run ``k`` whose
largest flow is ``peak_k``), so a long low-current run does not outweigh a short high-current one
and each current is fitted relative to its own flow, as the misfits are measured. The fit uses
each run's samples while the pressure moves (:data:`lab.identify.samples.END_BAND`); the flat ends
are pinned by the roots. For fixed gamma the problem is linear, so each run is reduced once to its
2x2 normal equations (:class:`RunGram`); gamma is a bounded 1-D search on their sum, and a
bootstrap over runs or a held-out fold only re-adds them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from lab.identify.samples import RunSamples

GAMMA_DEFAULT = 0.15  #: gamma when fixed, or when a joint's runs cannot identify it [-]
GAMMA_SEARCH = (-0.95, 0.95)  #: bounds of the fitted gamma: h monotone on [0, 1] needs |gamma| < 1 [-]


def current_shape(s, gamma: float):
    """h(s) = (1+gamma) s - gamma s^2 (ROBOT_SPEC.md), vectorised."""
    return ((1.0 + gamma) - gamma * s) * s


def nominal_z(smp: RunSamples, ps0: float, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(z, r): the samples' pressure in the nominal frame over ps0, and the fill's supply ratio ps/ps0 (1 for exhausts)."""
    sel = slice(None) if mask is None else mask
    if smp.direction == "fill":
        r = smp.ps_pa[sel] / ps0
        return smp.p_pa[sel] / r / ps0, r
    return smp.p_pa[sel] / ps0, np.ones_like(smp.p_pa[sel])


def basis(direction: str, z: np.ndarray, z_atm: float) -> np.ndarray:
    """The two columns of (a, b) at full current, shape (n, 2)."""
    root = (1.0 - z) if direction == "fill" else (z - z_atm)
    return np.column_stack([root, root * z])


def monotone_rows(direction: str, z_atm: float) -> np.ndarray:
    """M with M (a, b) <= 0 iff the flow is monotone in the pressure over [z_atm, 1]."""
    if direction == "fill":  # d/dz (1-z)(a+bz) = -a + b - 2 b z <= 0 at both ends
        return np.array([[-1.0, 1.0 - 2.0 * z_atm], [-1.0, -1.0]])
    return np.array([[-1.0, -z_atm], [-1.0, -(2.0 - z_atm)]])  # d/dz (z-za)(a+bz) = a + b (2z - za) >= 0


def to_poly_w(direction: str, ab, ps0: float, z_atm: float) -> tuple[float, float, float]:
    """(c0 [W], c1 [W/Pa], c2 [W/Pa^2]) of u/h = c0 + c1 p + c2 p^2 at the nominal supply."""
    return tuple(float(x) for x in poly_matrix(direction, ps0, z_atm) @ np.asarray(ab, dtype=float))  # type: ignore[return-value]


def poly_matrix(direction: str, ps0: float, z_atm: float) -> np.ndarray:
    """T with (c0, c1, c2) = T (a, b)."""
    if direction == "fill":  # (1 - z)(a + b z) = a + (b - a) z - b z^2
        return np.array([[1.0, 0.0], [-1.0 / ps0, 1.0 / ps0], [0.0, -1.0 / ps0**2]])
    return np.array([[-z_atm, 0.0], [1.0 / ps0, -z_atm / ps0], [0.0, 1.0 / ps0**2]])  # (z - za)(a + b z)


def solve_monotone(gram: np.ndarray, rhs: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """argmin c^T G c - 2 g^T c subject to rows c <= 0 (a cone in 2-D): the best feasible KKT candidate."""
    tol = 1e-12 * max(float(np.trace(gram)), 1e-300)
    cands = [np.zeros(2)]
    try:
        cands.append(np.linalg.solve(gram, rhs))
    except np.linalg.LinAlgError:
        pass
    for m in rows:
        n = np.array([-m[1], m[0]])  # the line m . c = 0
        den = float(n @ gram @ n)
        if den > tol:
            cands.append(n * float(n @ rhs) / den)
    scale = np.abs(rows).sum(axis=1)
    best, cost = cands[0], 0.0
    for c in cands[1:]:
        if np.all(rows @ c <= 1e-9 * scale * max(float(np.max(np.abs(c))), 1.0)):
            f = float(c @ gram @ c - 2.0 * rhs @ c)
            if f < cost:
                best, cost = c, f
    return best


@dataclass(frozen=True, eq=False)
class RunGram:
    """One run reduced to its weighted normal equations at h = 1 (the design is h(s) r B)."""

    smp: RunSamples
    s: float
    gram: np.ndarray  #: sum w (rB)^T (rB), (2, 2)
    rhs: np.ndarray  #: sum w (rB)^T u, (2,)
    uu: float  #: sum w u^2
    n: int  #: samples used

    @classmethod
    def of(cls, smp: RunSamples, ps0: float, z_atm: float) -> RunGram:
        m = smp.moving
        z, r = nominal_z(smp, ps0, m)
        a = r[:, None] * basis(smp.direction, z, z_atm)
        u = smp.u_w[m]
        peak = max(float(np.max(np.abs(u))), 1e-12)
        w = 1.0 / (len(u) * peak**2)
        return cls(smp, smp.s, w * (a.T @ a), w * (a.T @ u), w * float(u @ u), len(u))


def path_normal(
    grams: Sequence[RunGram], gamma: float, counts: Sequence[float] | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """(G, g, e) of a path at ``gamma``, runs counted ``counts`` times (a bootstrap draw), default once."""
    counts = counts if counts is not None else [1.0] * len(grams)
    gram, rhs, uu = np.zeros((2, 2)), np.zeros(2), 0.0
    for rg, k in zip(grams, counts):
        if k:
            h = float(current_shape(rg.s, gamma))
            gram += k * h * h * rg.gram
            rhs += k * h * rg.rhs
            uu += k * rg.uu
    return gram, rhs, uu


def fit_path(grams: Sequence[RunGram], gamma: float, rows: np.ndarray, counts=None) -> tuple[np.ndarray, float]:
    """((a, b), weighted SSE) of one path at ``gamma``."""
    gram, rhs, uu = path_normal(grams, gamma, counts)
    ab = solve_monotone(gram, rhs, rows)
    return ab, max(float(uu - 2.0 * rhs @ ab + ab @ gram @ ab), 0.0)


def fit_gamma(paths: Sequence[tuple[Sequence[RunGram], np.ndarray]], counts=None) -> float:
    """The gamma in :data:`GAMMA_SEARCH` that minimises the summed SSE of ``paths`` ((grams, rows) each)."""
    counts = counts or [None] * len(paths)

    def total(g: float) -> float:
        return sum(fit_path(gr, g, rows, c)[1] for (gr, rows), c in zip(paths, counts))

    lo, hi = GAMMA_SEARCH
    res = minimize_scalar(total, bounds=(lo, hi), method="bounded", options={"xatol": 1e-5})
    best = float(res.x)
    for edge in (lo, hi):  # the bounded search never evaluates the bounds themselves
        if total(edge) < total(best):
            best = edge
    return best


def surface_w(smp: RunSamples, poly_w, gamma: float, ps0: float) -> np.ndarray:
    """The surface's flow at every sample of ``smp`` (the measured frame: u = r h poly(p/r)) [W]."""
    z, r = nominal_z(smp, ps0)
    x = z * ps0
    c = poly_w
    return r * current_shape(smp.s, gamma) * (c[0] + (c[1] + c[2] * x) * x)


def ls_scale(basis_: np.ndarray, y: np.ndarray) -> float:
    """The least-squares factor k of y ~ k basis (0 for a zero basis)."""
    den = float(np.dot(basis_, basis_))
    return float(np.dot(basis_, y)) / den if den > 0 else 0.0


def orifice_slope(samples: Sequence[RunSamples]) -> float:
    """(14) with A_e = slope |i|: the least-squares slope over the moving samples of ``samples`` [m^2/mA]."""
    b = np.concatenate([abs(s.current_ma) * s.orifice_w_per_m2[s.moving] for s in samples])
    return ls_scale(b, np.concatenate([s.u_w[s.moving] for s in samples]))


def rms_pct(residual: np.ndarray, peak: float) -> float:
    return 100.0 * float(np.sqrt(np.mean(residual**2))) / peak if peak > 0 else float("nan")
