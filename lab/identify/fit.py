"""Valve identification, the paper's Section IV (MODEL.md §6 E1, DIAGNOSIS.md "Valve identification").

From ``valve_fill`` / ``valve_exhaust`` runs (any mix of joints, chambers and currents) the flow
samples of :mod:`lab.identify.samples` are fitted, per (joint, chamber, fill|exhaust) path, by

- the physically valid quadratic surfaces (15)-(16) of :mod:`lab.identify.surfaces` (zero flow
  where no air can flow, monotone in pressure), with ``gamma`` of ``h(s) = (1+gamma) s - gamma s^2``
  fixed or fitted per joint;
- the orifice law (14), ``u = cp T_s mdot(A_e, Pu, Pd, T_s)``, with one A_e per current (the
  paper's 40 values) and with A_e linear in current, one slope per joint
  (``orifice_area_m2_per_ma``; exhaust uses T_s upstream, as the paper's model does).

In-sample metrics (per path, on the samples while the pressure moves, % of the path's peak |u|):
the RMS misfit of the surfaces, of (14) with the joint's linear area and with per-current areas;
the area linearity (largest deviation of the per-current A_e from their line through the origin,
% of the largest A_e). Held-out metrics (whole runs, every current predicted by a fit that did
not see it) come from :mod:`lab.identify.validation`, 95 % intervals of every fitted parameter
from :mod:`lab.identify.uncertainty`; :func:`identify` runs all three.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from lab.errors import IdentificationError
from lab.identify import surfaces as sf
from lab.identify.samples import PathKey, RunSamples, flow_samples
from lab.logs import Run
from lab.params import RobotParams, load_params
from lab.valve_file import CHAMBERS, DIRECTIONS, FORMAT


@dataclass(frozen=True)
class PathFit:
    """The fits and in-sample metrics of one path (percentages of the path's peak |u|)."""

    joint: int
    chamber: str
    direction: str
    poly_w: tuple[float, float, float]  #: (c0 [W], c1 [W/Pa], c2 [W/Pa^2]) at the nominal supply
    currents_ma: tuple[float, ...]  #: the current magnitudes tested, ascending [mA]
    areas_m2: tuple[float, ...]  #: (14)'s least-squares A_e at each current [m^2]
    area_slope_m2_per_ma: float  #: this path's A_e line through the origin [m^2/mA]
    peak_w: float  #: largest |u| of the samples [W]
    n_samples: int  #: samples while the pressure moves (the fitted ones)
    n_runs: int
    surface_rms_pct: float  #: RMS misfit of (15)-(16)
    orifice_rms_pct: float  #: RMS misfit of (14) with the joint's linear area (valve.json's)
    orifice_per_current_rms_pct: float  #: RMS misfit of (14) with one A_e per current
    area_linearity_pct: float | None  #: max |A_e - line| / max A_e; None with one current
    orifice_by_current_pct: tuple[float, ...] = ()  #: (14) with its A_e, RMS misfit per current, % of that current's peak
    surface_by_current_pct: tuple[float, ...] = ()  #: (15)-(16), RMS misfit per current, % of that current's peak
    active_constraints: tuple[str, ...] = ()  #: the monotonicity bounds the fit holds on ("at P_atm", "at P_s0")


@dataclass(frozen=True)
class JointFit:
    """One joint's valve: gamma, the linear orifice area and its paths ``(chamber, direction)``."""

    joint: int
    gamma: float
    gamma_fitted: bool  #: False when fixed (by the caller, or not identifiable from one current)
    orifice_area_m2_per_ma: float
    paths: dict[tuple[str, str], PathFit]


@dataclass(frozen=True, eq=False)
class Identification:
    """What :func:`identify` found, with the samples for plotting, the held-out validation and the intervals."""

    joints: dict[int, JointFit]
    samples: tuple[RunSamples, ...]
    notes: tuple[str, ...]
    p_supply_nominal_pa: float  #: ps0 of the surfaces' frame [Pa]
    i_max_ma: float
    p_atm_pa: float = 101325.0  #: where the exhaust surfaces are zero [Pa]
    validation: dict = field(default_factory=dict)  #: the ``validation`` entry of valve.json (validation.py)
    uncertainty: dict = field(default_factory=dict)  #: the ``uncertainty`` entry of valve.json (uncertainty.py)

    def path(self, joint: int, chamber: str, direction: str) -> PathFit:
        return self.joints[joint].paths[(chamber, direction)]

    @property
    def paths(self) -> list[PathFit]:
        return [p for j in self.joints.values() for p in j.paths.values()]

    def valve_document(self) -> dict:
        """The ``pneumatic-valve/1`` document (DIAGNOSIS.md) of this identification, with its
        ``validation`` and ``uncertainty`` entries when they were computed."""
        joints: dict[str, dict] = {}
        for j, jf in self.joints.items():
            entry: dict = {}
            for ch in CHAMBERS:
                paths = {d: {"poly_w": list(jf.paths[(ch, d)].poly_w)} for d in DIRECTIONS if (ch, d) in jf.paths}
                if paths:
                    entry[ch] = paths
            entry["gamma"] = jf.gamma
            entry["orifice_area_m2_per_ma"] = jf.orifice_area_m2_per_ma
            joints[str(j)] = entry
        doc: dict = {"format": FORMAT, "joints": joints}
        if self.validation:
            doc["validation"] = self.validation
        if self.uncertainty:
            doc["uncertainty"] = self.uncertainty
        return doc


# ----------------------------------------------------------------------------- the fits


def group_paths(samples: Sequence[RunSamples]) -> dict[PathKey, list[RunSamples]]:
    """The samples by path, ordered joint, chamber, fill before exhaust."""
    by_path: dict[PathKey, list[RunSamples]] = {}
    for smp in samples:
        by_path.setdefault(smp.key, []).append(smp)
    return dict(sorted(by_path.items(), key=lambda kv: (kv[0][0], kv[0][1], DIRECTIONS.index(kv[0][2]))))


def currents_of(runs: Sequence[RunSamples]) -> list[float]:
    return sorted({r.i_abs_ma for r in runs})


@dataclass(frozen=True)
class SurfaceFit:
    """One joint's surfaces from some of its runs: gamma and ``(a, b)`` per path."""

    gamma: float
    gamma_fitted: bool
    ab: dict[PathKey, np.ndarray]


def fit_surfaces(
    by_path: dict[PathKey, list[sf.RunGram]], rows: dict[PathKey, np.ndarray], gamma: float | None, counts=None
) -> SurfaceFit:
    """Fit one joint's paths (``counts``: a bootstrap draw's multiplicity of each run, by path)."""
    counts = counts or {}
    currents = {rg.smp.i_abs_ma for key, grams in by_path.items() for rg, k in zip(grams, counts.get(key, [1] * len(grams))) if k}
    per_path = max(
        len({rg.smp.i_abs_ma for rg, k in zip(grams, counts.get(key, [1] * len(grams))) if k}) for key, grams in by_path.items()
    )
    if gamma is not None:
        g, fitted = gamma, False
    elif per_path >= 2 and len(currents) >= 2:
        g = sf.fit_gamma([(by_path[k], rows[k]) for k in by_path], [counts.get(k) for k in by_path])
        fitted = True
    else:
        g, fitted = sf.GAMMA_DEFAULT, False
    ab = {k: sf.fit_path(grams, g, rows[k], counts.get(k))[0] for k, grams in by_path.items()}
    return SurfaceFit(g, fitted, ab)


def _active(direction: str, ab: np.ndarray, rows: np.ndarray) -> tuple[str, ...]:
    names = ("at P_atm", "at P_s0")
    scale = max(float(np.max(np.abs(ab))), 1e-300)
    return tuple(n for n, m in zip(names, rows) if abs(float(m @ ab)) <= 1e-9 * scale * float(np.abs(m).sum()))


def identify(
    runs: Sequence[Run],
    gamma: float | None = None,
    params: RobotParams | None = None,
    validate: bool = True,
    intervals: bool = True,
) -> Identification:
    """Fit the valve of every (joint, chamber, direction) path the runs cover (module docstring).

    ``gamma`` fixes the current shape's gamma for every joint; None fits it per joint where the
    runs hold at least two currents of one path, and uses :data:`~lab.identify.surfaces.GAMMA_DEFAULT`
    elsewhere. ``params`` gives the cylinder geometry and the nominal supply (default: the
    datasheet's). ``validate`` holds out each current in turn (:mod:`lab.identify.validation`),
    ``intervals`` bootstraps the runs (:mod:`lab.identify.uncertainty`).
    Raises :class:`IdentificationError` naming the file for a run that is not a usable valve test.
    """
    from lab.identify import uncertainty, validation

    if gamma is not None and not sf.GAMMA_SEARCH[0] <= gamma <= sf.GAMMA_SEARCH[1]:
        raise ValueError(f"gamma = {gamma!r}: must be in {list(sf.GAMMA_SEARCH)}")
    params = params or load_params()
    if not runs:
        raise IdentificationError("no runs given")
    samples = tuple(flow_samples(r, params) for r in runs)
    ps0 = params.valves[0].p_supply_nominal_pa
    p_atm = float(np.mean([s.p_atm_pa for s in samples]))
    z_atm = p_atm / ps0
    notes: list[str] = []
    by_path = group_paths(samples)
    joints: dict[int, JointFit] = {}
    for joint in sorted({key[0] for key in by_path}):
        keys = [k for k in by_path if k[0] == joint]
        grams = {k: [sf.RunGram.of(s, ps0, z_atm) for s in by_path[k]] for k in keys}
        rows = {k: sf.monotone_rows(k[2], z_atm) for k in keys}
        surf = fit_surfaces(grams, rows, gamma)
        g = surf.gamma
        if surf.gamma_fitted and min(g - sf.GAMMA_SEARCH[0], sf.GAMMA_SEARCH[1] - g) < 1e-3:
            notes.append(f"joint {joint}: the fitted gamma {g:.4f} lies on the bound of the search {list(sf.GAMMA_SEARCH)}")
        if gamma is None and not surf.gamma_fitted:
            notes.append(f"joint {joint}: one current per path cannot identify gamma; fixed at {sf.GAMMA_DEFAULT}")
        slope = sf.orifice_slope([s for k in keys for s in by_path[k]])
        fits: dict[tuple[str, str], PathFit] = {}
        for key in keys:
            runs_k = by_path[key]
            poly = sf.to_poly_w(key[2], surf.ab[key], ps0, z_atm)
            active = _active(key[2], surf.ab[key], rows[key])
            for where in active:
                notes.append(
                    f"joint {joint} {key[1]} {key[2]}: the surface is held flat {where} (monotone in pressure); "
                    "the data alone would make the flow rise there"
                )
            fits[key[1:]] = _path_fit(key, runs_k, poly, g, slope, ps0, active)
        joints[joint] = JointFit(joint, g, surf.gamma_fitted, slope, fits)
    ident = Identification(joints, samples, tuple(notes), ps0, params.valves[0].i_max_ma, p_atm)
    val = validation.validate(ident, gamma, params) if validate else {}
    unc = uncertainty.intervals(ident, gamma) if intervals else {}
    extra = tuple(val.pop("notes", [])) + tuple(unc.pop("notes", []))
    return Identification(joints, samples, ident.notes + extra, ps0, ident.i_max_ma, p_atm, val, unc)


def _path_fit(key: PathKey, runs: list[RunSamples], poly, gamma: float, slope: float, ps0: float, active) -> PathFit:
    mv = [r.moving for r in runs]
    u = np.concatenate([r.u_w[m] for r, m in zip(runs, mv)])
    peak = float(np.max(np.abs(u)))
    surface_res = np.concatenate([(r.u_w - sf.surface_w(r, poly, gamma, ps0))[m] for r, m in zip(runs, mv)])
    orifice_res = np.concatenate([(r.u_w - slope * abs(r.current_ma) * r.orifice_w_per_m2)[m] for r, m in zip(runs, mv)])
    currents = currents_of(runs)
    areas, per_current_res, orifice_by, surface_by = [], [], [], []
    for c in currents:
        at = [(r, m) for r, m in zip(runs, mv) if r.i_abs_ma == c]
        uc = np.concatenate([r.u_w[m] for r, m in at])
        phi = np.concatenate([r.orifice_w_per_m2[m] for r, m in at])
        ae = sf.ls_scale(phi, uc)
        areas.append(ae)
        per_current_res.append(uc - ae * phi)
        peak_c = float(np.max(np.abs(uc)))
        orifice_by.append(sf.rms_pct(uc - ae * phi, peak_c))
        sres = np.concatenate([(r.u_w - sf.surface_w(r, poly, gamma, ps0))[m] for r, m in at])
        surface_by.append(sf.rms_pct(sres, peak_c))
    ia, aa = np.asarray(currents), np.asarray(areas)
    line = sf.ls_scale(ia, aa)
    linearity = 100.0 * float(np.max(np.abs(aa - line * ia))) / float(np.max(aa)) if len(ia) >= 2 and max(aa) > 0 else None
    return PathFit(
        joint=key[0],
        chamber=key[1],
        direction=key[2],
        poly_w=poly,
        currents_ma=tuple(float(c) for c in currents),
        areas_m2=tuple(areas),
        area_slope_m2_per_ma=line,
        peak_w=peak,
        n_samples=len(u),
        n_runs=len(runs),
        surface_rms_pct=sf.rms_pct(surface_res, peak),
        orifice_rms_pct=sf.rms_pct(orifice_res, peak),
        orifice_per_current_rms_pct=sf.rms_pct(np.concatenate(per_current_res), peak),
        area_linearity_pct=linearity,
        orifice_by_current_pct=tuple(orifice_by),
        surface_by_current_pct=tuple(surface_by),
        active_constraints=active,
    )


def finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)
