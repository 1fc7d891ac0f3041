"""The runs of one diagnosis, their levels, the gap metric and the noise algebra.

**Metric** ("normalised RMS prediction error beyond sensor noise", one for every level): on
held-out data, the mean square of a level's prediction errors minus the mean square the
transducers' noise alone puts there, square-rooted and divided by the level's scale:

    gap_L = sqrt(max(0, mean(e^2) - mean(noise^2))) / scale_L

- chamber (valve flow + chamber): e are the window errors of :mod:`lab.diagnosis.chamber`.
  The noise is measured on the very samples compared: the error of a start estimate at its
  own sample, (P - P^)(t), holds the same transducer noise as every window's error at t, so
  its square is subtracted sample by sample (plus the small, computed, difference in the
  start estimates' noise). Scale: the RMS deviation of the chamber pressures about each run's
  mean. ``valve_flow`` takes the windows whose valve passes flow (mean |i| >= 0.5 mA),
  ``chamber`` the others;
- rigid_body: e the torque error of :mod:`lab.diagnosis.rigid`; scale: RMS pressure torque;
- tip_force: e = J^-T (torque error) on samples in contact; scale: RMS measured tip force.

The total gap is the root sum of squares of the levels'; a joint's gap that of its chamber
and rigid-body gaps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.diagnosis.chamber import ChamberBatch, ChamberLevel, window_noise_weights
from lab.diagnosis.data import RunData
from lab.diagnosis.flows import ValveSet, plant_band
from lab.diagnosis.model import Model
from lab.diagnosis.rigid import RigidLevel
from lab.model.arm import ArmModel
from lab.params import RobotParams

CHAMBER_JOINT = np.array([0, 1, 2, 0, 1, 2])  #: joint index of each chamber column
SENSITIVITY_PA = 1000.0  #: start perturbation for the sensitivity of the windows [Pa]


def heat_extra(c, u: np.ndarray, film6: np.ndarray, temp: np.ndarray) -> np.ndarray:
    """(n, 6) what heat exchange adds to the adiabatic model's enthalpy flows [W]: an exhaust
    carries the air's enthalpy at its own temperature, and the walls (at T_s) exchange
    h A_w (T_w - T) with the air (MODEL.md §2.2(b)); chambers with h = 0 get nothing."""
    tw = c.run.t_supply_k
    out = np.where(u < 0.0, u * (temp / tw - 1.0), 0.0) + film6 * c.wetted_area() * (tw - temp)
    return np.where(film6[None, :] > 0.0, out, 0.0)


@dataclass
class ChamberResult:
    """What a model's window errors leave for the metric and the test, per run."""

    sse: list[np.ndarray]  #: (n_w, 6) sum of squared errors of each window
    end: list[np.ndarray]  #: (n_w, 6) error at each window's last sample (plots)
    weights: list[np.ndarray] | None = None  #: (n, 6) noise weights of <n, e_nominal - e> on held-out windows


class Bundle:
    """Every run's chamber and rigid-body levels, the nominal errors and the noise algebra."""

    def __init__(self, runs: list[RunData], params: RobotParams, progress=None, model: Model | None = None) -> None:
        self.runs = runs
        self.params = params
        say = progress or (lambda msg: None)
        arm = ArmModel()
        heavy = ArmModel(tip_mass_extra_kg=1.0)
        self.chambers: list[ChamberLevel] = []
        self.rigids: list[RigidLevel] = []
        for r in runs:
            say(f"levels of {r.name}")
            self.chambers.append(ChamberLevel(r, params))
            self.rigids.append(RigidLevel(r, params, arm, heavy))
        groups: dict[tuple, list[int]] = {}
        for n, c in enumerate(self.chambers):
            groups.setdefault((round(c.dt, 12), c.n_h, c.stride), []).append(n)  # windows on one stride
        self.batches = [(ChamberBatch([self.chambers[n] for n in idx]), idx) for idx in groups.values()]
        self._heat: dict = {}
        self._supply: dict = {}
        self.set_model(model or Model())
        # sensitivity of the windows to their start value, the noise correction of each window
        nominal, self.paper_sse = self.chamber_run([{} for _ in runs]) if self.model.terms else (self.base_errors, self.base.sse)
        #: paper_sse: the paper's model's sums of squares, without known effects
        starts = [c.p_anchor[c.starts] + SENSITIVITY_PA for c in self.chambers]
        shifted = self.chamber_run([{} for _ in runs], starts, scratch=True)[0]
        self.phi = [(e - e1) / SENSITIVITY_PA for e, e1 in zip(nominal, shifted)]
        self.correction = []  #: (n_w, 6) expected noise of the window errors beyond the reference's
        self.floor = []  #: (n_w, 6) expected noise sum of squares of each window
        for c, phi in zip(self.chambers, self.phi):
            var_a = c.sigma**2 * c.anchor_gain
            self.correction.append(np.sum(phi * phi - 1.0, axis=2) * var_a)
            self.floor.append(c.n_h * c.sigma**2 + np.sum(phi * phi, axis=2) * var_a)
        dev = np.concatenate([(c.p_est - c.p_est.mean(axis=0)).ravel() for c in self.chambers])
        self.chamber_scale = float(np.sqrt(np.mean(dev**2))) or 1.0
        taus = [g.tau[g.valid][:, g.free].ravel() for g in self.rigids if g.usable]
        self.rigid_scale = float(np.sqrt(np.mean(np.concatenate(taus) ** 2))) if taus else 1.0
        forces = [g.f[g.in_contact & g.valid].ravel() for g in self.rigids if g.f is not None and g.in_contact.any()]
        self.tip_scale = float(np.sqrt(np.mean(np.concatenate(forces) ** 2))) if forces else 1.0
        #: lowering of the chamber level's noise floor, squared-gap units per sample: set when a
        #: significant model's held-out error falls below the estimated floor (see core)
        self.shift = 0.0

    # ------------------------------------------------------------------ the base model
    def set_model(self, model: Model) -> None:
        """Make ``model`` the base every candidate is fitted on top of and tested against:
        its window errors (``base_errors``, ``base``) and torque errors (``base_rigid``)."""
        self.model = model
        self.base_inputs = [model.chamber_inputs(self, n) for n in range(len(self.runs))]
        self.base_errors, sse = self.chamber_run(self.base_inputs)
        self.base = ChamberResult(sse, [e[:, :, -1] for e in self.base_errors])
        self.base_rigid = model.rigid_errors(self)

    def heat_flows(self, n: int, film) -> np.ndarray:
        """(n, 6) extra enthalpy flows of heat exchange with the walls for per-joint film
        coefficients (3,) [W/(m^2 K)] (0: adiabatic), the air temperature integrated along run
        ``n`` from the valve flows at the logged current (MODEL.md §2.2(b)); cached."""
        film = tuple(float(h) for h in film)
        key = (n, film)
        if key not in self._heat:
            c = self.chambers[n]
            u = self.valve_flows(n)
            f6 = np.array(film + film)
            temp = c.temperatures(f6[:, None], u)[:, :, 0]
            self._heat[key] = heat_extra(c, u, f6, temp)
        return self._heat[key]

    def valve_flows(self, n: int) -> np.ndarray:
        key = (n, "u")
        if key not in self._heat:
            self._heat[key] = self.chambers[n].valve_flows()
        return self._heat[key]

    def supply_path(self, n: int, p: dict) -> np.ndarray:
        """(n,) supply pressure of run ``n`` under a supply term's parameters: the run's
        measured ``ps`` column when it has one, else a supply volume behind a regulator (MODEL.md §7.4) integrated along
        the run; cached."""
        c = self.chambers[n]
        if c.ps_meas is not None:  # a run with the column shows its supply as it was
            return c.ps_meas
        key = (n, float(p["conductance_kg_s_pa"]), float(p["volume_m3"]), float(p.get("max_flow_kg_s", 0.02)))
        if key not in self._supply:
            self._supply[key] = self.supply_paths(n, [key[1]], key[2], key[3])[:, 0]
        return self._supply[key]

    def supply_paths(self, n: int, conductances, volume_m3: float = 1.0e-3, max_flow_kg_s: float = 0.02) -> np.ndarray:
        """(n, m) supply pressure of run ``n`` for each regulator conductance [kg/(s Pa)]."""
        c = self.chambers[n]
        air = self.params.air
        rt = air.r_gas_j_per_kg_k * air.t_supply_k
        return supply_pressure(
            c.valves,
            c.i,
            c.p_est[:, :3],
            c.p_est[:, 3:],
            c.ps_nom,
            c.p_atm,
            np.asarray(conductances, dtype=float),
            c.dt,
            c.cp_ts,
            rt,
            volume_m3=volume_m3,
            max_flow_kg_s=max_flow_kg_s,
        )

    # ------------------------------------------------------------------ simulation
    def chamber_run(self, inputs: list[dict], p0: list[np.ndarray] | None = None, keep: bool = True, scratch: bool = False):
        """(every run's window errors (n_w, 6, n_h), None unless ``keep``; their sums of squares
        per window (n_w, 6)) for the per-run simulator inputs (``i_v``, ``ps``, ``u_extra``;
        see :meth:`ChamberBatch.errors`), all runs simulated together. ``scratch``: the errors
        in reused buffers, valid until the next scratch call (for errors used at once)."""
        errors: list = [None] * len(self.runs)
        sse: list = [None] * len(self.runs)
        if p0 is None:  # each model starts its windows from its own start values
            p0 = [c.start_values(**d, rows=c.starts) if d else c.p_anchor[c.starts] for c, d in zip(self.chambers, inputs)]
        for batch, idx in self.batches:
            e, s = batch.errors([inputs[n] for n in idx], [p0[n] for n in idx], keep, scratch)
            for k, n in enumerate(idx):
                errors[n], sse[n] = (e[k] if keep else None), s[k]
        return (errors if keep else None), sse

    def chamber_errors(self, inputs: list[dict], p0: list[np.ndarray] | None = None) -> list[np.ndarray]:
        """Every run's window errors (n_w, 6, n_h) (:meth:`chamber_run`)."""
        return self.chamber_run(inputs, p0)[0]

    def chamber_sse(self, inputs: list[dict]) -> list[np.ndarray]:
        """Every run's sums of squared window errors (n_w, 6), the errors themselves not kept."""
        return self.chamber_run(inputs, keep=False)[1]

    def chamber_result(self, inputs: list[dict], run: tuple | None = None) -> ChamberResult:
        """The sums of squares, end errors and test weights of one model's windows (``run``:
        its :meth:`chamber_run` when already simulated)."""
        errors, sse = run or self.chamber_run(inputs, scratch=True)
        weights = []
        for c, e0, e1, phi in zip(self.chambers, self.base_errors, errors, self.phi):
            w = np.zeros((c.n, 6))  # each sample's own noise, and the start estimates' through the windows
            offsets, kern = c.kernel
            window_noise_weights(e0, e1, phi, c.held, c.starts, offsets, kern, w)
            weights.append(w)
        return ChamberResult(sse, [e[:, :, -1].copy() for e in errors], weights)  # copies: the errors may be scratch

    # ------------------------------------------------------------------ metric
    @property
    def has_rigid(self) -> bool:
        return any(g.usable for g in self.rigids)

    @property
    def has_tip(self) -> bool:
        return any(g.f is not None and g.in_contact.any() and len(g.free) == 3 for g in self.rigids)

    @staticmethod
    def _gap(excess: float, count: float, scale: float, signed: bool) -> float:
        value = excess / count / scale**2
        return value if signed else float(np.sqrt(max(value, 0.0)))

    def chamber_gap(
        self, sse: list[np.ndarray], joints=(0, 1, 2), part: str = "held", subset: str = "all", signed: bool = False
    ) -> float | None:
        """Gap of the chamber level over ``joints`` (0-based); ``subset`` "open" / "closed"
        takes the windows whose valve passes flow / is at null. ``signed``: the excess mean
        square itself (squared-gap units, negative below the noise), for ranking."""
        excess = 0.0
        count = 0
        cols = np.isin(CHAMBER_JOINT, joints)
        for c, s, corr in zip(self.chambers, sse, self.correction):
            rows = c.held if part == "held" else c.fit
            mask = rows[:, None] & cols[None, :]
            if subset == "open":
                mask &= c.open
            elif subset == "closed":
                mask &= ~c.open
            excess += float(np.sum(s[mask] - c.ref_sse[mask] - corr[mask]))
            count += int(mask.sum()) * c.n_h
        if count == 0:
            return None
        return self._gap(excess - self.shift * count * self.chamber_scale**2, count, self.chamber_scale, signed)

    def rigid_gap(self, errors: list[np.ndarray], joints=(0, 1, 2), part: str = "held", signed: bool = False) -> float | None:
        excess = 0.0
        count = 0
        for g, e in zip(self.rigids, errors):
            if not g.usable:
                continue
            rows = g.held if part == "held" else g.fit
            for j in joints:
                if j not in g.free:
                    continue
                x = e[rows, j]
                excess += float(np.sum(x**2)) - float(np.sum(g.noise_ms()[rows, j]))
                count += len(x)
        if count == 0:
            return None
        return self._gap(excess, count, self.rigid_scale, signed)

    def tip_gap(self, errors: list[np.ndarray], part: str = "held") -> float | None:
        excess = 0.0
        count = 0
        for g, e in zip(self.rigids, errors):
            if not g.usable or g.f is None:
                continue
            tip = g.tip_errors(e)
            rows = (g.held if part == "held" else g.fit) & ~np.isnan(tip[:, 0])
            excess += float(np.sum(tip[rows] ** 2)) - float(np.sum(g.tip_noise()[rows]))
            count += int(rows.sum()) * 3
        if count == 0:
            return None
        return self._gap(excess, count, self.tip_scale, False)

    def gaps(self, chamber_sse: list[np.ndarray], rigid_errors: list[np.ndarray]) -> dict:
        """The gap dictionary of diagnosis.json (total, by subsystem, by joint) on held-out data,
        plus ``excess``: the signed sum of the levels' excess mean squares, for ranking."""
        sub = {
            "valve_flow": self.chamber_gap(chamber_sse, subset="open"),
            "chamber": self.chamber_gap(chamber_sse, subset="closed"),
            "rigid_body": self.rigid_gap(rigid_errors) if self.has_rigid else None,
            "tip_force": self.tip_gap(rigid_errors) if self.has_tip else None,
        }
        whole = self.chamber_gap(chamber_sse)
        parts = [whole, sub["rigid_body"], sub["tip_force"]]
        total = float(np.sqrt(sum(x * x for x in parts if x is not None)))
        raw = [self.chamber_gap(chamber_sse, signed=True)]
        if self.has_rigid:
            raw.append(self.rigid_gap(rigid_errors, signed=True))
        excess = float(sum(x for x in raw if x is not None))
        if sub["tip_force"] is not None:
            excess += sub["tip_force"] ** 2
        by_joint = {}
        for j in range(3):
            ch = self.chamber_gap(chamber_sse, joints=(j,))
            rb = self.rigid_gap(rigid_errors, joints=(j,)) if self.has_rigid else None
            vals = [x for x in (ch, rb) if x is not None]
            by_joint[str(j + 1)] = float(np.sqrt(sum(x * x for x in vals))) if vals else None
        return {"total": total, "by_subsystem": sub, "by_joint": by_joint, "chamber_all": whole, "excess": excess}

    # ------------------------------------------------------------------ the noise algebra
    def chamber_noise_var(self, weights: list[np.ndarray], cols: np.ndarray) -> float:
        """Variance of sum n * (e_nominal - e) over the held-out windows and chamber columns
        ``cols`` (bool (6,)), n the transducers' noise [Pa^4]."""
        total = 0.0
        for c, w in zip(self.chambers, weights):
            for col in np.nonzero(cols)[0]:
                total += float(c.sigma[col] ** 2 * np.dot(w[:, col], w[:, col]))
        return total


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
