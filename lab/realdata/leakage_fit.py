"""Leakage of measured closed chambers: the lab's leak laws fitted on one half of a run, tested on the other.

A closed chamber of volume ``V`` (unknown) loses air through its walls and seals. With the air at
a constant temperature ``T`` (isothermal: the runs last ~150 s, against the 0.3-6 s air-side time
constants of MODEL.md §7.5), ``p V = m R T`` gives

    dp/dt = -(n R T / V) mdot(p),     mdot = leak_mass_flow_kg_s(law, C, p, p_atm)

with ``n = 1`` (``--polytropic-n`` takes another exponent: the same equation with ``n`` in front)
and ``mdot`` the plant's own leak function :func:`lab.sim.effects.leakage.leak_mass_flow_kg_s`,
one of MODEL.md §7.6's laws: ``linear`` C (p - p_atm), ``laminar`` C (p^2 - p_atm^2), ``orifice``
(14) through an area C. Every law is linear in C, so the unknown volume folds into the one
coefficient that the pressure can identify, ``kappa = C / V`` (law units per m^3); ratios of
kappa between chambers are ratios of C when the chambers have the same volume.

The run is cut to its decay (:func:`decay_window`): a leading plateau, where the supply still held
the pressure, is dropped, and the run ends when the gauge pressure falls below
:data:`EMPTY_FRACTION` of its start. Each law is fitted (kappa and the initial pressure, by least
squares on the pressure trajectory integrated from the start) on the first half of the decay and
predicts the second half; the laws are ranked by the RMS error of that prediction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from lab.params import AirParams, RobotParams, load_params
from lab.realdata.intervals import Z95, residual_inflation
from lab.realdata.readers import ChamberRun, RealDataError, resample_chamber
from lab.sim.effects.leakage import LEAK_LAWS, leak_mass_flow_kg_s

EMPTY_FRACTION = 0.05  #: the decay ends when the gauge pressure falls below this share of its start
PLATEAU_DROP = 0.01  #: a run that loses more than this share of its gauge pressure (or 10 sensor steps) ...
PLATEAU_STEPS = 2  #: ... starts at its last sample within this many sensor steps of the first second's pressure
MIN_HALF = 10  #: samples, at least, in each half
REFERENCE_GAUGE_PA = 5e5  #: decay rates are compared at 5 bar gauge, as MODEL.md §7.6 states them
BASELINE_NAME = "Aluminium"  #: the machined chamber (SOURCE.md), the reference of the ratios
#: MODEL.md §7.6: C_LC of the arm's chamber seals, and the decay it gives at mid volume (isothermal, 5 bar).
MODEL_RANGES: dict[str, tuple[float, float]] = {"c_lc_kg_s_pa": (2e-12, 1e-11), "decay_kpa_s": (0.2, 1.1)}
COEFF_UNITS: dict[str, str] = {"linear": "kg/(s Pa)", "laminar": "kg/(s Pa^2)", "orifice": "m^2"}


@dataclass(frozen=True)
class LawFit:
    law: str
    kappa: float  #: C / V [law units / m^3]
    p0_pa: float  #: fitted absolute pressure at the start of the decay [Pa]
    train_rms_pa: float
    holdout_rms_pa: float
    decay_pa_s_at_ref: float  #: -dp/dt at 5 bar gauge in this chamber [Pa/s]
    kappa_ci95: tuple[float, float] = (math.nan, math.nan)  #: 95 % interval of kappa (fit's Jacobian)
    p0_ci95_pa: tuple[float, float] = (math.nan, math.nan)  #: 95 % interval of p0 [Pa]


@dataclass(frozen=True, eq=False)
class ChamberAnalysis:
    """What :func:`analyse_chamber` found for one chamber run."""

    run: ChamberRun
    t_s: np.ndarray  #: uniform grid of the whole run
    gauge_pa: np.ndarray
    start: int  #: index of the first sample of the decay
    split: int  #: first sample of the held-out half
    stop: int  #: one past the last sample of the decay
    fits: dict[str, LawFit]
    ranking: tuple[str, ...]  #: law names, best held-out RMS first
    constant_rms_pa: float  #: held-out RMS of "no leak" (the first half's mean pressure)
    noise_pa: float  #: RMS of the best law's first-half residual
    step_pa: float  #: the sensor's smallest pressure step
    polytropic_n: float
    notes: tuple[str, ...]

    @property
    def material(self) -> str:
        return self.run.material

    @property
    def best(self) -> LawFit:
        return self.fits[self.ranking[0]]

    @property
    def drop_fraction(self) -> float:
        """The share of its gauge pressure the chamber lost over the decay window."""
        p = self.gauge_pa
        return float((p[self.start] - p[self.stop - 1]) / p[self.start])

    def distinguishable(self) -> bool:
        """Whether the laws' held-out errors differ by more than a sensor step."""
        errs = [f.holdout_rms_pa for f in self.fits.values()]
        return max(errs) - min(errs) > self.step_pa


# -------------------------------------------------------------------------- the model


def unit_flow_kg_s(law: str, p_abs, air: AirParams):
    """mdot(p) with C = 1 (the laws are linear in C), through the plant's function; floats or arrays."""
    if law == "orifice":
        return np.array([leak_mass_flow_kg_s(law, 1.0, float(p), air.p_atm_pa, air) for p in np.atleast_1d(p_abs)])
    return leak_mass_flow_kg_s(law, 1.0, np.asarray(p_abs, dtype=float), air.p_atm_pa, air)


def pressure_rate_pa_s(law: str, kappa: float, p_abs: float, air: AirParams, n: float = 1.0) -> float:
    """dp/dt = -n R T mdot(p) / V with C/V = kappa [Pa/s]."""
    return -n * air.r_gas_j_per_kg_k * air.t_supply_k * leak_mass_flow_kg_s(law, kappa, float(p_abs), air.p_atm_pa, air)


def simulate(law: str, kappa: float, p0_pa: float, t_s: np.ndarray, air: AirParams, n: float = 1.0) -> np.ndarray:
    """The closed chamber's absolute pressure at ``t_s`` (``t_s[0]`` holds ``p0_pa``)."""
    if len(t_s) == 1:
        return np.array([p0_pa])
    sol = solve_ivp(
        lambda t, y: [pressure_rate_pa_s(law, kappa, y[0], air, n)],
        (float(t_s[0]), float(t_s[-1])),
        [p0_pa],
        t_eval=t_s,
        rtol=1e-8,
        atol=1e-3,
        method="RK45",
    )
    if not sol.success or sol.y.shape[1] != len(t_s):
        raise RuntimeError(f"leak law {law}: the integration failed: {sol.message}")
    return sol.y[0]


# ----------------------------------------------------------------------- the analysis


def sensor_step_pa(p: np.ndarray) -> float:
    """The smallest nonzero step between samples (the sensor's resolution) [Pa]."""
    d = np.abs(np.diff(p))
    d = d[d > 1e-6]
    return float(d.min()) if d.size else 1.0


def decay_window(t_s: np.ndarray, gauge_pa: np.ndarray, step: float) -> tuple[int, int, list[str]]:
    """``(start, stop, notes)``: drop a leading plateau, end where the chamber is empty (module docstring);
    ``step`` is the sensor's resolution [Pa]."""
    first = t_s < t_s[0] + 1.0
    p0 = float(np.median(gauge_pa[first]))
    notes = []
    start = 0
    below = np.nonzero(gauge_pa < p0 - max(10 * step, PLATEAU_DROP * p0))[0]
    if below.size:
        on = np.nonzero(gauge_pa[: below[0]] >= p0 - PLATEAU_STEPS * step)[0]
        start = int(on[-1]) if on.size else 0
        if t_s[start] - t_s[0] > 0.5:
            held = t_s[start] - t_s[0]
            notes.append(f"the pressure holds for the first {held:.1f} s (supply still connected?): the decay starts there")
    empty = np.nonzero(gauge_pa[start:] < EMPTY_FRACTION * gauge_pa[start])[0]
    stop = start + int(empty[0]) if empty.size else len(t_s)
    if empty.size:
        tail = float(np.median(gauge_pa[-10:]))
        notes.append(
            f"the chamber is empty after {t_s[stop - 1] - t_s[start]:.1f} s (gauge below {EMPTY_FRACTION:.0%} of its start); "
            f"the fits stop there (the run ends at {tail / 1e5:.3f} bar gauge, where a sensor offset would dominate)"
        )
    return start, stop, notes


def _initial_kappa(law: str, t: np.ndarray, p_abs: np.ndarray, air: AirParams, n: float) -> float:
    """kappa from a regression of the smoothed dp/dt on the law's flow, positive."""
    w = min(len(t) - (1 - len(t) % 2), 2 * (len(t) // 4) + 1)
    w = max(w, 5)
    if w > len(t):
        return 1e-12
    dt = float(np.median(np.diff(t)))
    dp = savgol_filter(p_abs, w, 1, deriv=1, delta=dt)
    g = n * air.r_gas_j_per_kg_k * air.t_supply_k * unit_flow_kg_s(law, p_abs, air)
    k = -float(np.dot(dp, g) / np.dot(g, g)) if np.dot(g, g) > 0 else 0.0
    if k > 0:
        return k
    drop = max(float(p_abs[0] - p_abs[-1]), 1.0)  # no measurable decay: a rate of one step over the window
    return drop / (t[-1] - t[0]) / max(float(np.mean(g)), 1e-30)


def fit_law(law: str, t: np.ndarray, p_abs: np.ndarray, air: AirParams, n: float = 1.0) -> tuple[float, float]:
    """``(kappa, p0_pa)`` of ``law`` by least squares on the trajectory through the samples ``(t, p_abs)``."""
    kappa, p0, _, _ = fit_law_intervals(law, t, p_abs, air, n)
    return kappa, p0


def fit_law_intervals(
    law: str, t: np.ndarray, p_abs: np.ndarray, air: AirParams, n: float = 1.0
) -> tuple[float, float, tuple[float, float], tuple[float, float]]:
    """:func:`fit_law` and the 95 % intervals of kappa and p0 from the fit's Jacobian: ``cov = inflation
    s^2 (J^T J)^-1``, the inflation counting the neighbouring samples that share one residual
    (:func:`lab.realdata.intervals.residual_inflation`), kappa's interval taken on log kappa."""
    k0 = _initial_kappa(law, t, p_abs, air, n)
    scale = 1e3  # the initial pressure is fitted in kPa around the first sample

    def resid(z):
        return simulate(law, math.exp(z[1]), p_abs[0] + scale * z[0], t, air, n) - p_abs

    res = least_squares(resid, [0.0, math.log(k0)], x_scale=[1.0, 1.0], diff_step=[1e-4, 1e-4], xtol=1e-10, ftol=1e-10)
    kappa, p0 = math.exp(res.x[1]), float(p_abs[0] + scale * res.x[0])
    r, jac = res.fun, res.jac
    s2 = float(r @ r) / max(len(r) - 2, 1)
    cov = residual_inflation(r, 2) * s2 * np.linalg.pinv(jac.T @ jac)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return (
        kappa,
        p0,
        (kappa * math.exp(-Z95 * sd[1]), kappa * math.exp(Z95 * sd[1])),
        (p0 - Z95 * scale * sd[0], p0 + Z95 * scale * sd[0]),
    )


def analyse_chamber(run: ChamberRun, params: RobotParams | None = None, polytropic_n: float = 1.0) -> ChamberAnalysis:
    """Fit every leak law of :data:`LEAK_LAWS` on the first half of the decay, predict the second."""
    air = (params or load_params()).air
    t, p = resample_chamber(run)
    step = sensor_step_pa(run.gauge_pa)
    start, stop, notes = decay_window(t, p, step)
    split = start + (stop - start) // 2
    if split - start < MIN_HALF or stop - split < MIN_HALF:
        raise RealDataError(
            f"{run.path}: the decay has {stop - start} samples after the plateau and before the chamber is empty; "
            f"each half needs {MIN_HALF}"
        )
    p_abs = p + air.p_atm_pa
    tt, pt = t[start:stop], p_abs[start:stop]
    k = split - start
    fits = {}
    for law in LEAK_LAWS:
        kappa, p0, kappa_ci, p0_ci = fit_law_intervals(law, tt[:k], pt[:k], air, polytropic_n)
        model = simulate(law, kappa, p0, tt, air, polytropic_n)
        fits[law] = LawFit(
            law=law,
            kappa=kappa,
            p0_pa=p0,
            train_rms_pa=float(np.sqrt(np.mean((model[:k] - pt[:k]) ** 2))),
            holdout_rms_pa=float(np.sqrt(np.mean((model[k:] - pt[k:]) ** 2))),
            decay_pa_s_at_ref=-pressure_rate_pa_s(law, kappa, air.p_atm_pa + REFERENCE_GAUGE_PA, air, polytropic_n),
            kappa_ci95=kappa_ci,
            p0_ci95_pa=p0_ci,
        )
    ranking = tuple(sorted(fits, key=lambda name: fits[name].holdout_rms_pa))
    constant = float(np.sqrt(np.mean((pt[k:] - np.mean(pt[:k])) ** 2)))
    a = ChamberAnalysis(
        run, t, p, start, split, stop, fits, ranking, constant, fits[ranking[0]].train_rms_pa, step, polytropic_n, ()
    )
    if not a.distinguishable():
        notes.append(
            f"the laws predict the second half within {step / 1e3:.1f} kPa (one sensor step) of each other: "
            f"the run loses {a.drop_fraction:.1%} of its pressure, too little to tell them apart"
        )
    if a.best.holdout_rms_pa >= constant:
        notes.append("no leak law predicts the second half better than a constant pressure")
    return ChamberAnalysis(run, t, p, start, split, stop, fits, ranking, constant, a.noise_pa, step, polytropic_n, tuple(notes))


def find_baseline(analyses: list[ChamberAnalysis], name: str = BASELINE_NAME) -> ChamberAnalysis | None:
    """The baseline chamber among ``analyses`` (material name, case-insensitive), or None."""
    for a in analyses:
        if a.material.lower() == name.lower():
            return a
    return None


def arm_mid_volume_m3(params: RobotParams, joint: int = 1) -> float:
    """Chamber volume of a joint at mid-stroke, V_0 + A L / 2 (MODEL.md §1.3: 3.72e-4 m^3 for J1)."""
    c = params.cylinders[joint - 1]
    return c.dead_volume_a_m3 + c.area_m2 * c.stroke_m / 2.0


def scaled_to_arm(fit: LawFit, params: RobotParams, volume_m3: float | None = None) -> dict:
    """The fitted chamber beside MODEL.md §7.6: its decay at 5 bar gauge (volume-free), the C that gives
    the arm's J1 mid-stroke chamber the same decay, and the chamber's own C when its volume is given."""
    v_mid = arm_mid_volume_m3(params)
    return {
        "decay_kpa_s_at_5bar": fit.decay_pa_s_at_ref / 1e3,
        "arm_mid_volume_m3": v_mid,
        "coeff_same_decay_in_arm": fit.kappa * v_mid,
        "coeff_in_chamber": None if volume_m3 is None else fit.kappa * volume_m3,
        "coeff_units": COEFF_UNITS[fit.law],
        "model_ranges": MODEL_RANGES if fit.law == "linear" else {"decay_kpa_s": MODEL_RANGES["decay_kpa_s"]},
    }
