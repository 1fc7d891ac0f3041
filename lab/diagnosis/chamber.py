"""The chamber level: valve flow into the chambers and their pressure dynamics, (6)-(7), (15)-(16).

The prediction is an *H-step simulation* on measured signals: from a window's start t0 the
six chamber pressures are integrated over the horizon H with the nominal model (or a
candidate's), driven by the logged currents (held over each row, as LOG_FORMAT.md says), the
volumes and volume rates from the encoder angles, and the supply pressure the model assumes.
Its error is the measured pressure at t0 + H minus the simulated one:

    e_w = P(t0 + H) - P_sim(t0 + H; P(t0))                                   [Pa]

The pressure at t0 is a central cubic least-squares estimate over 50 ms (about 0.3 sigma of
noise); the one at t0 + H a cubic fitted to the 50 ms *from* t0 + H on (about 0.7 sigma). The
end estimate must not use samples inside the window: a feedback controller computed the
window's currents from those very samples, so their noise would correlate with any change a
candidate makes to the prediction (a delay, say, then "explains" noise on clean data). Unlike
a one-step prediction with a differentiated pressure, the simulation never feeds the measured
(noisy) pressure back into the flow law, so its only noise is that of the two end points;
slow effects (a leak, a heat flow) accumulate over H, fast ones (a valve lag) leave their
mark as the lagged part of the flow.

Windows start every :data:`STRIDE_S`; a window belongs to the fitted part of its run when it
ends before the split, to the held-out part when it starts after it.
"""

from __future__ import annotations

import numpy as np

from lab.diagnosis.data import RunData, savgol
from lab.diagnosis.flows import ValveSet, plant_band
from lab.params import RobotParams

HORIZON_S = 0.5  #: prediction horizon H [s]
STRIDE_S = 0.025  #: spacing of window starts [s]
POINT_WINDOW_S = 0.05  #: cubic Savitzky-Golay window of the pressure estimates [s]
MOTION_WINDOW_S = 0.05  #: cubic Savitzky-Golay window of the joint angles and speeds [s]
RATE_WINDOW_S = 0.03  #: window of the differentiated pressure of the one-step residual [s]
OPEN_MA = 0.5  #: a window with a mean |i| at least this much has its valve "open" [mA]


#: Point estimators of the chamber pressure at a window's start and end: (kind, order, window [s]).
#: "past" fits the samples strictly before the point, "future" the point and those after it,
#: "central" both sides (module docstring: one-sided estimators keep the estimates' noise out of
#: the currents a feedback controller computed inside the window).
ANCHOR = ("central", 3, 0.05)
END = ("future", 3, 0.05)


def point_kernel(spec, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(offsets, weights) of a least-squares polynomial estimate of a signal at a sample
    from the samples at ``offsets`` around it: est[k] = sum_m w_m x[k + offsets_m]."""
    kind, order, window_s = spec
    w = max(int(round(window_s / dt)), order + 2)
    if kind == "past":
        offsets = np.arange(-w, 0)
    elif kind == "future":
        offsets = np.arange(0, w)
    else:
        half = w // 2
        offsets = np.arange(-half, half + 1)
    vander = np.vander(offsets.astype(float), order + 1, increasing=True)
    return offsets, np.linalg.pinv(vander)[0]


def apply_kernel(x: np.ndarray, kernel, fallback: np.ndarray) -> np.ndarray:
    """The kernel's estimate at every row of ``x`` ((n, k)); rows whose support leaves the
    run take ``fallback``."""
    offsets, weights = kernel
    n = len(x)
    out = fallback.copy()
    lo, hi = max(0, -int(offsets.min())), n - max(0, int(offsets.max()))
    if hi <= lo:
        return out
    acc = np.zeros((hi - lo,) + x.shape[1:])
    for m, w in zip(offsets, weights):
        acc += w * x[lo + m : hi + m]
    out[lo:hi] = acc
    return out


class ChamberLevel:
    """One run's chamber data, windows and the H-step simulator (module docstring).

    Chamber arrays have 6 columns: A1 A2 A3 B1 B2 B3.
    """

    def __init__(self, run: RunData, params: RobotParams, horizon_s: float = HORIZON_S) -> None:
        self.run = run
        air = params.air
        self.k = air.k
        self.cp_ts = air.cp_j_per_kg_k * run.t_supply_k  #: cp T_s [J/kg]
        self.r_gas = air.r_gas_j_per_kg_k
        self.cv = air.cp_j_per_kg_k / air.k
        self.p_atm = run.p_atm_pa
        self.ps_nom = run.supply_pa
        self.band = plant_band(self.p_atm, self.ps_nom)
        self.valves = ValveSet(params.valves)
        cyl = params.cylinders
        self.area = np.array([c.area_m2 for c in cyl])
        self.radius = np.array([c.pulley_radius_m for c in cyl])
        self.bore = np.array([c.bore_m for c in cyl])
        dt = self.dt = run.dt
        n = self.n = run.n
        q = savgol(run.q, MOTION_WINDOW_S, dt)
        qd = savgol(run.q, MOTION_WINDOW_S, dt, deriv=1)
        for j in run.locked:
            q[:, j - 1] = np.median(run.q[:, j - 1])
            qd[:, j - 1] = 0.0
        self.q, self.qd = q, qd
        x = self.radius * (q - np.array([c.q_a_end_rad for c in cyl]))
        va = self.area * x + np.array([c.dead_volume_a_m3 for c in cyl])
        vb = self.area * (np.array([c.stroke_m for c in cyl]) - x) + np.array([c.dead_volume_b_m3 for c in cyl])
        dva = self.area * self.radius * qd
        self.v = np.hstack([va, vb])  #: (n, 6) volumes at the samples [m^3]
        self.dv = np.hstack([dva, -dva])  #: (n, 6) volume rates [m^3/s]
        self.v_mid = self._mid(self.v)  #: at the middle of each row's interval
        self.dv_mid = self._mid(self.dv)
        self.p = run.p
        self.p_est = savgol(self.p, POINT_WINDOW_S, dt)  #: (n, 6) smoothed pressures [Pa]
        self.anchor_kernel = point_kernel(ANCHOR, dt)
        self.end_kernel = point_kernel(END, dt)
        self.p_anchor = apply_kernel(self.p, self.anchor_kernel, self.p_est)  #: start estimates [Pa]
        self.p_end = apply_kernel(self.p, self.end_kernel, self.p_est)  #: end estimates [Pa]
        self.i = run.i
        self.ps_meas = None if run.ps is None else savgol(run.ps, POINT_WINDOW_S, dt)
        self.n_h = max(2, int(round(horizon_s / dt)))
        stride = max(1, int(round(STRIDE_S / dt)))
        lead = max(0, -int(self.anchor_kernel[0].min()))
        tail = max(0, int(self.end_kernel[0].max()))
        self.starts = np.arange(lead, n - self.n_h - tail, stride)
        ends = self.starts + self.n_h
        self.fit = ends < run.n_fit  #: windows of the fitted part
        self.held = self.starts >= run.n_fit  #: windows of the held-out part
        cur = np.abs(self.i)
        csum = np.vstack([np.zeros((1, 3)), np.cumsum(cur, axis=0)])
        mean_i = (csum[ends] - csum[self.starts]) / self.n_h
        self.open = np.hstack([mean_i, mean_i]) >= OPEN_MA  #: (n_w, 6) valve passing flow
        #: measured change of each chamber over each window [Pa]
        self.change = self.p_end[ends] - self.p_anchor[self.starts]
        self._nominal: np.ndarray | None = None

    @staticmethod
    def _mid(x: np.ndarray) -> np.ndarray:
        out = x.copy()
        out[:-1] = 0.5 * (x[:-1] + x[1:])
        return out

    # ------------------------------------------------------------------ the model
    def rate(self, p, i_v, ps, v, dv, u_extra=None, band=None):
        """dP/dt of (6)-(7) for the six chambers [Pa/s]; ``u_extra`` adds to the valve flows [W]."""
        lo, hi = band if band is not None else self.band
        ua, ub = self.valves.flows(i_v, p[..., :3], p[..., 3:], ps, lo, hi)
        u = np.concatenate([ua, ub], axis=-1)
        if u_extra is not None:
            u = u + u_extra
        return ((self.k - 1.0) * u - self.k * p * dv) / v

    def valve_flows(self, i_v=None, ps=None) -> np.ndarray:
        """(n, 6) valve flows at the measured pressures [W] (nominal current and supply by default)."""
        i_v = self.i if i_v is None else i_v
        if ps is None:
            ps_arg, band = self.ps_nom, self.band
        else:
            ps_arg, band = ps[:, None], plant_band(self.p_atm, ps[:, None])
        ua, ub = self.valves.flows(i_v, self.p_est[:, :3], self.p_est[:, 3:], ps_arg, *band)
        return np.hstack([ua, ub])

    def simulate(self, i_v=None, ps=None, u_extra=None, p0=None) -> np.ndarray:
        """Pressures (n_w, 6) at the end of every window, integrated from ``p0`` (default: the
        estimates at the starts) with the currents ``i_v`` (n, 3) held over each row (default:
        the logged ones), the supply ``ps`` (n,) (default: the sidecar's, constant) and extra
        flows ``u_extra`` (n, 6) [W] (see :class:`ChamberBatch`)."""
        return ChamberBatch([self]).simulate([{"i_v": i_v, "ps": ps, "u_extra": u_extra}], None if p0 is None else [p0])[0]

    def errors(self, p_end: np.ndarray) -> np.ndarray:
        """(n_w, 6) prediction errors: measured minus simulated pressure at the window ends [Pa]."""
        return self.p_end[self.starts + self.n_h] - p_end

    def nominal_errors(self) -> np.ndarray:
        if self._nominal is None:
            self._nominal = self.errors(self.simulate())
        return self._nominal

    def noise_floor(self, seed: int = 0, draws: int = 2) -> np.ndarray:
        """(n_w, 6) mean square of the error that the transducers' noise alone puts in each window
        [Pa^2]: the noise (at its estimated level, white) is added to the pressures and the
        nominal error recomputed (Monte Carlo, ``draws`` draws)."""
        rng = np.random.default_rng(seed)
        sigma = self.run.pressure_noise_pa
        acc = np.zeros((len(self.starts), 6))
        for _ in range(draws):
            noisy = self.p + rng.standard_normal(self.p.shape) * sigma
            smooth = savgol(noisy, POINT_WINDOW_S, self.dt)
            start = apply_kernel(noisy, self.anchor_kernel, smooth)[self.starts]
            end = apply_kernel(noisy, self.end_kernel, smooth)[self.starts + self.n_h]
            diff = (end - self.simulate(p0=start)) - self.nominal_errors()
            acc += diff * diff
        return acc / draws

    # ------------------------------------------------------------------ one-step view
    def rate_residual(self, i_v=None, ps=None, u_extra=None) -> np.ndarray:
        """(n, 6) one-step residual: differentiated measured pressure minus the model's rate
        at the measured state [Pa/s] (for spectra and operating conditions, not the metric)."""
        dp = savgol(self.p, RATE_WINDOW_S, self.dt, deriv=1)
        i_v = self.i if i_v is None else i_v
        if ps is None:
            ps_arg, band = self.ps_nom, self.band
        else:
            ps_arg, band = ps[:, None], plant_band(self.p_atm, ps[:, None])
        prev = np.vstack([i_v[:1], i_v[:-1]])  # the derivative at t_k straddles rows k-1 and k
        r_prev = self.rate(self.p_est, prev, ps_arg, self.v, self.dv, None if u_extra is None else u_extra, band)
        r_now = self.rate(self.p_est, i_v, ps_arg, self.v, self.dv, None if u_extra is None else u_extra, band)
        return dp - 0.5 * (r_prev + r_now)

    # ------------------------------------------------------------------ thermal state
    def wetted_area(self) -> np.ndarray:
        """(n, 6) wall area of each chamber, A_w = 2A + pi D V / A (MODEL.md §2.2(b)) [m^2]."""
        a6 = np.concatenate([self.area, self.area])
        d6 = np.concatenate([self.bore, self.bore])
        return 2.0 * a6 + np.pi * d6 * self.v / a6

    def temperatures(self, film: np.ndarray, u_valve: np.ndarray | None = None) -> np.ndarray:
        """Air temperatures (n, 6, m) [K] along the run for each of the m film coefficients h
        [W/(m^2 K)] in ``film`` ((m,), or (6, m): one per chamber), integrated from T = T_s with the measured pressures and volumes
        and the nominal mass flows u / (cp T_s) (MODEL.md §2.2(b), walls at T_s):

            dT/dt = T / (P V) [(k-1) (u' + h A_w (T_w - T)) - (k-1) P dV/dt - R T u/(cp T_s)],

        with u' = u T / T_s for an exhaust (u < 0), else u."""
        u = self.valve_flows() if u_valve is None else u_valve
        film = np.asarray(film, dtype=float)
        if film.ndim == 1:
            film = np.broadcast_to(film, (6, len(film)))
        tw = self.run.t_supply_k
        km1 = self.k - 1.0
        aw = self.wetted_area()
        pv = self.p_est * self.v
        out = np.empty((self.n, 6, film.shape[1]))
        temp = np.full((6, film.shape[1]), tw)
        dt = self.dt
        mdot_r = self.r_gas * u / self.cp_ts  # R mdot
        for k in range(self.n):
            out[k] = temp
            uk = u[k][:, None]
            u_eff = np.where(uk < 0.0, uk * temp / tw, uk)
            heat = film * aw[k][:, None] * (tw - temp)
            dtemp = temp / pv[k][:, None] * (km1 * (u_eff + heat) - km1 * (self.p_est[k] * self.dv[k])[:, None] - mdot_r[k][:, None] * temp)
            temp = np.clip(temp + dt * dtemp, 0.5 * tw, 2.0 * tw)
        return out


class ChamberBatch:
    """The windows of several runs (one sample spacing) simulated together.

    Each run is padded to a whole number of strides and the runs are laid end to end, so
    that every window of every run starts on the common stride; windows straddling two runs
    are simulated and dropped. Within a row the valve law (15)-(16) is a quadratic in the
    (clamped) chamber pressure with coefficients fixed by the row's current and supply, so
    the rate of (6)-(7) is precomputed per row as

        dP/dt = (k-1)/V (K0 + u_extra + K1 Pc + K2 Pc^2) - k dV/dt P / V,  Pc = clip(P, lo, hi),

        and each step of the midpoint rule costs a few array operations over all windows.
    """

    def __init__(self, levels: list[ChamberLevel]) -> None:
        self.levels = levels
        first = levels[0]
        self.dt, self.n_h = first.dt, first.n_h
        self.stride = int(first.starts[1] - first.starts[0]) if len(first.starts) > 1 else 1
        for lv in levels:
            if abs(lv.dt - self.dt) > 1e-12 or lv.n_h != self.n_h:
                raise ValueError("a chamber batch needs runs of one sample spacing")
        self.offsets, lengths = [], []
        total = 0
        for lv in levels:
            self.offsets.append(total)
            length = -(-lv.n // self.stride) * self.stride
            lengths.append(length)
            total += length
        self.total = total
        self.lengths = lengths
        self.starts = np.arange(0, total - self.n_h, self.stride)
        self.select = [(off + lv.starts) // self.stride for off, lv in zip(self.offsets, levels)]
        km1, k = first.k - 1.0, first.k
        self.g1 = self._cat([km1 / lv.v for lv in levels])
        self.g2 = self._cat([km1 / lv.v_mid for lv in levels])
        self.w1 = self._cat([-k * lv.dv / lv.v for lv in levels])
        self.w2 = self._cat([-k * lv.dv_mid / lv.v_mid for lv in levels])
        self.p_anchor = self._cat([lv.p_anchor for lv in levels])

    def _cat(self, arrays: list[np.ndarray]) -> np.ndarray:
        """Concatenate per-run (n, ...) arrays, each padded with its last row."""
        out = []
        for a, length in zip(arrays, self.lengths):
            pad = length - len(a)
            out.append(np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) if pad else a)
        return np.concatenate(out)

    def _views(self, x: np.ndarray):
        from numpy.lib.stride_tricks import sliding_window_view

        return sliding_window_view(x, self.n_h, axis=0)[:: self.stride][: len(self.starts)]

    def coefficients(self, lv: ChamberLevel, i_v, ps, u_extra):
        """Per-row (K0 + u_extra, K1, K2, lo, hi) of one run (module docstring)."""
        vs = lv.valves
        i_v = lv.i if i_v is None else i_v
        if ps is None:
            ps_col = np.full((lv.n, 1), lv.ps_nom)
        else:
            ps_col = np.asarray(ps, dtype=float)[:, None]
        lo, hi = plant_band(lv.p_atm, ps_col)
        r = ps_col / vs.ps0
        s = np.minimum(np.abs(i_v) / vs.i_max, 1.0)
        h = ((1.0 + vs.gamma) - vs.gamma * s) * s
        pos = (i_v > 0.0).astype(float)
        neg = (i_v < 0.0).astype(float)
        fa, ea, fb, eb = vs.fill_a, vs.exh_a, vs.fill_b, vs.exh_b
        hp, hn = h * pos, h * neg
        ka = [hp * r * fa[0] - hn * ea[0], hp * fa[1] - hn * ea[1], hp * fa[2] / r - hn * ea[2]]
        kb = [-hp * eb[0] + hn * r * fb[0], -hp * eb[1] + hn * fb[1], -hp * eb[2] + hn * fb[2] / r]
        k0 = np.hstack([ka[0], kb[0]])
        if u_extra is not None:
            k0 = k0 + u_extra
        return k0, np.hstack([ka[1], kb[1]]), np.hstack([ka[2], kb[2]]), lo, hi

    def simulate(self, inputs: list[dict], p0: list[np.ndarray] | None = None) -> list[np.ndarray]:
        """Window-end pressures (n_w, 6) of each run; ``inputs[r]`` holds run r's ``i_v``,
        ``ps`` and ``u_extra`` (each None for the nominal)."""
        parts = [self.coefficients(lv, d.get("i_v"), d.get("ps"), d.get("u_extra")) for lv, d in zip(self.levels, inputs)]
        k0, k1, k2, lo, hi = (self._cat([p[m] for p in parts]) for m in range(5))
        views = [self._views(x) for x in (k0, k1, k2, lo, hi, self.g1, self.g2, self.w1, self.w2)]
        v_k0, v_k1, v_k2, v_lo, v_hi, v_g1, v_g2, v_w1, v_w2 = views
        if p0 is None:
            p = self.p_anchor[self.starts].copy()
        else:
            p = self.p_anchor[self.starts].copy()
            for sel, start in zip(self.select, p0):
                p[sel] = start
        dt, half = self.dt, 0.5 * self.dt
        for m in range(self.n_h):
            a0, a1, a2 = v_k0[:, :, m], v_k1[:, :, m], v_k2[:, :, m]
            lo_m, hi_m = v_lo[:, :, m], v_hi[:, :, m]
            pc = np.minimum(np.maximum(p, lo_m), hi_m)
            r1 = v_g1[:, :, m] * (a0 + (a1 + a2 * pc) * pc) + v_w1[:, :, m] * p
            ph = p + half * r1
            pc = np.minimum(np.maximum(ph, lo_m), hi_m)
            p = p + dt * (v_g2[:, :, m] * (a0 + (a1 + a2 * pc) * pc) + v_w2[:, :, m] * ph)
        return [p[sel] for sel in self.select]
