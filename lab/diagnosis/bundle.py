"""The runs of one diagnosis, their levels, and the gap metric.

**Metric** ("normalised RMS prediction error beyond noise", one for every level): on held-out
data, the mean square of a level's prediction errors minus the mean square that the
transducers' noise alone puts there, square-rooted and divided by the level's scale:

    gap_L = sqrt(max(0, mean(e^2) - mean(noise^2))) / scale_L

- chamber (valve flow + chamber): e is the H-step pressure prediction error of
  :mod:`lab.diagnosis.chamber`; scale: RMS deviation of the chamber pressures about each
  run's mean. ``valve_flow`` takes the windows whose valve passes flow (mean |i| >= 0.5 mA),
  ``chamber`` the others;
- rigid_body: e the torque error of :mod:`lab.diagnosis.rigid`; scale: RMS pressure torque;
- tip_force: e = J^-T (torque error) on samples in contact; scale: RMS measured tip force.

The total gap is the root sum of squares of the levels'; a joint's gap that of its chamber
and rigid-body gaps.
"""

from __future__ import annotations

import numpy as np

from lab.diagnosis.chamber import ChamberBatch, ChamberLevel
from lab.diagnosis.data import RunData
from lab.diagnosis.rigid import RigidLevel
from lab.model.arm import ArmModel
from lab.params import RobotParams

CHAMBER_JOINT = np.array([0, 1, 2, 0, 1, 2])  #: joint index of each chamber column
SENSITIVITY_PA = 1000.0  #: anchor perturbation for the sensitivity of the window ends [Pa]


class Bundle:
    """Every run's chamber and rigid-body levels, the nominal errors and the noise algebra."""

    def __init__(self, runs: list[RunData], params: RobotParams, progress=None) -> None:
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
            groups.setdefault((round(c.dt, 12), c.n_h), []).append(n)
        self.batches = [(ChamberBatch([self.chambers[n] for n in idx]), idx) for idx in groups.values()]
        self.nominal_chamber = self.chamber_errors([{} for _ in runs])
        self.nominal_rigid = [g.err for g in self.rigids]
        # sensitivity of each window's end to its start, and the noise floor of each window
        shifted = self.chamber_errors([{} for _ in runs], p0=[c.p_anchor[c.starts] + SENSITIVITY_PA for c in self.chambers])
        self.phi = []
        self.floor = []
        for c, e, e1 in zip(self.chambers, self.nominal_chamber, shifted):
            phi = (e1 - e) / -SENSITIVITY_PA
            b2 = float(np.dot(c.end_kernel[1], c.end_kernel[1]))
            a2 = float(np.dot(c.anchor_kernel[1], c.anchor_kernel[1]))
            self.phi.append(phi)
            self.floor.append(c.run.pressure_noise_pa**2 * (b2 + a2 * phi**2))
        dev = np.concatenate([(c.p_est - c.p_est.mean(axis=0)).ravel() for c in self.chambers])
        self.chamber_scale = float(np.sqrt(np.mean(dev**2))) or 1.0
        taus = [g.tau[g.valid][:, g.free].ravel() for g in self.rigids if g.usable]
        self.rigid_scale = float(np.sqrt(np.mean(np.concatenate(taus) ** 2))) if taus else 1.0
        forces = [g.f[g.in_contact & g.valid].ravel() for g in self.rigids if g.f is not None and g.in_contact.any()]
        self.tip_scale = float(np.sqrt(np.mean(np.concatenate(forces) ** 2))) if forces else 1.0

    def chamber_errors(self, inputs: list[dict], p0: list[np.ndarray] | None = None) -> list[np.ndarray]:
        """Every run's window errors (n_w, 6) for the per-run simulator inputs (``i_v``, ``ps``,
        ``u_extra``; see :meth:`ChamberLevel.simulate`), all runs simulated together."""
        out: list = [None] * len(self.runs)
        for batch, idx in self.batches:
            ends = batch.simulate([inputs[n] for n in idx], None if p0 is None else [p0[n] for n in idx])
            for n, p_end in zip(idx, ends):
                out[n] = self.chambers[n].errors(p_end)
        return out

    @property
    def has_rigid(self) -> bool:
        return any(g.usable for g in self.rigids)

    @property
    def has_tip(self) -> bool:
        return any(g.f is not None and g.in_contact.any() and len(g.free) == 3 for g in self.rigids)

    # ------------------------------------------------------------------ metric
    @staticmethod
    def _gap(num: float, den: float, count: int, scale: float, signed: bool) -> float:
        excess = (num - den) / count / scale**2
        return excess if signed else float(np.sqrt(max(excess, 0.0)))

    def chamber_gap(
        self, errors: list[np.ndarray], joints=(0, 1, 2), part: str = "held", subset: str = "all", signed: bool = False
    ) -> float | None:
        """Gap of the chamber level over ``joints`` (0-based); ``subset`` "open" / "closed"
        takes the windows whose valve passes flow / is at null. ``signed``: the excess mean
        square itself (squared-gap units, negative below the noise), for ranking."""
        num = den = 0.0
        count = 0
        cols = np.isin(CHAMBER_JOINT, joints)
        for c, e, fl in zip(self.chambers, errors, self.floor):
            rows = c.held if part == "held" else c.fit
            mask = rows[:, None] & cols[None, :]
            if subset == "open":
                mask &= c.open
            elif subset == "closed":
                mask &= ~c.open
            num += float(np.sum(e[mask] ** 2))
            den += float(np.sum(fl[mask]))
            count += int(mask.sum())
        if count == 0:
            return None
        return self._gap(num, den, count, self.chamber_scale, signed)

    def rigid_gap(self, errors: list[np.ndarray], joints=(0, 1, 2), part: str = "held", signed: bool = False) -> float | None:
        num = den = 0.0
        count = 0
        for g, e in zip(self.rigids, errors):
            if not g.usable:
                continue
            rows = g.held if part == "held" else g.fit
            for j in joints:
                if j not in g.free:
                    continue
                x = e[rows, j]
                num += float(np.sum(x**2))
                den += float(g.noise_ms()[j]) * len(x)
                count += len(x)
        if count == 0:
            return None
        return self._gap(num, den, count, self.rigid_scale, signed)

    def tip_gap(self, errors: list[np.ndarray], part: str = "held") -> float | None:
        num = 0.0
        count = 0
        for g, e in zip(self.rigids, errors):
            if not g.usable or g.f is None:
                continue
            tip = g.tip_errors(e)
            rows = (g.held if part == "held" else g.fit) & ~np.isnan(tip[:, 0])
            num += float(np.sum(tip[rows] ** 2))
            count += int(rows.sum()) * 3
        if count == 0:
            return None
        return float(np.sqrt(num / count)) / self.tip_scale

    def gaps(self, chamber_errors: list[np.ndarray], rigid_errors: list[np.ndarray]) -> dict:
        """The gap dictionary of diagnosis.json (total, by subsystem, by joint) on held-out data."""
        sub = {
            "valve_flow": self.chamber_gap(chamber_errors, subset="open"),
            "chamber": self.chamber_gap(chamber_errors, subset="closed"),
            "rigid_body": self.rigid_gap(rigid_errors) if self.has_rigid else None,
            "tip_force": self.tip_gap(rigid_errors) if self.has_tip else None,
        }
        whole = self.chamber_gap(chamber_errors)
        parts = [whole, sub["rigid_body"], sub["tip_force"]]
        total = float(np.sqrt(sum(x * x for x in parts if x is not None)))
        raw = [self.chamber_gap(chamber_errors, signed=True)]
        if self.has_rigid:
            raw.append(self.rigid_gap(rigid_errors, signed=True))
        excess = float(sum(x for x in raw if x is not None))
        if sub["tip_force"] is not None:
            excess += sub["tip_force"] ** 2
        by_joint = {}
        for j in range(3):
            ch = self.chamber_gap(chamber_errors, joints=(j,))
            rb = self.rigid_gap(rigid_errors, joints=(j,)) if self.has_rigid else None
            vals = [x for x in (ch, rb) if x is not None]
            by_joint[str(j + 1)] = float(np.sqrt(sum(x * x for x in vals))) if vals else None
        return {"total": total, "by_subsystem": sub, "by_joint": by_joint, "chamber_all": whole, "excess": excess}

    # ------------------------------------------------------------------ the noise algebra
    def chamber_noise_var(self, deltas: list[np.ndarray], cols: np.ndarray, part: str = "held") -> float:
        """Variance of sum n * delta over the ``part`` windows and chamber columns ``cols``
        (bool (6,)), n the window errors' transducer noise [Pa^4]."""
        total = 0.0
        for c, d, phi in zip(self.chambers, deltas, self.phi):
            rows = c.held if part == "held" else c.fit
            sigma = c.run.pressure_noise_pa
            (ao, aw), (eo, ew) = c.anchor_kernel, c.end_kernel
            for col in np.nonzero(cols)[0]:
                w = np.where(rows, d[:, col], 0.0)
                if not np.any(w):
                    continue
                weight = np.zeros(c.n)  # the weight of each sample's noise in sum n * delta
                ends = c.starts + c.n_h
                np.add.at(weight, (ends[:, None] + eo[None, :]).ravel(), (w[:, None] * ew[None, :]).ravel())
                np.add.at(weight, (c.starts[:, None] + ao[None, :]).ravel(), (-phi[:, col] * w)[:, None].dot(aw[None, :]).ravel())
                total += sigma[col] ** 2 * float(np.dot(weight, weight))
        return total
