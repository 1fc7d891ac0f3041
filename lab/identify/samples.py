"""Flow samples of a valve-test run (MODEL.md §6 E1): the chamber pressure turned into valve flow by (6).

With the chamber's volume known (LOG_FORMAT.md's valve tests lock the joint),

    u_k = (V_k (dP/dt)_k + k P_k (dV/dt)_k) / (k - 1)            [W, into the chamber]

dP/dt comes from a quadratic Savitzky-Golay differentiator over ~60 ms (the logged pressures carry
~300 Pa of noise). The samples cover the whole run at the test current (the segment edges the
filter cannot reach excepted), the flat end included; ``moving`` marks those farther than
:data:`END_BAND` from the chamber's end pressure, where dP/dt is more than noise. Fill samples are
taken to the nominal-supply frame by the fits (the homogeneity of (15),
:func:`lab.model.valve.fill_factor_w`) with the measured ``ps`` when the run logs it, else the
sidecar's regulator setting.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import savgol_filter

from lab.errors import IdentificationError
from lab.logs import VALVE_EXPERIMENTS, Run
from lab.model.chamber import volume_rate_a_m3_s, volumes_m3
from lab.model.valve import orifice_mass_flow_kg_s
from lab.params import RobotParams

ROBOT = "pneumatic_3r"
END_BAND = 0.03  #: samples within this fraction of (P_s - P_atm) of the end pressure are the run's flat end [-]
SMOOTH_S = 0.06  #: Savitzky-Golay window, about this long [s] ...
WINDOW_RANGE = (15, 31)  #: ... and clipped to this many samples (odd)
POLYORDER = 2  #: of the Savitzky-Golay fit (its slope at the centre equals the cubic's)
CURRENT_TOL = 0.05  #: rows whose logged current is within this fraction (+ 0.01 mA) of the test's

PathKey = tuple[int, str, str]  #: (joint 1..3, chamber "a"/"b", "fill"/"exhaust")


def not_a_valve_test(where: str, experiment: str) -> str:
    """The message for a run that is not a valve_fill / valve_exhaust run."""
    return f"{where}: experiment is {experiment!r}, not a valve test ({' or '.join(VALVE_EXPERIMENTS)})"


@dataclass(frozen=True, eq=False)
class RunSamples:
    """The flow samples of one valve-test run (arrays of shape ``(n,)``, the whole run)."""

    source: Path  #: the run's CSV
    joint: int  #: 1..3
    chamber: str  #: "a" or "b"
    direction: str  #: "fill" or "exhaust"
    current_ma: float  #: signed test current of the sidecar [mA]
    s: float  #: |i| / i_max, saturated at 1 [-]
    volume_m3: float  #: chamber volume (median over the run) [m^3]
    window: int  #: Savitzky-Golay window [samples]
    n_dropped: int  #: rows that give no sample (segment edges, other currents)
    p_atm_pa: float  #: the run's ambient pressure [Pa]
    t_s: np.ndarray  #: sample times [s]
    p_pa: np.ndarray  #: smoothed chamber pressure [Pa]
    ps_pa: np.ndarray  #: supply pressure: smoothed measured ps, else the sidecar's [Pa]
    u_w: np.ndarray  #: flow along the path (fill: into the chamber, exhaust: out of it) [W]
    orifice_w_per_m2: np.ndarray  #: (14)'s u per m^2 of effective area at these pressures [W/m^2]
    moving: np.ndarray  #: True outside END_BAND of the end pressure (bool)

    @property
    def key(self) -> PathKey:
        return (self.joint, self.chamber, self.direction)

    @property
    def i_abs_ma(self) -> float:
        return round(abs(self.current_ma), 6)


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
    moving = (sp - pp > band) if direction == "fill" else (pp - p_atm > band)
    if moving.sum() < 3:
        raise IdentificationError(f"{where}: no samples left outside {END_BAND:.0%} of the end pressure")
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
        p_atm_pa=p_atm,
        t_s=tt,
        p_pa=pp,
        ps_pa=sp,
        u_w=uu,
        orifice_w_per_m2=np.asarray(phi),
        moving=moving,
    )
