"""An unknown mass carried at the tip (MODEL.md §7.9, "mass-property error"): the plant's
rigid body carries ``mass_kg`` more at the tip frame; the controllers keep the nominal model."""

from __future__ import annotations

import math
from dataclasses import dataclass

from lab.sim.effects.base import Effect, register


@register
@dataclass(frozen=True)
class Payload(Effect):
    mass_kg: float = 1.0

    name = "payload"
    description = "an unknown mass carried at the tip"
    smallest = "payload:mass_kg=0.5"

    @staticmethod
    def draw(rng, joint: int) -> str:
        return f"payload:mass_kg={rng.uniform(0.5, 3.0):.2f}"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mass_kg) and 0.0 <= self.mass_kg <= 20.0):
            raise ValueError(f"payload: mass_kg must be in 0..20 kg, got {self.mass_kg!r}")

    @property
    def tip_mass_kg(self) -> float:  # type: ignore[override]
        return self.mass_kg
