"""A whole control law as the compiled core runs it: reference, outer law, hierarchy and torque loop.

:class:`ControlLaw` packs the controller objects of this package (each with ``pack()``) into
an integer table ``K`` (kinds and offsets) and a float array ``G`` (their numbers), plus a
state array ``C`` (the encoder velocity and the hierarchy's last tau_d). :func:`law_currents`
runs one tick of it on measured signals; the simulation's compiled tick calls it, and
:meth:`ControlLaw.policy` calls the same function from Python. Gains change live by
:meth:`ControlLaw.update` with controllers made by their ``with_gains`` (same kinds: ``G`` is
rewritten in place, the state kept).

Logged references: torque sine tau_d (3); trajectory and hold q_d (3) and the clipped tau_d (3);
hybrid force x_d (3), -F_n (the force on the table along z) and tau_d (3); open loop nothing.
"""

from __future__ import annotations

import numpy as np

from lab.control.hierarchy import HIERARCHY_STATE, clipped_torque
from lab.control.hybrid import HybridForce, hybrid_force_torques
from lab.control.measurement import Measurement
from lab.control.open_loop import ConstantCurrent
from lab.control.references import (
    FivePoseTrajectory,
    TableCircle,
    TorqueSine,
    clip_reference,
    five_pose,
    table_circle,
    torque_sine,
)
from lab.control.torque import (
    NONLINEAR,
    PROPORTIONAL,
    VELOCITY_STATE,
    NonlinearTorque,
    ProportionalTorque,
    encoder_velocity,
    torque_loop_currents,
)
from lab.control.tracking import ComputedTorque, SlotineLi, computed_torque, slotine_li
from lab.errors import SimulationDiverged
from lab.jit import kernel
from lab.model.actuator import JOINT
from lab.model.rigid_body import SIZE as RB_SIZE

REF_NONE, REF_SINE, REF_TOUR, REF_CIRCLE = range(4)
OUTER_NONE, OUTER_COMPUTED_TORQUE, OUTER_SLOTINE_LI, OUTER_HYBRID = range(4)
INNER_OPEN = 0  #: then lab.control.torque's NONLINEAR, PROPORTIONAL
#: K: the three kinds, then the offsets in G of the reference, outer, torque loop, air, effort, limits
KIND_REF, KIND_OUTER, KIND_INNER, AT_REF, AT_OUTER, AT_INNER, AT_AIR, AT_EFFORT, AT_LO, AT_HI = range(10)
K_SIZE = 10
REF_NAMES = {
    OUTER_NONE: ("tau_ref1", "tau_ref2", "tau_ref3"),
    OUTER_COMPUTED_TORQUE: ("q_ref1", "q_ref2", "q_ref3", "tau_ref1", "tau_ref2", "tau_ref3"),
    OUTER_SLOTINE_LI: ("q_ref1", "q_ref2", "q_ref3", "tau_ref1", "tau_ref2", "tau_ref3"),
    OUTER_HYBRID: ("x_ref", "y_ref", "z_ref", "fz_ref", "tau_ref1", "tau_ref2", "tau_ref3"),
}
#: status of :func:`law_currents`
OK, OUTER_NOT_FINITE = 0, 1


@kernel
def law_currents(K, G, C, rb, act, t, q, pa, pb, ps, i_out, ref_out):
    """One tick of the law (K, G, state C) on the measured q, pa, pb, ps: currents [mA] into
    ``i_out``, the logged references into ``ref_out``; OK, or OUTER_NOT_FINITE (nothing sent)."""
    inner, outer = K[KIND_INNER], K[KIND_OUTER]
    if inner == INNER_OPEN:
        for j in range(3):
            i_out[j] = G[K[AT_INNER] + j]
        return OK
    gains, air = G[K[AT_INNER] : K[AT_INNER] + 3], G[K[AT_AIR] : K[AT_AIR] + 4]
    ref = G[K[AT_REF] : K[AT_OUTER]]
    vecs = np.zeros((7, 3))  # one allocation a tick: the vectors below are its rows
    qd, tau, dtau, x_d, xd_d, xdd_d, raw = vecs[0], vecs[1], vecs[2], vecs[3], vecs[4], vecs[5], vecs[6]
    encoder_velocity(C[0:VELOCITY_STATE], t, q, qd)
    if outer == OUTER_NONE:
        torque_sine(ref, t, tau, dtau)
        for j in range(3):
            ref_out[j] = tau[j]
        torque_loop_currents(inner, gains, act, air, q, qd, pa, pb, ps, tau, dtau, i_out)
        return OK
    po = G[K[AT_OUTER] : K[AT_OUTER] + 6]
    if outer == OUTER_HYBRID:
        fn = table_circle(ref, t, x_d, xd_d, xdd_d)
        hybrid_force_torques(rb, q, qd, x_d, xd_d, xdd_d, fn, po[0], po[1], raw)
        for j in range(3):
            ref_out[j] = x_d[j]
        ref_out[3] = -fn
        n = 4
    else:
        five_pose(ref, t, x_d, xd_d, xdd_d)
        clip_reference(G[K[AT_LO] : K[AT_LO] + 3], G[K[AT_HI] : K[AT_HI] + 3], x_d, xd_d, xdd_d)
        if outer == OUTER_COMPUTED_TORQUE:
            computed_torque(rb, q, qd, x_d, xd_d, xdd_d, po[0:3], po[3:6], raw)
        else:
            slotine_li(rb, q, qd, x_d, xd_d, xdd_d, po[0:3], po[3:6], raw)
        for j in range(3):
            ref_out[j] = x_d[j]
        n = 3
    if not clipped_torque(G[K[AT_EFFORT] : K[AT_EFFORT] + 3], C[VELOCITY_STATE:], t, raw, tau, dtau):
        for j in range(3):
            ref_out[n + j] = raw[j]
        return OUTER_NOT_FINITE
    for j in range(3):
        ref_out[n + j] = tau[j]
    torque_loop_currents(inner, gains, act, air, q, qd, pa, pb, ps, tau, dtau, i_out)
    return OK


def _kind(obj, kinds: dict) -> int:
    for cls, kind in kinds.items():
        if (obj is None and cls is None) or (cls is not None and isinstance(obj, cls)):
            return kind
    raise TypeError(f"{type(obj).__name__} has no compiled form (one of {[k.__name__ for k in kinds if k]})")


class ControlLaw:
    """``torque_loop`` (NonlinearTorque, ProportionalTorque or ConstantCurrent) under an optional
    ``outer`` law (ComputedTorque, SlotineLi, HybridForce) following ``reference`` (TorqueSine
    without an outer law, FivePoseTrajectory under a tracking law, TableCircle under the hybrid
    law). The outer laws' arm gives the effort limits, the joint limits and the rigid body."""

    def __init__(self, torque_loop, reference=None, outer=None) -> None:
        self.torque_loop, self.reference, self.outer = torque_loop, reference, outer
        self.K = np.zeros(K_SIZE, np.int64)
        inner_kinds = {ConstantCurrent: INNER_OPEN, NonlinearTorque: NONLINEAR, ProportionalTorque: PROPORTIONAL}
        outer_kinds = {
            None: OUTER_NONE, ComputedTorque: OUTER_COMPUTED_TORQUE, SlotineLi: OUTER_SLOTINE_LI, HybridForce: OUTER_HYBRID
        }  # fmt: skip
        self.K[KIND_INNER] = _kind(torque_loop, inner_kinds)
        self.K[KIND_OUTER] = _kind(outer, outer_kinds)
        want = {OUTER_NONE: TorqueSine, OUTER_HYBRID: TableCircle}.get(int(self.K[KIND_OUTER]), FivePoseTrajectory)
        if self.K[KIND_INNER] == INNER_OPEN:
            if reference is not None or outer is not None:
                raise TypeError("an open-loop current takes no reference and no outer law")
            self.K[KIND_REF] = REF_NONE
        elif not isinstance(reference, want):
            raise TypeError(f"this law follows a {want.__name__}, not {type(reference).__name__}")
        else:
            self.K[KIND_REF] = {TorqueSine: REF_SINE, FivePoseTrajectory: REF_TOUR, TableCircle: REF_CIRCLE}[want]
        self.G = self._pack()
        self.C = np.zeros(VELOCITY_STATE + HIERARCHY_STATE)
        self.rb = outer.arm.coefficients if outer is not None else np.zeros(RB_SIZE)
        self.act = getattr(torque_loop, "act", np.zeros(3 * JOINT))

    @property
    def ref_names(self) -> tuple[str, ...]:
        return () if self.K[KIND_INNER] == INNER_OPEN else REF_NAMES[int(self.K[KIND_OUTER])]

    def _pack(self) -> np.ndarray:
        parts = [
            self.reference.pack() if self.reference is not None else np.zeros(0),
            self.outer.pack() if self.outer is not None else np.zeros(0),
            self.torque_loop.pack(),
            getattr(self.torque_loop, "air", np.zeros(4)),
        ]
        arm = getattr(self.outer, "arm", None)
        limits = (arm.effort_nm, arm.q_lower_rad, arm.q_upper_rad) if arm is not None else (np.zeros(3),) * 3
        parts += [np.asarray(v, dtype=float) for v in limits]
        at = np.cumsum([0] + [len(p) for p in parts])
        for key, k in zip((AT_REF, AT_OUTER, AT_INNER, AT_AIR, AT_EFFORT, AT_LO, AT_HI), range(7)):
            self.K[key] = at[k]
        return np.concatenate(parts)

    def update(self, **parts) -> None:
        """Replace ``reference``, ``outer`` or ``torque_loop`` by objects of the same kinds (new
        gains, a new amplitude...): the packed numbers change in place, the state stays."""
        for name, obj in parts.items():
            if type(obj) is not type(getattr(self, name)):
                raise TypeError(f"{name}: a {type(getattr(self, name)).__name__} cannot become a {type(obj).__name__}")
            setattr(self, name, obj)
        g = self._pack()
        if g.shape != self.G.shape:
            raise ValueError("update changed the size of the packed law (a trajectory with other poses?)")
        self.G[:] = g

    def currents(self, m: Measurement) -> tuple[list[float], list[float]]:
        """One tick from Python: (currents [mA], the logged references); raises SimulationDiverged
        if the outer law's torque is not finite."""
        i, ref = np.zeros(3), np.zeros(len(self.ref_names))
        f = np.asarray
        status = law_currents(
            self.K, self.G, self.C, self.rb, self.act, float(m.t), f(m.q, dtype=float), f(m.pa, dtype=float),
            f(m.pb, dtype=float), float(m.ps), i, ref,
        )  # fmt: skip
        if status == OUTER_NOT_FINITE:
            raise SimulationDiverged(f"outer loop returned a non-finite torque {ref[-3:].tolist()} at t = {m.t:.4f} s")
        return i.tolist(), ref.tolist()

    def policy(self):
        """This law as a Python policy (for the tick loop of a plant with Python-only effects)."""
        return self.currents

    def describe(self) -> dict:
        """The sidecar's controller entry: name and gains."""
        loop = self.torque_loop
        if self.outer is None:
            return {"name": loop.name, "gains": loop.gain_dict()}
        return {"name": f"{self.outer.name}+{loop.name}", "gains": {**self.outer.gain_dict(), **loop.gain_dict()}}
