"""What the candidate effects do to the signals the nominal model is driven by.

Each function maps the logged command (held over each row) to the current the valve acts
on during each row, or integrates a state the nominal model lacks (the supply pressure).
Currents are returned as row averages: the H-step simulator holds one value per row.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.signal import cont2discrete, lfilter

from lab.diagnosis.flows import ValveSet, plant_band

DAMPING = 0.707  #: spool damping of the second-order candidate (MODEL.md §4.5)


def _row_average(x: np.ndarray) -> np.ndarray:
    """Average over each row's interval of a signal known at the samples (trapezoid)."""
    out = x.copy()
    out[:-1] = 0.5 * (x[:-1] + x[1:])
    return out


@lru_cache(maxsize=256)
def _spool_filter(natural_hz: float, dt: float, damping: float = DAMPING) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of the second-order lag sampled with a held input (exact)."""
    w = 2.0 * np.pi * natural_hz
    num, den, _ = cont2discrete(([w * w], [1.0, 2.0 * damping * w, w * w]), dt, method="zoh")
    return np.ravel(num), np.asarray(den)


def spool_lag(i_ma: np.ndarray, natural_hz, dt: float, i_max_ma: float = 10.0, damping=DAMPING) -> np.ndarray:
    """(n, 3) spool current of a second-order lag (natural frequency ``natural_hz`` and
    ``damping`` per joint; at 0.707, -3 dB and 90 degrees at the natural frequency), driven by
    the held command from rest, clipped to +-``i_max_ma``, averaged over each row. ``inf``
    passes the command."""
    out = np.empty_like(i_ma)
    zeta = np.broadcast_to(np.asarray(damping, dtype=float), (i_ma.shape[1],))
    for j in range(i_ma.shape[1]):
        f = float(np.broadcast_to(natural_hz, (i_ma.shape[1],))[j])
        if not np.isfinite(f):
            out[:, j] = i_ma[:, j]
            continue
        num, den = _spool_filter(f, float(dt), float(zeta[j]))
        y = lfilter(num, den, np.append(i_ma[:, j], i_ma[-1, j]))  # y[k]: spool at t_k (rows < k held; rest at t_0)
        y, nxt = y[:-1], y[1:]  # at t_k and t_k+1
        out[:, j] = np.clip(0.5 * (y + nxt), -i_max_ma, i_max_ma)
    return out


def delayed(i_ma: np.ndarray, delay_s, dt: float) -> np.ndarray:
    """(n, 3) row averages of the command delayed by ``delay_s`` per joint (zero before the start)."""
    n = len(i_ma)
    out = np.empty_like(i_ma)
    for j in range(i_ma.shape[1]):
        d = float(np.broadcast_to(delay_s, (i_ma.shape[1],))[j]) / dt
        whole = int(np.floor(d))
        frac = d - whole
        x = np.concatenate([np.zeros(whole + 1), i_ma[:, j]])  # x[m + whole + 1] = i[m]
        k = np.arange(n)
        cur = x[k + 1]  # i[k - whole]
        prev = x[k]  # i[k - whole - 1]
        out[:, j] = frac * prev + (1.0 - frac) * cur
    return out


def saturated(i_ma: np.ndarray, i_sat_ma) -> np.ndarray:
    """(n, 3) the command clipped at +-``i_sat_ma`` per joint: the flow stops growing there."""
    top = np.broadcast_to(np.asarray(i_sat_ma, dtype=float), (i_ma.shape[1],))
    return np.clip(i_ma, -top, top)


def supply_pressure(
    valves: ValveSet,
    i_ma: np.ndarray,
    pa: np.ndarray,
    pb: np.ndarray,
    p_set_pa: float,
    p_atm_pa: float,
    conductance_kg_s_pa: np.ndarray,
    dt: float,
    cp_ts: float,
    rt_s: float,
    volume_m3: float = 1.0e-3,
    max_flow_kg_s: float = 0.02,
) -> np.ndarray:
    """(n, m) supply pressure integrated along the run for each regulator conductance G
    (MODEL.md §7.4): dPs/dt = R T_s / V_s (clip(G (P_set - Ps), 0, max) - sum of fill flows),
    the fill flows from the valve law at the measured chamber pressures."""
    g = np.asarray(conductance_kg_s_pa, dtype=float)
    n = len(i_ma)
    out = np.empty((n, len(g)))
    ps = np.full(len(g), p_set_pa)
    for k in range(n):
        out[k] = ps
        col = ps[:, None]
        lo, hi = plant_band(p_atm_pa, col)
        drawn = valves.fill_w(i_ma[k][None, :], pa[k][None, :], pb[k][None, :], col, lo, hi).sum(axis=1)
        reg = np.clip(g * (p_set_pa - ps), 0.0, max_flow_kg_s)
        ps = ps + dt * rt_s / volume_m3 * (reg - drawn / cp_ts)
    return out
