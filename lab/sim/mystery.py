"""A mystery plant: a hidden unmodelled effect drawn at random within MODEL.md §7's ranges.

``draw_mystery(seed)`` returns a :class:`Mystery` whose ``spec`` is an ``--effect`` string
(``parse_effect`` builds it); the student records runs on it and diagnoses them. The draw
is reproducible from the seed and names no effect until :meth:`Mystery.reveal`. The effects
and their draws are the registry's (:data:`lab.sim.effects.EFFECTS`, each effect's ``draw``):
every registered effect with a draw can be the mystery.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

from lab.sim.effects import EFFECTS


def mystery_effects() -> tuple[str, ...]:
    """The registered effects a mystery plant may hide, in the registry's order."""
    return tuple(name for name, cls in EFFECTS.items() if cls.draw(random.Random(0), 1) is not None)


def smallest() -> dict[str, str]:
    """Each registered effect's smallest plausible size (``--effect`` text): the weakest its
    draw gives, on every joint (the diagnosis's coverage asks whether the runs could have shown it)."""
    return {name: cls.smallest for name, cls in EFFECTS.items() if cls.smallest}


@dataclass(frozen=True)
class Mystery:
    seed: int
    effect: str
    joint: int
    spec: str

    def reveal(self) -> str:
        return f"the hidden effect was {self.effect} ({self.spec})"


def draw_mystery(seed: int, effects: tuple[str, ...] | None = None) -> Mystery:
    """One hidden effect (of ``effects``, default every one :func:`mystery_effects` lists), on
    one random joint where it acts per joint."""
    rng = random.Random(seed)
    effect = rng.choice(effects or mystery_effects())
    joint = rng.choice((1, 2, 3))
    return Mystery(seed, effect, joint, EFFECTS[effect].draw(rng, joint))


#: seeds are 0..SEEDS - 1 (the dashboard's ``mystery_seed`` range)
SEEDS = 2**31 - 1


def seed_among(seed: int, effects: tuple[str, ...]) -> int:
    """The first seed from ``seed`` on (past the last seed, from 0) whose mystery hides one of
    ``effects`` (a lesson that hides only the effects its recordings can show takes the teacher's
    seed, or a random one, this way)."""
    if not set(effects) & set(mystery_effects()):
        raise ValueError(f"no mystery plant hides any of {effects}")
    seed %= SEEDS
    while draw_mystery(seed).effect not in effects:
        seed = (seed + 1) % SEEDS
    return seed
