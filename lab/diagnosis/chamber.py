"""The chamber level: valve flow into the chambers and their pressure dynamics, (6)-(7), (15)-(16).

The prediction is a *multi-step simulation* on measured signals. From the start t0 of each
window the six chamber pressures are integrated over the horizon H with the nominal model (or
a candidate's), driven by the logged currents (held over each row, as LOG_FORMAT.md says), the
volumes and volume rates from the encoder angles and the supply pressure the model assumes;
the error is the measured pressure minus the simulated one at every sample of the window:

    e_w(t) = P(t) - P_sim(t; P^(t0)),   t0 < t <= t0 + H                     [Pa]

The start value P^(t0) is estimated from the samples strictly *before* t0: a line fitted to the
last :data:`ANCHOR_WINDOW_S` of the pressure minus the nominal model's integral of its own rate
(that integral takes out the kinks the flow makes at every change of current, so that a line
fits what is left), extrapolated to t0. Nothing of a window's own samples enters its start
value and the simulation never feeds a measured pressure back into the flow law: the noise of
the transducer at t is independent of the simulated P_sim(t), which depends on the currents
before t only. That matters on closed-loop data, where a feedback controller computes each
current from the pressure it has just read: an estimate that used the window's samples would
share their noise with the currents, and a candidate that changes how the currents act (a
delay, a lag) would then "explain" noise on clean data.

Slow effects (a leak, a heat flow) accumulate along the window; fast ones (a valve lag, a
delay) show right after each change of current. Windows start every :data:`STRIDE_S`; a
window belongs to the fitted part of its run when it ends before the split, to the held-out
part when its start estimate begins after it.
"""

from __future__ import annotations

import numpy as np

from lab import jit
from lab.diagnosis.data import RunData, noise_std, savgol
from lab.diagnosis.flows import ValveSet, plant_band
from lab.model.valve import PLANT_EXTENSION
from lab.params import RobotParams

HORIZON_S = 0.5  #: prediction horizon H [s]
STRIDE_S = 0.025  #: spacing of window starts [s]
ANCHOR_WINDOW_S = 0.06  #: samples before a window's start fitted for its start value [s]
POINT_WINDOW_S = 0.05  #: cubic Savitzky-Golay window of the smoothed pressures [s]
MOTION_WINDOW_S = 0.05  #: cubic Savitzky-Golay window of the joint angles and speeds [s]
RATE_WINDOW_S = 0.03  #: window of the differentiated pressure of the one-step residual [s]
OPEN_MA = 0.5  #: a window with a mean |i| at least this much has its valve "open" [mA]


def anchor_kernel(dt: float, window_s: float = ANCHOR_WINDOW_S) -> tuple[np.ndarray, np.ndarray]:
    """(offsets, weights) of the start estimate: the least-squares line through the samples
    at offsets -w..-1, evaluated at offset 0: est[k] = sum_m w_m x[k + offsets_m]."""
    w = max(int(round(window_s / dt)), 3)
    offsets = np.arange(-w, 0)
    vander = np.vander(offsets.astype(float), 2, increasing=True)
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
    """One run's chamber data and windows (module docstring). Chamber arrays have 6 columns:
    A1 A2 A3 B1 B2 B3; window errors have shape (n_w, 6, n_h)."""

    def __init__(self, run: RunData, params: RobotParams, horizon_s: float = HORIZON_S) -> None:
        self.run = run
        air = params.air
        self.k = air.k
        self.cp_ts = air.cp_j_per_kg_k * run.t_supply_k  #: cp T_s [J/kg]
        self.r_gas = air.r_gas_j_per_kg_k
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
        self.i = run.i
        self.ps_meas = None if run.ps is None else savgol(run.ps, POINT_WINDOW_S, dt)
        self.kernel = anchor_kernel(dt)
        self.p_est_mid = self._mid(self.p_est)
        #: the valve surfaces at the smoothed pressures mid-row, nominal supply (every model's
        #: integral of its rate but a supply's)
        self.ports_mid = self.valves.ports(self.p_est_mid[:, :3], self.p_est_mid[:, 3:], self.ps_nom, *self.band)
        self.trend = self.model_integral()  #: the nominal model's integral of its rate [Pa]
        #: transducer noise of each chamber [Pa], from the pressure less the model's kinks
        self.sigma = noise_std(self.p - self.trend)
        self.p_anchor = self.start_values()  #: (n, 6) the nominal model's start values [Pa]
        self.n_h = max(2, int(round(horizon_s / dt)))
        #: samples between window starts (runs of one rate may still differ: time stamps with
        #: rounding put STRIDE_S / dt either side of a half, 12.5 -> 12 or 13 at 500 Hz)
        self.stride = stride = max(1, int(round(STRIDE_S / dt)))
        lead = -(-len(self.kernel[0]) // stride) * stride  # whole strides (ChamberBatch)
        self.lead = len(self.kernel[0])
        self.starts = np.arange(lead, n - self.n_h, stride)
        ends = self.starts + self.n_h
        self.fit = ends < run.n_fit  #: windows of the fitted part
        self.held = self.starts - self.lead >= run.n_fit  #: windows of the held-out part
        cur = np.abs(self.i)
        csum = np.vstack([np.zeros((1, 3)), np.cumsum(cur, axis=0)])
        mean_i = (csum[ends] - csum[self.starts]) / self.n_h
        self.open = np.hstack([mean_i, mean_i]) >= OPEN_MA  #: (n_w, 6) valve passing flow
        ref = (self.p - self.p_anchor) ** 2  # the error of a start estimate at its own sample
        cref = np.vstack([np.zeros((1, 6)), np.cumsum(ref, axis=0)])
        #: (n_w, 6) sum over each window of the squared "age zero" error: the same samples'
        #: noise, against which the metric measures the windows' errors
        self.ref_sse = cref[ends + 1] - cref[self.starts + 1]
        #: (n_w, 6) spread of each chamber's pressure about the run's mean [Pa^2 * samples]
        self.spread = np.full((len(self.starts), 6), 1.0) * np.mean((self.p_est - self.p_est.mean(axis=0)) ** 2, axis=0)

    @staticmethod
    def _mid(x: np.ndarray) -> np.ndarray:
        out = x.copy()
        out[:-1] = 0.5 * (x[:-1] + x[1:])
        return out

    def model_integral(self, i_v=None, ps=None, u_extra=None) -> np.ndarray:
        """(n, 6) the running integral of a model's rate along the measured pressures [Pa]."""
        i_v = self.i if i_v is None else i_v
        if ps is None:
            ps_arg, band, ports = self.ps_nom, self.band, self.ports_mid
        else:
            mid = self._mid(np.asarray(ps, dtype=float))[:, None]
            ps_arg, band, ports = mid, plant_band(self.p_atm, mid), None
        rates = self.rate(self.p_est_mid, i_v, ps_arg, self.v_mid, self.dv_mid, u_extra, band, ports)
        return np.vstack([np.zeros((1, 6)), np.cumsum(rates[:-1] * self.dt, axis=0)])

    def start_values(self, i_v=None, ps=None, u_extra=None, rows: np.ndarray | None = None) -> np.ndarray:
        """(n, 6) start value of a window at every sample under a model (default: the nominal):
        the line through the previous samples of the pressure *less the model's integral of its
        rate*, extrapolated, plus that integral. Each model takes out its own kinks, so that
        a model with a lag is not started from a value bent by the lag it explains. ``rows``:
        only at these samples (len(rows), 6), each with its whole support inside the run (the
        window starts)."""
        trend = self.model_integral(i_v, ps, u_extra)
        if rows is None:
            return apply_kernel(self.p - trend, self.kernel, self.p_est - trend) + trend
        x = self.p - trend
        acc = np.zeros((len(rows), 6))
        for m, w in zip(*self.kernel):  # as apply_kernel sums, at the rows only
            acc += w * x[rows + m]
        return acc + trend[rows]

    @property
    def anchor_gain(self) -> float:
        """Sum of the squared start-estimate weights: its noise is sigma^2 times this."""
        return float(np.dot(self.kernel[1], self.kernel[1]))

    # ------------------------------------------------------------------ the model
    def rate(self, p, i_v, ps, v, dv, u_extra=None, band=None, ports=None):
        """dP/dt of (6)-(7) for the six chambers [Pa/s]; ``u_extra`` adds to the valve flows [W];
        ``ports``: the valves' :meth:`ValveSet.ports` at ``p``, ``ps`` and ``band`` when known."""
        lo, hi = band if band is not None else self.band
        if ports is None:
            ports = self.valves.ports(p[..., :3], p[..., 3:], ps, lo, hi)
        ua, ub = self.valves.combine(i_v, ports)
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
        [W/(m^2 K)] in ``film`` ((m,), or (6, m): one per chamber), integrated from T = T_s with
        the measured pressures and volumes and the nominal mass flows u / (cp T_s) (MODEL.md §2.2(b), walls at T_s):

            dT/dt = T / (P V) [(k-1) (u' + h A_w (T_w - T)) - (k-1) P dV/dt - R T u/(cp T_s)],

        with u' = u T / T_s for an exhaust (u < 0), else u."""
        u = self.valve_flows() if u_valve is None else u_valve
        film = np.asarray(film, dtype=float)
        if film.ndim == 1:
            film = np.broadcast_to(film, (6, len(film)))
        out = np.empty((self.n, 6, film.shape[1]))
        _temperatures(
            u, np.ascontiguousarray(film), self.wetted_area(), self.p_est * self.v, self.p_est, self.dv,
            self.r_gas * u / self.cp_ts, self.run.t_supply_k, self.k - 1.0, self.dt, out,
        )  # fmt: skip
        return out


@jit.kernel
def _temperatures(u, film, aw, pv, p, dv, r_mdot, tw, km1, dt, out):
    """Euler steps of :meth:`ChamberLevel.temperatures` into ``out`` (n, 6, m) [K] (compiled):
    u, aw, pv = P V, p, dv, r_mdot = R u / (cp T_s) per row and chamber; film (6, m); T from T_s,
    held within [T_s / 2, 2 T_s]."""
    temp = np.full((6, out.shape[2]), tw)
    for k in range(out.shape[0]):
        for c in range(6):
            uk, work = u[k, c], km1 * p[k, c] * dv[k, c]
            for j in range(out.shape[2]):
                t = temp[c, j]
                out[k, c, j] = t
                u_eff = uk * t / tw if uk < 0.0 else uk
                heat = film[c, j] * aw[k, c] * (tw - t)
                t = t + dt * (t / pv[k, c] * (km1 * (u_eff + heat) - work - r_mdot[k, c] * t))
                temp[c, j] = min(max(t, 0.5 * tw), 2.0 * tw)


@jit.kernel
def _pairwise_sum(x, n):
    """The sum of ``x[:n]`` in numpy's order (its pairwise summation of a contiguous axis: the
    same float as ``np.sum``), for the compiled kernels below (compiled)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += x[i]
        return res
    if n <= 128:
        r0, r1, r2, r3, r4, r5, r6, r7 = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
        i = 8
        while i < n - n % 8:
            r0, r1, r2, r3 = r0 + x[i], r1 + x[i + 1], r2 + x[i + 2], r3 + x[i + 3]
            r4, r5, r6, r7 = r4 + x[i + 4], r5 + x[i + 5], r6 + x[i + 6], r7 + x[i + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += x[i]
            i += 1
        return res
    half = n // 2
    half -= half % 8
    return _pairwise_sum(x, half) + _pairwise_sum(x[half:], n - half)


@jit.kernel
def _midpoint_windows(k0, k1, k2, lo, hi, g1, g2, w1, w2, p, stride, dt, meas, out, sse):
    """The midpoint rule of :class:`ChamberBatch` over every window w (rows w*stride .. + n_h)
    from ``p[w, c]``, compared with the measured pressures ``meas`` (rows, 6): ``sse[w, c]``
    the sum of chamber c's squared errors meas - P over the window (numpy's order), and,
    unless ``out`` is empty, ``out[w, c, m]`` the error after step m (compiled).

    Row by row: the windows in flight over a row share its coefficients, so they are stepped
    side by side (one lane each, vectorised); each window's errors wait in a ring of rows
    until its last step, then are summed. Every window sees the very operations of a
    window-by-window loop, in the same order (the same floats)."""
    half = 0.5 * dt
    n_w, n_h = p.shape[0], out.shape[2]
    if n_w == 0:
        return
    keep = out.shape[0] > 0
    lanes = -(-n_h // stride)  # windows in flight at once, at most
    lanes = -(-lanes // 8) * 8
    x_now = np.zeros((6, lanes))  # lanes without a window step harmless values
    ring = np.empty((6, n_h, lanes))  # errors by row (modulo n_h) and lane
    sq = np.empty(n_h)
    for r in range((n_w - 1) * stride + n_h):
        if r % stride == 0 and r // stride < n_w:
            w = r // stride
            for c in range(6):
                x_now[c, w % lanes] = p[w, c]
        for c in range(6):
            a0, a1, a2, low, high = k0[r, c], k1[r, c], k2[r, c], lo[r, c], hi[r, c]
            b1, b2, v1, v2, pm = g1[r, c], g2[r, c], w1[r, c], w2[r, c], meas[r + 1, c]
            xc, ec = x_now[c], ring[c, r % n_h]
            for j in range(lanes):
                x = xc[j]
                pc = low if low > x else x  # min(max(x, low), high)
                pc = high if high < pc else pc
                ph = x + half * (b1 * (a0 + (a1 + a2 * pc) * pc) + v1 * x)
                pc = low if low > ph else ph
                pc = high if high < pc else pc
                x = x + dt * (b2 * (a0 + (a1 + a2 * pc) * pc) + v2 * ph)
                xc[j] = x
                ec[j] = pm - x
        first = r - (n_h - 1)  # the first row of the window that ends here
        if first >= 0 and first % stride == 0:
            w = first // stride
            for c in range(6):
                q = first % n_h
                for m in range(n_h):
                    e = ring[c, q, w % lanes]
                    sq[m] = e * e
                    if keep:
                        out[w, c, m] = e
                    q = q + 1 if q + 1 < n_h else 0
                sse[w, c] = _pairwise_sum(sq, n_h)


@jit.kernel
def window_noise_weights(e0, e1, phi, held, starts, offsets, kern, w):
    """Into ``w`` (n, 6), zeroed: the weights of :meth:`lab.diagnosis.bundle.Bundle.chamber_result`,
    d = e0 - e1 on the held-out windows: each sample's sum of the d of the windows that see it
    (oldest window last), then minus kern_m sum_t phi d of each window at its start's offset m
    (the start estimates' noise) — numpy's order of additions (compiled)."""
    n_w, n_h = e0.shape[0], e0.shape[2]
    n = w.shape[0]
    first = 0  # the first window whose samples reach row k
    for k in range(n):
        while first < n_w and starts[first] + n_h < k:
            first += 1
        last = first
        while last < n_w and starts[last] + 1 <= k:
            last += 1
        for wi in range(last - 1, first - 1, -1):  # step m = k - 1 - start rising
            if held[wi]:
                m = k - 1 - starts[wi]
                for c in range(6):
                    w[k, c] += e0[wi, c, m] - e1[wi, c, m]
    prod = np.empty(n_h)
    anchor = np.zeros((n_w, 6))
    for wi in range(n_w):
        if held[wi]:
            for c in range(6):
                for m in range(n_h):
                    prod[m] = phi[wi, c, m] * (e0[wi, c, m] - e1[wi, c, m])
                anchor[wi, c] = _pairwise_sum(prod, n_h)
    for j in range(len(offsets)):
        a = -kern[j]
        for wi in range(n_w):
            if held[wi]:
                for c in range(6):
                    w[starts[wi] + offsets[j], c] += a * anchor[wi, c]


@jit.kernel
def _row_coefficients(i_v, ps, p_atm, extension, ps0, i_max, gamma, fa, ea, fb, eb, k0, k1, k2, lo, hi):
    """Per row of one run: the valve law's (K0, K1, K2) of the six chambers (:class:`ChamberBatch`)
    for the currents ``i_v`` (n, 3) [mA] and the supply ``ps`` (n,) [Pa], and the band (lo, hi)
    (n, 1) where the surfaces hold, [P_atm, P_s] widened by ``extension`` of P_s - P_atm
    (:func:`plant_band`); ``fa, ea, fb, eb`` the surfaces' coefficients (3, 3 joints) (compiled)."""
    for k in range(i_v.shape[0]):
        ext = extension * (ps[k] - p_atm)
        lo[k, 0] = p_atm - ext
        hi[k, 0] = ps[k] + ext
        for j in range(3):
            i = i_v[k, j]
            r = ps[k] / ps0[j]
            s = min(abs(i) / i_max[j], 1.0)
            h = ((1.0 + gamma[j]) - gamma[j] * s) * s
            hp = h * (1.0 if i > 0.0 else 0.0)  # the fill of A and exhaust of B open
            hn = h * (1.0 if i < 0.0 else 0.0)
            k0[k, j] = hp * r * fa[0, j] - hn * ea[0, j]
            k1[k, j] = hp * fa[1, j] - hn * ea[1, j]
            k2[k, j] = hp * fa[2, j] / r - hn * ea[2, j]
            k0[k, 3 + j] = -hp * eb[0, j] + hn * r * fb[0, j]
            k1[k, 3 + j] = -hp * eb[1, j] + hn * fb[1, j]
            k2[k, 3 + j] = -hp * eb[2, j] + hn * fb[2, j] / r


class ChamberBatch:
    """The windows of several runs (one sample spacing, one stride) simulated together.

    Each run is padded to a whole number of strides and the runs are laid end to end, so
    that every window of every run starts on the common stride; windows straddling two runs
    are simulated and dropped. Within a row the valve law (15)-(16) is a quadratic in the
    (clamped) chamber pressure with coefficients fixed by the row's current and supply, so
    the rate of (6)-(7) is precomputed per row as

        dP/dt = (k-1)/V (K0 + u_extra + K1 Pc + K2 Pc^2) - k dV/dt P / V,  Pc = clip(P, lo, hi),

    and each step of the midpoint rule costs a few operations per window and chamber (compiled).
    """

    def __init__(self, levels: list[ChamberLevel]) -> None:
        self.levels = levels
        first = levels[0]
        self.dt, self.n_h = first.dt, first.n_h
        self.stride = first.stride
        for lv in levels:
            if abs(lv.dt - self.dt) > 1e-12 or lv.n_h != self.n_h or lv.stride != self.stride:
                raise ValueError("a chamber batch needs runs of one sample spacing and one window stride")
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
        #: each run's windows: consecutive in the batch (offsets and starts are whole strides), so slices
        self.select = [slice((off + lv.starts[0]) // self.stride, (off + lv.starts[-1]) // self.stride + 1) if len(lv.starts)
                       else slice(0, 0) for off, lv in zip(self.offsets, levels)]  # fmt: skip
        km1, k = first.k - 1.0, first.k
        self.g1 = self._cat([km1 / lv.v for lv in levels])
        self.g2 = self._cat([km1 / lv.v_mid for lv in levels])
        self.w1 = self._cat([-k * lv.dv / lv.v for lv in levels])
        self.w2 = self._cat([-k * lv.dv_mid / lv.v_mid for lv in levels])
        self.p_meas = self._cat([lv.p for lv in levels])  #: the measured pressures [Pa]
        self._scratch: np.ndarray | None = None  # the reusable window errors (errors(scratch=True))

    def _cat(self, arrays: list[np.ndarray]) -> np.ndarray:
        """Concatenate per-run (n, ...) arrays, each padded with its last row."""
        out = []
        for a, length in zip(arrays, self.lengths):
            pad = length - len(a)
            out.append(np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) if pad else a)
        return np.concatenate(out)

    def errors(
        self, inputs: list[dict], p0: list[np.ndarray], keep: bool = True, scratch: bool = False
    ) -> tuple[list | None, list[np.ndarray]]:
        """Each run's window errors, measured minus simulated pressures (n_w, 6, n_h) [Pa]
        (None unless ``keep``; with ``scratch``, in the batch's one reusable buffer, which the
        next scratch call overwrites: a fresh 26 MB a model costs more than the simulation
        when the kernel has to find huge pages for it), and their sums of squares over each
        window (n_w, 6) [Pa^2]:
        the windows simulated from the start values ``p0[r]`` (n_w, 6) with ``inputs[r]``,
        run r's currents ``i_v`` (n, 3) held over each row, supply ``ps`` (n,) and extra
        flows ``u_extra`` (n, 6) [W] (each None or absent for the logged currents, the
        sidecar's constant supply and none)."""
        k0, k1, k2 = (np.empty((self.total, 6)) for _ in range(3))
        lo, hi = np.empty((self.total, 1)), np.empty((self.total, 1))
        for lv, d, off, length in zip(self.levels, inputs, self.offsets, self.lengths):
            rows = slice(off, off + lv.n)
            i_v, ps, u_extra = d.get("i_v"), d.get("ps"), d.get("u_extra")
            ps = np.full(lv.n, lv.ps_nom) if ps is None else np.ascontiguousarray(ps, dtype=float)  # one compiled signature
            vs = lv.valves
            i_v = np.ascontiguousarray(lv.i if i_v is None else i_v, dtype=float)
            surfaces = (vs.ps0, vs.i_max, vs.gamma, vs.fill_a, vs.exh_a, vs.fill_b, vs.exh_b)
            _row_coefficients(i_v, ps, lv.p_atm, PLANT_EXTENSION, *surfaces, k0[rows], k1[rows], k2[rows], lo[rows], hi[rows])
            if u_extra is not None:
                k0[rows] += u_extra
            for x in (k0, k1, k2, lo, hi):  # padded with the run's last row, as _cat pads
                x[off + lv.n : off + length] = x[off + lv.n - 1]
        six = (self.total, 6)
        rows = [np.broadcast_to(x, six) for x in (k0, k1, k2, lo, hi, self.g1, self.g2, self.w1, self.w2)]
        p = np.zeros((len(self.starts), 6))  # windows straddling two runs: from zero, dropped
        for sel, start in zip(self.select, p0):
            p[sel] = start
        if keep and scratch:
            if self._scratch is None:
                self._scratch = np.empty((len(self.starts), 6, self.n_h))
            out = self._scratch
        else:
            out = np.empty((len(self.starts) if keep else 0, 6, self.n_h))
        sse = np.empty((len(self.starts), 6))
        _midpoint_windows(*rows, p, self.stride, self.dt, self.p_meas, out, sse)
        return ([out[sel] for sel in self.select] if keep else None), [sse[sel] for sel in self.select]  # views
