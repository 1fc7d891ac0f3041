"""Tests of the effects' plant behaviour (lab/sim/effects/): the compiled delay against a
reference history, the composition of the current-stage effects (each acts on what the
previous one left), and the compiled core's listing of the effects' hooks."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from scipy.signal import lsim

from lab.model.arm import ArmModel
from lab.params import load_params
from lab.sim import kernel
from lab.sim.effects import EFFECTS, CompiledEffect, Delay, Effect, Signals, ValveDynamics
from lab.sim.experiments import mid_stroke_q
from lab.sim.plant import Plant, PlantOptions, rk4_step

PARAMS = load_params()
ARM = ArmModel()
TICK_S = 2e-3


def _plant(*effects) -> Plant:
    return Plant(PARAMS, ARM, PlantOptions(locked_joints=(1, 2, 3), effects=effects))


@dataclass
class ReferenceDelay(Effect):
    """The delay as a Python list of the command's changes (the law the compiled one keeps)."""

    joints: tuple[int, ...] = (1, 2, 3)
    delay_s: float = 0.003
    _times: list[float] = field(default_factory=list)
    _values: list[list[float]] = field(default_factory=list)

    name = "reference_delay"
    order = 10

    def max_rate_per_s(self, params, min_inertia_kgm2: float) -> float:
        return 0.6 / 5e-4

    def current(self, sig: Signals, e, de) -> None:
        t, cmd = sig.t, list(sig.i_valve)
        if not self._values or (cmd != self._values[-1] and t > self._times[-1]):
            self._times.append(t)
            self._values.append(cmd)
        k = bisect.bisect_right(self._times, t - self.delay_s + 1e-12) - 1
        past = self._values[k] if k >= 0 else [0.0] * 3
        for jn in self.joints:
            sig.i_valve[jn - 1] = past[jn - 1]


def _run(plant: Plant, commands: np.ndarray, n_sub: int = 4) -> np.ndarray:
    """The states at each tick's end, the command of row k held over tick k."""
    x = plant.initial_state(mid_stroke_q(PARAMS), [3.5e5] * 3, [4.5e5] * 3)
    out = []
    for k, cmd in enumerate(commands):
        x = rk4_step(plant, k * TICK_S, x, cmd, TICK_S / n_sub, n_sub)
        out.append(x)
    return np.array(out)


def _steps(n: int, seed: int = 1) -> np.ndarray:
    """Held commands that change every few ticks [mA]."""
    rng = np.random.default_rng(seed)
    levels = rng.uniform(-6.0, 6.0, size=(n // 5 + 1, 3))
    return np.repeat(levels, 5, axis=0)[:n]


def test_every_lab_effect_is_registered_and_its_hooks_listed_in_the_core():
    assert list(EFFECTS) == [
        "friction", "valve_dynamics", "flow_saturation", "supply_pressure_drop", "heat_transfer", "leakage", "delay",
        "payload",
    ]  # fmt: skip
    for name, cls in EFFECTS.items():
        if issubclass(cls, CompiledEffect):
            assert kernel.kind_of(cls()) != kernel.PYTHON, name
    assert _plant(Delay(delay_s=0.004)).compiled  # a delay no longer falls back to the Python stages


def test_compiled_delay_follows_the_reference_history():
    """The compiled delay (a ring of the command's changes in its packed memory) gives the
    reference law's pressures, on the joints it acts on only; a second run on the same plant
    starts from an empty history."""
    commands = _steps(150)
    plant = _plant(Delay(joints=(1, 3), delay_s=0.0053))
    assert plant.compiled
    got = _run(plant, commands)
    ref = _run(_plant(ReferenceDelay(joints=(1, 3), delay_s=0.0053)), commands)
    np.testing.assert_allclose(got[:, 6:12], ref[:, 6:12], rtol=0, atol=1e-6)
    plain = _run(_plant(), commands)
    np.testing.assert_array_equal(got[:, [7, 10]], plain[:, [7, 10]])  # joint 2 undelayed
    assert np.max(np.abs(got[:, 6] - plain[:, 6])) > 1e3  # joint 1 delayed: a different fill
    np.testing.assert_array_equal(_run(plant, commands), got)  # the history restarts with time


def test_delay_before_the_spool_delays_it():
    """A delay (order 10) then a spool lag (order 20): the spool follows the delayed command,
    i.e. its states are those without the delay, shifted by the delay (three ticks). Not
    exactly: the delayed command switches at the ticks' ends, where RK4's last stage already
    sees the new value (an O(h) error, 0.5 % of the swing at 16 steps a tick)."""
    commands = _steps(60)
    lag = ValveDynamics(40.0, 0.707, 10.0)
    d_ticks = 3
    with_delay = _run(_plant(Delay(delay_s=d_ticks * TICK_S), lag), commands, n_sub=16)
    without = _run(_plant(lag), commands, n_sub=16)
    spool = [12, 14, 16]  # i_v of each joint
    swing = np.ptp(commands)
    np.testing.assert_allclose(with_delay[d_ticks:, spool], without[:-d_ticks, spool], atol=0.005 * swing)
    assert np.max(np.abs(with_delay[:, spool] - without[:, spool])) > 0.2 * swing  # not the undelayed spool
    np.testing.assert_array_equal(with_delay[: d_ticks - 1, spool], 0.0)


def test_two_spool_lags_compose():
    """A mystery lag on top of the bench plant's spool: the second lag follows the first's
    output, so the valve sees the cascade of both (scipy's response of the product)."""
    first, second = ValveDynamics(40.0, 0.707, 10.0), ValveDynamics(15.0, 0.5, 10.0)
    plant = _plant(first, second)
    x = plant.initial_state(mid_stroke_q(PARAMS), [4e5] * 3, [4e5] * 3)
    h, n = 1e-5, 4000
    ts, iv = [], []
    for k in range(n // 10):
        x = rk4_step(plant, 10 * k * h, x, [4.0, -2.0, 0.0], h, 10)
        ts.append(10 * (k + 1) * h)
        iv.append(x[18])  # the second lag's spool, joint 1
    w1, w2 = 2 * math.pi * 40.0, 2 * math.pi * 15.0
    den = np.polymul([1.0, 2 * 0.707 * w1, w1 * w1], [1.0, 2 * 0.5 * w2, w2 * w2])
    _, expected, _ = lsim(([w1 * w1 * w2 * w2], den), np.full(len(ts) + 1, 4.0), np.r_[0.0, ts])
    np.testing.assert_allclose(iv, expected[1:], atol=2e-4 * 4.0)
    # the valve acts on the second spool's position (what the flows see)
    plant.derivative(ts[-1], x, [4.0, -2.0, 0.0])
    assert plant._S[kernel.S_IV] == pytest.approx(x[18])


# ------------------------------------------------------------------ an effect is one file


@pytest.fixture
def toy_effect():
    """tests/fixtures/valve_bias.py imported (it registers itself), then removed again."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).parent / "fixtures" / "valve_bias.py"
    spec = importlib.util.spec_from_file_location("valve_bias_fixture", path)
    module = importlib.util.module_from_spec(spec)
    before = dict(EFFECTS)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    yield module
    EFFECTS.clear()
    EFFECTS.update(before)
    del sys.modules[spec.name]


def test_a_toy_effect_in_one_file_is_simulated_drawn_and_diagnosed(toy_effect, tmp_path):
    from lab.diagnosis import diagnose
    from lab.diagnosis.candidates import candidates
    from lab.logs import write_run
    from lab.sim import experiments as ex
    from lab.sim.effects import parse_effect
    from lab.sim.mystery import draw_mystery, mystery_effects, smallest

    # simulated: through --effect's parser, in the plant (its compiled hook, from the staged path)
    bias = parse_effect("valve_bias:joints=1,bias_ma=0.3", PARAMS)
    plant, plain = _plant(bias), _plant()
    assert kernel.kind_of(bias) == kernel.PYTHON and not plant.compiled
    x = plant.initial_state(mid_stroke_q(PARAMS), [3e5] * 3, [5e5] * 3)
    got = plant.derivative(0.0, x, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(got[6:12], plain.derivative(0.0, x, [0.3, 1.0, 0.0])[6:12], rtol=1e-12)
    assert got[6] > 0.0 and plain.derivative(0.0, x, [0.0, 1.0, 0.0])[6] == 0.0

    # drawn by the mystery plant (registered with a draw) and examined by the coverage
    assert "valve_bias" in mystery_effects() and smallest()["valve_bias"] == "valve_bias:bias_ma=0.2"
    drawn = next(m for m in (draw_mystery(s) for s in range(200)) if m.effect == "valve_bias")
    assert parse_effect(drawn.spec, PARAMS).bias_ma[drawn.joint - 1] >= 0.2

    # offered as a candidate, fitted and named by the diagnosis of runs with it hidden
    assert "valve_bias" in candidates()
    sine = ex.TorqueSineSettings(frequency_hz=2.0, offset_nm=5.0, duration_s=3.0)
    ps = ex.PlantSettings(effects=("valve_bias:joints=2,bias_ma=0.4",))
    result, meta = ex.run_torque_sine(sine, ps, seed=7)
    write_run(tmp_path / "run.csv", result.columns, meta)
    doc = diagnose([tmp_path / "run.csv"])
    cand = next(c for c in doc["candidates"] if c["effect"] == "valve_bias")
    assert doc["verdict"]["effect"] == "valve_bias" and doc["verdict"]["joints"] == [2], doc["verdict"]
    assert cand["params"]["bias_ma"] == pytest.approx(0.4, abs=0.1)
