"""The compiled derivative calls an effect's hook at exactly the stages the effect implements
(lab.sim.kernel.HOOK_BITS): it equals the plant's stages run from Python, which call the hooks
``effect.hooks`` names, for every compiled effect of the lab, alone and all together, with the
arm free (the rigid body's motion runs too) and locked."""

from __future__ import annotations

import numpy as np
import pytest

from lab.model.arm import ArmModel
from lab.params import load_params
from lab.sim import kernel
from lab.sim.effects import EFFECTS, CompiledEffect, make_effect
from lab.sim.experiments import mid_stroke_q
from lab.sim.plant import Plant, PlantOptions

PARAMS = load_params()
ARM = ArmModel()
COMPILED = [name for name, cls in EFFECTS.items() if issubclass(cls, CompiledEffect)]


@pytest.mark.parametrize("locked", [(), (1, 2, 3)], ids=["free", "locked"])
@pytest.mark.parametrize("names", [[n] for n in COMPILED] + [COMPILED], ids=[*COMPILED, "all"])
def test_the_compiled_derivative_equals_the_stages_run_from_python(names, locked):
    effects = tuple(make_effect(n, PARAMS) for n in names)
    plant = Plant(PARAMS, ARM, PlantOptions(locked_joints=locked, effects=effects))
    assert plant.compiled
    rng = np.random.default_rng(7)
    moved = False
    for k in range(5):  # times rising: the delay's history fills
        t = 0.01 * (k + 1)
        q = np.asarray(mid_stroke_q(PARAMS)) + rng.uniform(-0.2, 0.2, 3)
        x = np.array(plant.initial_state(q, rng.uniform(2e5, 7e5, 3), rng.uniform(2e5, 7e5, 3), rng.uniform(-1.0, 1.0, 3)))
        i_cmd = rng.uniform(-8.0, 8.0, 3)
        compiled, staged = np.zeros(plant.n_states), np.zeros(plant.n_states)
        kernel.derivative(t, x, i_cmd, *plant._arrays(), plant._S, compiled)
        plant._staged_derivative(t, x, i_cmd, staged)
        np.testing.assert_array_equal(compiled, staged)
        moved = moved or bool(np.any(compiled != 0.0))
    assert moved
