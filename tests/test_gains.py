"""The controllers' one small interface (lab/control/gains.py): gains as frozen dataclasses,
``with_gains``, and the live retune the dashboard uses, which must equal a law made afresh."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lab.control.hybrid import HybridForce, HybridGains
from lab.control.torque import NonlinearGains, NonlinearTorque, ProportionalGains, ProportionalTorque
from lab.control.tracking import ComputedTorque, ComputedTorqueGains, SlotineLi, SlotineLiGains
from lab.model.arm import ArmModel
from lab.params import load_params
from lab.sim import experiments as ex
from lab.sim import motion_experiments as mx

PARAMS = load_params()
ARM = ArmModel()

#: (controller, its model, a change of its gains, the gains it must then hold)
CASES = [
    (NonlinearTorque, PARAMS, {"k_tau_per_s": 90.0}, NonlinearGains((90.0, 90.0, 90.0))),
    (ProportionalTorque, PARAMS, {"kp_ma_per_nm": (1.0, 2.0, 3.0)}, ProportionalGains((1.0, 2.0, 3.0))),
    (ComputedTorque, ARM, {"omega_rad_s": 20.0}, ComputedTorqueGains(20.0)),
    (SlotineLi, ARM, {"kd_nm_s": (1.0, 2.0, 3.0)}, SlotineLiGains(8.0, (1.0, 2.0, 3.0))),
    (HybridForce, ARM, {"kv_per_s": 30.0}, HybridGains(900.0, 30.0)),
]
IDS = [c[0].__name__ for c in CASES]


@pytest.mark.parametrize("cls, model, change, want", CASES, ids=IDS)
def test_with_gains_changes_only_the_gains(cls, model, change, want):
    c = cls(model)
    before = c.pack().copy()
    d = c.with_gains(**change)
    assert type(d) is cls and d.model is model and d is not c
    assert d.gains == want
    assert np.array_equal(c.pack(), before), "the original controller is unchanged"
    assert np.array_equal(d.pack(), cls(model, want).pack()) and not np.array_equal(d.pack(), before)
    assert d.gain_dict() == {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(want).items()}
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(d.gains, next(iter(change)), 1.0)


@pytest.mark.parametrize("cls, model, change, want", CASES, ids=IDS)
def test_bad_gains_are_refused_by_name(cls, model, change, want):
    name = next(iter(change))
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match=name):
            cls(model).with_gains(**{name: bad})
    with pytest.raises(TypeError, match="no gain speed"):
        cls(model).with_gains(speed=1.0)
    with pytest.raises(TypeError, match=cls.Gains.__name__):
        cls(model, object())


def test_per_joint_gains_take_one_number_or_three():
    assert NonlinearGains(50).k_tau_per_s == (50.0, 50.0, 50.0)
    assert SlotineLiGains(lambda_per_s=(1, 2, 3)).lambda_per_s == (1.0, 2.0, 3.0)
    with pytest.raises(ValueError, match="k_tau_per_s"):
        NonlinearGains((1.0, 2.0))


SETTINGS = [
    (ex.TorqueSineSettings(), {"k_tau_per_s": 75.0, "amplitude_nm": 20.0}),
    (ex.TorqueSineSettings(controller="proportional"), {"kp_ma_per_nm": 3.0, "frequency_hz": 4.0}),
    (mx.TrajectorySettings(outer="computed_torque"), {"omega_rad_s": 22.0, "k_tau_per_s": 55.0}),
    (mx.TrajectorySettings(), {"lambda_per_s": 3.0, "kd_scale": 2.0}),
    (mx.HybridSettings(), {"force_n": 120.0, "kp_per_s2": 400.0, "kv_per_s": 40.0}),
]


def _law(s):
    if isinstance(s, ex.TorqueSineSettings):
        return ex.torque_sine_law(s, PARAMS)
    if isinstance(s, mx.HybridSettings):
        return mx.hybrid_law(s, PARAMS, ARM)
    return mx.trajectory_law(s, PARAMS, ARM)


@pytest.mark.parametrize("s, change", SETTINGS, ids=lambda v: getattr(v, "__name__", None) or type(v).__name__)
def test_a_live_retune_equals_the_law_made_afresh(s, change):
    """What a slider does (retune: with_gains on the running controllers) packs the same numbers
    as the experiment's own law for the new settings, and keeps the law's state."""
    law = _law(s)
    law.C[:] = np.arange(len(law.C))  # a running law's state (encoder velocity, last tau_d)
    s2 = dataclasses.replace(s, **change)
    old_g = law.G.copy()
    ex.retune(law, s2)
    fresh = _law(s2)
    assert np.array_equal(law.G, fresh.G) and not np.array_equal(law.G, old_g)
    assert np.array_equal(law.K, fresh.K)
    assert np.array_equal(law.C, np.arange(len(law.C))), "the state is kept"
    assert law.describe() == fresh.describe()
    assert law.torque_loop.model is PARAMS
