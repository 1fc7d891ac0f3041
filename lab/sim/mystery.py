"""A mystery plant: a hidden unmodelled effect drawn at random within MODEL.md §7's ranges.

``draw_mystery(seed)`` returns a :class:`Mystery` whose ``spec`` is an ``--effect`` string
(``parse_effect`` builds it); the student records runs on it and diagnoses them. The draw
is reproducible from the seed and names no effect until :meth:`Mystery.reveal`.
"""

from __future__ import annotations

import random
from dataclasses import dataclass


def _friction(coulomb_nm: float, joint: int) -> str:
    """Seal friction with MODEL.md §7.1's breakaway about 1.7 x Coulomb."""
    return f"friction:joints={joint},coulomb_nm={coulomb_nm:.3f},static_nm={1.7 * coulomb_nm:.3f}"


#: (effect, how to draw its parameters) within MODEL.md §7's magnitudes.
_DRAWS = {
    "friction": lambda r, j: _friction(r.uniform(1.3, 1.9) if j < 3 else r.uniform(0.6, 0.85), j),
    "valve_dynamics": lambda r, j: f"valve_dynamics:joints={j},natural_hz={r.uniform(15.0, 40.0):.1f}",
    "flow_saturation": lambda r, j: f"flow_saturation:joints={j},i_sat_ma={r.uniform(4.0, 7.0):.2f}",
    "supply_pressure_drop": lambda r, j: f"supply_pressure_drop:volume_m3={r.uniform(0.5e-3, 1.5e-3):.2e}",
    "heat_transfer": lambda r, j: f"heat_transfer:joints={j},film_w_m2_k={r.uniform(10.0, 50.0):.1f}",
    "leakage": lambda r, j: f"leakage:joints={j},cross_coeff={r.uniform(2e-12, 1e-11):.2e}",
    "delay": lambda r, j: f"delay:joints={j},delay_s={r.uniform(0.002, 0.006):.4f}",
    "payload": lambda r, j: f"payload:mass_kg={r.uniform(0.5, 3.0):.2f}",
}
MYSTERY_EFFECTS = tuple(_DRAWS)
#: the weakest each draw can give, on every joint: the smallest plausible size of each effect
#: (the diagnosis's coverage asks whether the runs could have shown it)
SMALLEST = {
    "friction": "friction:coulomb_nm=1.3+1.3+0.6,static_nm=1.3+1.3+0.6,viscous_nm_s=0",
    "valve_dynamics": "valve_dynamics:natural_hz=40",
    "flow_saturation": "flow_saturation:i_sat_ma=7",
    "supply_pressure_drop": "supply_pressure_drop:volume_m3=1.5e-3",
    "heat_transfer": "heat_transfer:film_w_m2_k=10",
    "leakage": "leakage:cross_coeff=2e-12",
    "delay": "delay:delay_s=0.002",
    "payload": "payload:mass_kg=0.5",
}


@dataclass(frozen=True)
class Mystery:
    seed: int
    effect: str
    joint: int
    spec: str

    def reveal(self) -> str:
        return f"the hidden effect was {self.effect} ({self.spec})"


def draw_mystery(seed: int, effects: tuple[str, ...] = MYSTERY_EFFECTS) -> Mystery:
    """One hidden effect, on one random joint where it acts per joint."""
    rng = random.Random(seed)
    effect = rng.choice(effects)
    joint = rng.choice((1, 2, 3))
    return Mystery(seed, effect, joint, _DRAWS[effect](rng, joint))
