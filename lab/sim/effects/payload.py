"""An unknown mass carried at the tip (MODEL.md §7.9, "mass-property error"): the plant's
rigid body carries ``mass_kg`` more at the tip frame; the controllers keep the nominal model.
The diagnosis fits it at the rigid-body level."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lab.sim.effects.base import Diagnosis, Effect, register


def _fit(tools, bundle):
    """A point mass m at the tip (its gravity and inertia, least squares on the torque errors)."""
    xs, ys = [], []
    for g, e in zip(bundle.rigids, bundle.base_rigid):
        if not g.usable:
            continue
        rows = g.fit
        xs.append(g.payload[rows][:, g.free].ravel())
        ys.append(e[rows][:, g.free].ravel())
    mass = 0.0
    if xs:
        x, y = np.concatenate(xs), np.concatenate(ys)
        mass = max(float(np.dot(x, y) / np.dot(x, x)), 0.0) if np.dot(x, x) > 0 else 0.0
    term = tools.Term("payload", {tools.WHOLE_ARM: {"mass_kg": mass}} if mass > 0 else {})
    return tools.rigid_candidate(bundle, term, per_joint=False)


def _unseen(ex: dict, joints) -> str:
    return ex["motion_text"] if ex["moving_joints"] else "no joint moves in any run (the locks take the weight)"


DIAGNOSIS = Diagnosis(
    level="rigid",
    stage="torques",
    fit=_fit,
    apply=lambda g, params: float(params[-1]["mass_kg"]) * g.payload if -1 in params else 0.0,
    known=lambda eff, spec: {-1: {"mass_kg": eff.mass_kg}},
    unseen=_unseen,
    combine={"mass_kg": "add"},
    regressor=lambda g, js: g.payload[:, js],
    regressor_label="torque of 1 kg at the tip [N m]",
)


@register
@dataclass(frozen=True)
class Payload(Effect):
    mass_kg: float = 1.0

    name = "payload"
    description = "an unknown mass carried at the tip"
    smallest = "payload:mass_kg=0.5"
    diagnosis = DIAGNOSIS

    @staticmethod
    def draw(rng, joint: int) -> str:
        return f"payload:mass_kg={rng.uniform(0.5, 3.0):.2f}"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mass_kg) and 0.0 <= self.mass_kg <= 20.0):
            raise ValueError(f"payload: mass_kg must be in 0..20 kg, got {self.mass_kg!r}")

    @property
    def tip_mass_kg(self) -> float:  # type: ignore[override]
        return self.mass_kg
