"""Valve identification, the paper's Section IV (MODEL.md §6 E1, DIAGNOSIS.md "Valve identification").

From ``valve_fill`` / ``valve_exhaust`` runs (any mix of joints, chambers and currents), each run's
chamber pressure gives flow samples by (6) with the chamber's volume known:

    u_k = (V_k (dP/dt)_k + k P_k (dV/dt)_k) / (k - 1)            [W, into the chamber]

(the second term vanishes with the joint locked, as LOG_FORMAT.md's valve tests are). dP/dt
comes from a quadratic Savitzky-Golay differentiator over ~60 ms (the logged pressures carry ~300 Pa of noise),
and samples within :data:`END_BAND` of the chamber's end pressure, where dP/dt is noise, are
dropped. Fill samples are taken to the nominal-supply frame ``p ps0/ps``, ``u ps0/ps`` (the
homogeneity of (15), :func:`lab.model.valve.fill_factor_w`) with the measured ``ps`` when the
run logs it, else the sidecar's regulator setting.

Per (joint, chamber, fill|exhaust) path it fits, by least squares on the same samples,

- the quadratic surfaces (15)-(16), ``u = h(s) (c0 + c1 p + c2 p^2)``, with ``gamma`` of
  ``h(s) = (1+gamma) s - gamma s^2`` fixed or fitted per joint (a bounded 1-D search over
  [0, 0.5) with the c's linear inside);
- the orifice law (14), ``u = cp T_s mdot(A_e, Pu, Pd, T_s)``, with one A_e per current (the
  paper's 40 values) and with A_e linear in current, one slope per joint
  (``orifice_area_m2_per_ma``; exhaust uses T_s upstream, as the paper's model does).

Metrics (per path, on all its samples, % of the path's peak |u|): the RMS misfit of the
surfaces, of (14) with the joint's linear area, and of (14) with per-current areas; and the
area linearity, the largest deviation of the per-current A_e from their least-squares line
through the origin, % of the largest A_e.

:func:`identify` is the API, :func:`write_outputs` writes ``valve.json`` and ``report.html``
(:func:`figure_pngs` gives its figures as PNG bytes),
:func:`add_arguments` / :func:`run` are the ``identify-valve`` command.
"""

from __future__ import annotations

import argparse
import base64
import html
import io
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.signal import savgol_filter

from lab.errors import IdentificationError, LogFormatError
from lab.logs import VALVE_EXPERIMENTS, Run, read_run
from lab.model.chamber import volume_rate_a_m3_s, volumes_m3
from lab.model.valve import orifice_mass_flow_kg_s
from lab.params import RobotParams, load_params
from lab.valve_file import CHAMBERS, DIRECTIONS, FORMAT, check_valve_data, write_text_atomic, write_valve_file

ROBOT = "pneumatic_3r"
GAMMA_DEFAULT = 0.15  #: gamma when fixed, or when a joint's runs cannot identify it [-]
GAMMA_SEARCH = (0.0, 0.5)  #: bounds of the fitted gamma (h monotone, "approximately linear") [-]
END_BAND = 0.03  #: drop samples within this fraction of (P_s - P_atm) of the end pressure [-]
SMOOTH_S = 0.06  #: Savitzky-Golay window, about this long [s] ...
WINDOW_RANGE = (15, 31)  #: ... and clipped to this many samples (odd)
POLYORDER = 2  #: of the Savitzky-Golay fit (its slope at the centre equals the cubic's)
CURRENT_TOL = 0.05  #: rows whose logged current is within this fraction (+ 0.01 mA) of the test's

PathKey = tuple[int, str, str]  #: (joint 1..3, chamber "a"/"b", "fill"/"exhaust")


def not_a_valve_test(where: str, experiment: str) -> str:
    """The message for a run that is not a valve_fill / valve_exhaust run."""
    return f"{where}: experiment is {experiment!r}, not a valve test ({' or '.join(VALVE_EXPERIMENTS)})"


def current_shape(s: np.ndarray, gamma: float) -> np.ndarray:
    """h(s) = (1+gamma) s - gamma s^2 (ROBOT_SPEC.md), vectorised."""
    return ((1.0 + gamma) - gamma * s) * s


@dataclass(frozen=True, eq=False)
class RunSamples:
    """The flow samples of one valve-test run (arrays of shape ``(n,)``)."""

    source: Path  #: the run's CSV
    joint: int  #: 1..3
    chamber: str  #: "a" or "b"
    direction: str  #: "fill" or "exhaust"
    current_ma: float  #: signed test current of the sidecar [mA]
    s: float  #: |i| / i_max, saturated at 1 [-]
    volume_m3: float  #: chamber volume (median over the run) [m^3]
    window: int  #: Savitzky-Golay window [samples]
    n_dropped: int  #: samples dropped (edges, other currents, end band)
    t_s: np.ndarray  #: sample times [s]
    p_pa: np.ndarray  #: smoothed chamber pressure [Pa]
    ps_pa: np.ndarray  #: supply pressure: smoothed measured ps, else the sidecar's [Pa]
    u_w: np.ndarray  #: flow along the path (fill: into the chamber, exhaust: out of it) [W]
    orifice_w_per_m2: np.ndarray  #: (14)'s u per m^2 of effective area at these pressures [W/m^2]

    @property
    def key(self) -> PathKey:
        return (self.joint, self.chamber, self.direction)


@dataclass(frozen=True)
class PathFit:
    """The fits and metrics of one path (percentages of the path's peak |u|)."""

    joint: int
    chamber: str
    direction: str
    poly_w: tuple[float, float, float]  #: (c0 [W], c1 [W/Pa], c2 [W/Pa^2]) at the nominal supply
    currents_ma: tuple[float, ...]  #: the current magnitudes tested, ascending [mA]
    areas_m2: tuple[float, ...]  #: (14)'s least-squares A_e at each current [m^2]
    area_slope_m2_per_ma: float  #: this path's A_e line through the origin [m^2/mA]
    peak_w: float  #: largest |u| of the samples [W]
    n_samples: int
    n_runs: int
    surface_rms_pct: float  #: RMS misfit of (15)-(16)
    orifice_rms_pct: float  #: RMS misfit of (14) with the joint's linear area (valve.json's)
    orifice_per_current_rms_pct: float  #: RMS misfit of (14) with one A_e per current
    area_linearity_pct: float | None  #: max |A_e - line| / max A_e; None with one current
    orifice_by_current_pct: tuple[float, ...] = ()  #: (14) with its A_e, RMS misfit per current, % of that current's peak
    surface_by_current_pct: tuple[float, ...] = ()  #: (15)-(16), RMS misfit per current, % of that current's peak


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
    """What :func:`identify` found, with the samples for plotting."""

    joints: dict[int, JointFit]
    samples: tuple[RunSamples, ...]
    notes: tuple[str, ...]
    p_supply_nominal_pa: float  #: ps0 of the surfaces' frame [Pa]
    i_max_ma: float

    def path(self, joint: int, chamber: str, direction: str) -> PathFit:
        return self.joints[joint].paths[(chamber, direction)]

    @property
    def paths(self) -> list[PathFit]:
        return [p for j in self.joints.values() for p in j.paths.values()]

    def valve_document(self) -> dict:
        """The ``pneumatic-valve/1`` document (DIAGNOSIS.md) of this identification."""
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
        return {"format": FORMAT, "joints": joints}


# ------------------------------------------------------------------------------- samples


def _window(rate_hz: float) -> int:
    w = int(round(SMOOTH_S * rate_hz))
    w = min(max(w, WINDOW_RANGE[0]), WINDOW_RANGE[1])
    return w if w % 2 else w + 1


def _segments(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True in ``mask``."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


def flow_samples(run: Run, params: RobotParams) -> RunSamples:
    """The flow samples of one valve-test run (module docstring). Raises IdentificationError."""
    where = str(run.csv_path)
    if run.experiment not in VALVE_EXPERIMENTS:
        raise IdentificationError(not_a_valve_test(where, run.experiment))
    if run.robot != ROBOT:
        raise IdentificationError(f"{where}: robot is {run.robot!r}; only {ROBOT!r} has known chamber volumes")
    test = run.meta["valve_test"]
    joint, chamber, i_test = int(test["joint"]), test["chamber"], float(test["current_ma"])
    direction = "fill" if run.experiment == "valve_fill" else "exhaust"
    air, cyl, valve = params.air, params.cylinders[joint - 1], params.valves[joint - 1]
    k = air.k
    p_atm, t_s = float(run.meta["ambient"]["p_atm_pa"]), float(run.meta["ambient"]["T_K"])
    supply = float(run.meta["supply_pressure_pa"])
    cpt = air.cp_j_per_kg_k * t_s

    t = run.t
    p = run[f"p{chamber}{joint}"]
    q = run[f"q{joint}"]
    i = run[f"i{joint}"]
    ps = run["ps"] if run.has("ps") else np.full_like(t, supply)
    if np.isnan(ps).any():
        ok = ~np.isnan(ps)
        ps = np.interp(t, t[ok], ps[ok]) if ok.sum() >= 2 else np.full_like(t, supply)
    dt = float(np.median(np.diff(t)))
    if np.max(np.abs(np.diff(t) - dt)) > 0.01 * dt:  # resample onto a uniform grid
        grid = t[0] + dt * np.arange(int((t[-1] - t[0]) / dt) + 1)
        idx = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 1)
        p, q, ps, i, t = np.interp(grid, t, p), np.interp(grid, t, q), np.interp(grid, t, ps), i[idx], grid
    w = _window(1.0 / dt)
    half = w // 2
    active = np.abs(i - i_test) <= CURRENT_TOL * abs(i_test) + 0.01
    keep_t, keep_p, keep_ps, keep_u = [], [], [], []
    for a, b in _segments(active):
        if b - a < w + 2:
            continue
        seg = slice(a, b)
        p_s = savgol_filter(p[seg], w, POLYORDER)
        dp = savgol_filter(p[seg], w, POLYORDER, deriv=1, delta=dt)
        q_s = savgol_filter(q[seg], w, POLYORDER)
        dq = savgol_filter(q[seg], w, POLYORDER, deriv=1, delta=dt)
        ps_s = savgol_filter(ps[seg], w, POLYORDER) if run.has("ps") else ps[seg]
        va, vb = volumes_m3(cyl, q_s)
        dva = volume_rate_a_m3_s(cyl, dq)
        v, dv = (va, dva) if chamber == "a" else (vb, -dva)
        u_in = (v * dp + k * p_s * dv) / (k - 1.0)
        inner = slice(half, len(p_s) - half)
        keep_t.append(t[seg][inner])
        keep_p.append(p_s[inner])
        keep_ps.append(ps_s[inner])
        keep_u.append((u_in if direction == "fill" else -u_in)[inner])
    if not keep_t:
        raise IdentificationError(f"{where}: fewer than {w + 2} consecutive samples at the test current {i_test:+g} mA")
    tt, pp, sp, uu = (np.concatenate(x) for x in (keep_t, keep_p, keep_ps, keep_u))
    band = END_BAND * (sp - p_atm)
    ok = (sp - pp > band) if direction == "fill" else (pp - p_atm > band)
    if ok.sum() < 3:
        raise IdentificationError(f"{where}: no samples left outside {END_BAND:.0%} of the end pressure")
    tt, pp, sp, uu = tt[ok], pp[ok], sp[ok], uu[ok]
    if direction == "fill":
        phi = [cpt * orifice_mass_flow_kg_s(1.0, a, b, t_s, air) for a, b in zip(sp, pp)]
    else:
        phi = [cpt * orifice_mass_flow_kg_s(1.0, a, p_atm, t_s, air) for a in pp]
    return RunSamples(
        source=run.csv_path,
        joint=joint,
        chamber=chamber,
        direction=direction,
        current_ma=i_test,
        s=min(abs(i_test) / valve.i_max_ma, 1.0),
        volume_m3=float(np.median(volumes_m3(cyl, q)[0 if chamber == "a" else 1])),
        window=w,
        n_dropped=len(t) - len(tt),
        t_s=tt,
        p_pa=pp,
        ps_pa=sp,
        u_w=uu,
        orifice_w_per_m2=np.asarray(phi),
    )


# ----------------------------------------------------------------------------------- fits


class _Path:
    """One path's stacked samples, in the measured frame, and the fill's supply ratio r = ps/ps0."""

    def __init__(self, runs: list[RunSamples], ps0: float) -> None:
        self.runs = runs
        cat = np.concatenate
        self.u = cat([r.u_w for r in runs])
        self.p = cat([r.p_pa for r in runs])
        self.s = cat([np.full(len(r.u_w), r.s) for r in runs])
        self.i = cat([np.full(len(r.u_w), abs(r.current_ma)) for r in runs])
        self.phi = cat([r.orifice_w_per_m2 for r in runs])
        fill = runs[0].direction == "fill"
        self.r = cat([r.ps_pa for r in runs]) / ps0 if fill else np.ones_like(self.u)
        self.x = self.p / self.r / ps0  # nominal-frame pressure / ps0
        self.ps0 = ps0
        self.peak = float(np.max(np.abs(self.u)))

    def surface(self, gamma: float) -> tuple[tuple[float, float, float], float]:
        """Least-squares poly_w at this gamma (measured frame: u = r h poly(p/r)) and its SSE."""
        a = (self.r * current_shape(self.s, gamma))[:, None] * np.column_stack([np.ones_like(self.x), self.x, self.x**2])
        b, *_ = np.linalg.lstsq(a, self.u, rcond=None)
        sse = float(np.sum((a @ b - self.u) ** 2))
        return (float(b[0]), float(b[1] / self.ps0), float(b[2] / self.ps0**2)), sse

    def surface_model(self, poly, gamma: float) -> np.ndarray:
        xp = self.x * self.ps0
        return self.r * current_shape(self.s, gamma) * (poly[0] + (poly[1] + poly[2] * xp) * xp)


def _ls_scale(basis: np.ndarray, y: np.ndarray) -> float:
    den = float(np.dot(basis, basis))
    return float(np.dot(basis, y)) / den if den > 0 else 0.0


def _rms_pct(residual: np.ndarray, peak: float) -> float:
    return 100.0 * float(np.sqrt(np.mean(residual**2))) / peak if peak > 0 else math.nan


def _fit_gamma(paths: list[_Path]) -> float:
    def total(g: float) -> float:
        return sum(p.surface(g)[1] for p in paths)

    lo, hi = GAMMA_SEARCH
    res = minimize_scalar(total, bounds=(lo, hi - 1e-6), method="bounded", options={"xatol": 1e-5})
    best = float(res.x)
    for edge in (lo, hi - 1e-6):  # the bounded search never evaluates the bounds themselves
        if total(edge) < total(best):
            best = edge
    return best


def identify(runs: Sequence[Run], gamma: float | None = None, params: RobotParams | None = None) -> Identification:
    """Fit the valve of every (joint, chamber, direction) path the runs cover (module docstring).

    ``gamma`` fixes the current shape's gamma for every joint; None fits it per joint where the
    runs hold at least two currents of one path, and uses :data:`GAMMA_DEFAULT` elsewhere.
    ``params`` gives the cylinder geometry and the nominal supply (default: the datasheet's).
    Raises :class:`IdentificationError` naming the file for a run that is not a usable valve test.
    """
    if gamma is not None and not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma = {gamma!r}: must be in [0, 1)")
    params = params or load_params()
    if not runs:
        raise IdentificationError("no runs given")
    samples = tuple(flow_samples(r, params) for r in runs)
    ps0 = params.valves[0].p_supply_nominal_pa
    notes: list[str] = []
    by_path: dict[PathKey, list[RunSamples]] = {}
    for smp in samples:
        by_path.setdefault(smp.key, []).append(smp)
    joints: dict[int, JointFit] = {}
    for joint in sorted({key[0] for key in by_path}):
        keys = sorted((key for key in by_path if key[0] == joint), key=lambda k: (k[1], DIRECTIONS.index(k[2])))
        paths = {key: _Path(by_path[key], ps0) for key in keys}
        n_currents = max(len({round(abs(r.current_ma), 6) for r in by_path[key]}) for key in keys)
        if gamma is not None:
            g, fitted = gamma, False
        elif n_currents >= 2:
            g, fitted = _fit_gamma(list(paths.values())), True
            if g < 1e-4 or g > GAMMA_SEARCH[1] - 1e-3:
                notes.append(f"joint {joint}: the fitted gamma {g:.4f} lies on the bound of the search {list(GAMMA_SEARCH)}")
        else:
            g, fitted = GAMMA_DEFAULT, False
            notes.append(f"joint {joint}: one current per path cannot identify gamma; fixed at {GAMMA_DEFAULT}")
        # (14) with A_e = a |i|: one slope for all the joint's samples
        basis = np.concatenate([p.i * p.phi for p in paths.values()])
        slope = _ls_scale(basis, np.concatenate([p.u for p in paths.values()]))
        fits: dict[tuple[str, str], PathFit] = {}
        for key, path in paths.items():
            poly, _ = path.surface(g)
            currents = sorted({round(abs(r.current_ma), 6) for r in path.runs})
            areas, per_current = [], np.empty_like(path.u)
            surface_res = path.u - path.surface_model(poly, g)
            orifice_by, surface_by = [], []
            for c in currents:
                m = np.isclose(path.i, c, rtol=0, atol=1e-6)
                ae = _ls_scale(path.phi[m], path.u[m])
                areas.append(ae)
                per_current[m] = ae * path.phi[m]
                peak_c = float(np.max(np.abs(path.u[m])))
                orifice_by.append(_rms_pct(path.u[m] - per_current[m], peak_c))
                surface_by.append(_rms_pct(surface_res[m], peak_c))
            ia, aa = np.asarray(currents), np.asarray(areas)
            line = _ls_scale(ia, aa)
            linearity = (
                100.0 * float(np.max(np.abs(aa - line * ia))) / float(np.max(aa)) if len(ia) >= 2 and max(aa) > 0 else None
            )
            fits[key[1:]] = PathFit(
                joint=joint,
                chamber=key[1],
                direction=key[2],
                poly_w=poly,
                currents_ma=tuple(float(c) for c in currents),
                areas_m2=tuple(areas),
                area_slope_m2_per_ma=line,
                peak_w=path.peak,
                n_samples=len(path.u),
                n_runs=len(path.runs),
                surface_rms_pct=_rms_pct(surface_res, path.peak),
                orifice_rms_pct=_rms_pct(path.u - slope * path.i * path.phi, path.peak),
                orifice_per_current_rms_pct=_rms_pct(path.u - per_current, path.peak),
                area_linearity_pct=linearity,
                orifice_by_current_pct=tuple(orifice_by),
                surface_by_current_pct=tuple(surface_by),
            )
        joints[joint] = JointFit(joint, g, fitted, slope, fits)
    return Identification(joints, samples, tuple(notes), ps0, params.valves[0].i_max_ma)


# --------------------------------------------------------------------------------- outputs


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def figure_pngs(ident: Identification) -> list[tuple[str, bytes]]:
    """(caption, PNG bytes) of the three report figures, in this order: Fig. 2 style (samples and
    the best orifice law (14) per current), Fig. 3 style (samples and the fitted surfaces
    (15)-(16)), and A_e against current with its lines through the origin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fits = ident.paths
    by_key: dict[PathKey, list[RunSamples]] = {}
    for smp in ident.samples:
        by_key.setdefault(smp.key, []).append(smp)
    out = []
    for kind in ("orifice", "surface"):
        fig, axes = plt.subplots(len(fits), 1, figsize=(8.0, 3.2 * len(fits)), squeeze=False)
        for ax, fit in zip(axes[:, 0], fits):
            jf = ident.joints[fit.joint]
            runs = sorted(by_key[(fit.joint, fit.chamber, fit.direction)], key=lambda r: abs(r.current_ma))
            colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(runs)))
            for smp, col in zip(runs, colors):
                step = max(1, len(smp.u_w) // 150)
                ax.plot(smp.p_pa[::step] / 1e3, smp.u_w[::step], ".", ms=2.5, color=col)
                order = np.argsort(smp.p_pa)
                pp = smp.p_pa[order]
                if kind == "orifice":
                    n = fit.currents_ma.index(round(abs(smp.current_ma), 6))
                    u = fit.areas_m2[n] * smp.orifice_w_per_m2[order]
                    ax.plot(pp / 1e3, u, "-", color=col, lw=1.2, label=f"{abs(smp.current_ma):.2f} mA")
                else:
                    r = smp.ps_pa[order] / ident.p_supply_nominal_pa if fit.direction == "fill" else 1.0
                    x = pp / r
                    c = fit.poly_w
                    u = r * current_shape(np.asarray(smp.s), jf.gamma) * (c[0] + (c[1] + c[2] * x) * x)
                    ax.plot(pp / 1e3, u, "-", color=col, lw=1.2, label=f"{abs(smp.current_ma):.2f} mA")
            misfit = fit.orifice_per_current_rms_pct if kind == "orifice" else fit.surface_rms_pct
            ax.set_title(
                f"joint {fit.joint} chamber {fit.chamber} {fit.direction}: rms misfit {misfit:.1f} % of peak", fontsize=9
            )
            ax.set_xlabel("chamber pressure [kPa abs]")
            ax.set_ylabel("u [W]")
            ax.grid(alpha=0.3)
            if len(runs) <= 12:
                ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        caption = (
            "Fig. 2 style: flow samples (dots) and the best orifice law (14), one A_e per current (lines)"
            if kind == "orifice"
            else "Fig. 3 style: flow samples (dots) and the fitted quadratic surfaces (15)-(16) (lines)"
        )
        out.append((caption, _png(fig)))
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(8.0, 4.0))
    for fit in fits:
        (h,) = ax.plot(fit.currents_ma, np.asarray(fit.areas_m2) * 1e6, "o", label=f"J{fit.joint} {fit.chamber} {fit.direction}")
        ii = np.array([0.0, max(fit.currents_ma)])
        ax.plot(ii, fit.area_slope_m2_per_ma * ii * 1e6, "-", color=h.get_color(), lw=0.8)
    for jf in ident.joints.values():
        ii = np.array([0.0, ident.i_max_ma])
        ax.plot(ii, jf.orifice_area_m2_per_ma * ii * 1e6, "k--", lw=0.8)
    ax.set_xlabel("|i| [mA]")
    ax.set_ylabel("A_e [mm²]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    out.append(
        ("Effective area A_e of (14) at each current, its line through the origin per path, and the joint's (dashed)", _png(fig))
    )
    plt.close(fig)
    return out


def report_html(ident: Identification) -> str:
    """A self-contained HTML report (PNGs as data URIs): metrics, surfaces, notes, figures."""
    e = html.escape

    def pct(x: float | None) -> str:
        return "–" if x is None or not math.isfinite(x) else f"{x:.2f}"

    rows = "".join(
        f"<tr><td>{f.joint}</td><td>{f.chamber}</td><td>{f.direction}</td><td>{len(f.currents_ma)}</td><td>{f.n_samples}</td>"
        f"<td>{f.peak_w:.0f}</td><td>{pct(f.surface_rms_pct)}</td><td>{pct(f.orifice_rms_pct)}</td>"
        f"<td>{pct(f.orifice_per_current_rms_pct)}</td><td>{pct(f.area_linearity_pct)}</td>"
        f"<td>[{f.poly_w[0]:.5g}, {f.poly_w[1]:.5g}, {f.poly_w[2]:.5g}]</td></tr>"
        for f in ident.paths
    )
    joints = "".join(
        f"<tr><td>{j.joint}</td><td>{j.gamma:.4f} ({'fitted' if j.gamma_fitted else 'fixed'})</td>"
        f"<td>{j.orifice_area_m2_per_ma:.4g}</td><td>{j.orifice_area_m2_per_ma * ident.i_max_ma * 1e6:.3f}</td></tr>"
        for j in ident.joints.values()
    )
    runs = "".join(
        f"<tr><td>{e(s.source.name)}</td><td>{s.joint}</td><td>{s.chamber}</td><td>{s.direction}</td>"
        f"<td>{s.current_ma:+.4f}</td><td>{len(s.u_w)}</td><td>{s.n_dropped}</td><td>{s.window}</td></tr>"
        for s in ident.samples
    )
    notes = "".join(f"<li>{e(n)}</li>" for n in ident.notes) or "<li>none</li>"
    figs = "".join(
        f'<figure><img src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}" alt="{e(cap)}">'
        f"<figcaption>{e(cap)}</figcaption></figure>"
        for cap, png in figure_pngs(ident)
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>Valve identification</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto;line-height:1.4}}
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #bbb;padding:.2em .5em;font-size:.9em}}
img{{max-width:100%}}figcaption{{font-size:.9em;color:#444}}</style></head><body>
<h1>Valve identification (Section IV)</h1>
<p>Flow samples u = (V dP/dt + k P dV/dt)/(k-1) by (6), dP/dt from a quadratic Savitzky-Golay
differentiator; samples within {END_BAND:.0%} of (P<sub>s</sub> - P<sub>atm</sub>) of the end pressure
dropped; fills in the nominal-supply frame p P<sub>s0</sub>/P<sub>s</sub> (P<sub>s0</sub> =
{ident.p_supply_nominal_pa:.0f} Pa). Misfits are RMS over all samples of a path, in % of that path's
peak |u|. Area linearity: the largest deviation of the per-current A<sub>e</sub> from their
least-squares line through the origin, % of the largest A<sub>e</sub>.</p>
<h2>Paths</h2><table><tr><th>joint</th><th>chamber</th><th>direction</th><th>currents</th><th>samples</th>
<th>peak |u| [W]</th><th>surfaces (15)-(16) misfit [%]</th><th>orifice (14), linear A<sub>e</sub>, misfit [%]</th>
<th>orifice (14), A<sub>e</sub> per current, misfit [%]</th><th>A<sub>e</sub> linearity [%]</th>
<th>poly_w [W, W/Pa, W/Pa²]</th></tr>{rows}</table>
<h2>Joints</h2><table><tr><th>joint</th><th>gamma</th><th>orifice area [m²/mA]</th>
<th>A<sub>e</sub> at i<sub>max</sub> [mm²]</th></tr>{joints}</table>
<h2>Notes</h2><ul>{notes}</ul>
{figs}
<h2>Runs</h2><table><tr><th>run</th><th>joint</th><th>chamber</th><th>direction</th><th>current [mA]</th>
<th>samples used</th><th>dropped</th><th>window</th></tr>{runs}</table>
</body></html>
"""


def write_outputs(ident: Identification, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``out_dir/valve.json`` and ``out_dir/report.html`` (each atomically); return both paths.

    The report is rendered before anything is written, so a failure leaves the directory as it was.
    """
    out = Path(out_dir)
    doc = ident.valve_document()
    check_valve_data(doc, str(out / "valve.json"))
    text = report_html(ident)
    out.mkdir(parents=True, exist_ok=True)
    write_valve_file(out / "valve.json", doc)
    write_text_atomic(out / "report.html", text)
    return out / "valve.json", out / "report.html"


# ------------------------------------------------------------------------------ the command


def _gamma_arg(text: str) -> float:
    try:
        g = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= g < 1.0:
        raise argparse.ArgumentTypeError(f"{text}: gamma must be in [0, 1)")
    return g


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``python -m lab identify-valve``."""
    parser.add_argument(
        "runs", nargs="+", type=Path, metavar="RUN.csv", help="valve_fill / valve_exhaust runs (sidecars beside them)"
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="writes DIR/valve.json and DIR/report.html")
    parser.add_argument(
        "--gamma",
        type=_gamma_arg,
        default=None,
        metavar="FIXED",
        help="fix gamma of h(s) (default: fitted per joint in [0, 0.5))",
    )


def run(args: argparse.Namespace) -> int:
    """Read the runs, identify, write DIR/valve.json and DIR/report.html.

    Returns 0; 2 (one ``error:`` line on stderr naming the file, nothing written) for a run that
    does not follow LOG_FORMAT.md or is not a usable valve test; 1 when DIR cannot be written.
    """
    runs = []
    for path in args.runs:
        try:
            r = read_run(path)
        except LogFormatError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if r.experiment not in VALVE_EXPERIMENTS:
            print(f"error: {not_a_valve_test(str(path), r.experiment)}", file=sys.stderr)
            return 2
        runs.append(r)
        vt = r.meta["valve_test"]
        test = f"joint {vt['joint']} chamber {vt['chamber']} at {vt['current_ma']:+.4f} mA"
        print(f"read {path}: {r.experiment} {test}, {r.n_samples} samples")
    mode = "gamma fitted per joint" if args.gamma is None else f"gamma fixed at {args.gamma:g}"
    print(f"fitting {len(runs)} run(s) ({mode}) ...")
    try:
        ident = identify(runs, gamma=args.gamma)
    except IdentificationError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for jf in ident.joints.values():
        how = "fitted" if jf.gamma_fitted else "fixed"
        print(f"joint {jf.joint}: gamma {jf.gamma:.4f} ({how}), orifice area {jf.orifice_area_m2_per_ma:.4g} m^2/mA")
    for f in ident.paths:
        lin = "–" if f.area_linearity_pct is None else f"{f.area_linearity_pct:.1f} %"
        print(
            f"  {f.chamber} {f.direction:7s}: {len(f.currents_ma)} current(s), {f.n_samples} samples; misfit surfaces "
            f"{f.surface_rms_pct:.2f} %, orifice (linear A_e) {f.orifice_rms_pct:.1f} %, (A_e per current) "
            f"{f.orifice_per_current_rms_pct:.1f} %; A_e linearity {lin}"
        )
    for n in ident.notes:
        print(f"note: {n}")
    print("writing the report ...")
    try:
        valve, report = write_outputs(ident, args.out)
    except OSError as e:
        print(f"error: {args.out}: cannot write the outputs: {e.strerror or e}", file=sys.stderr)
        return 1
    print(f"wrote {valve} and {report}")
    return 0
