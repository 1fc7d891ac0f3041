"""Tests of lab.sim.sensors.Sensors against ROBOT_SPEC.md "Sensors".

Encoders: 432 000 counts per revolution, quantised angle. Pressure transducers (chambers and
supply): absolute, white noise of 300 Pa standard deviation, no offset. F/T sensor: force on
the environment, noise 0.5 N.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lab.params import load_params
from lab.sim.sensors import Sensors

ENCODER_STEP_RAD = 2.0 * math.pi / 432000.0
PRESSURE_STD_PA = 300.0
FORCE_STD_N = 0.5
N_DRAWS = 20000  # several of the generator's blocks


@pytest.fixture(scope="module")
def sensor_params():
    return load_params().sensors


def state(q=(0.1, 0.7, -0.3), pa=(3.0e5, 4.0e5, 5.0e5), pb=(2.0e5, 6.0e5, 1.5e5)) -> list[float]:
    """A plant state vector (q, qd, pa, pb)."""
    return [*q, 0.0, 0.0, 0.0, *pa, *pb]


def draw(sensors: Sensors, n: int, x=None, ps=790825.0, f=(1.0, -2.0, 30.0)):
    """``n`` readings of a constant state: (pressures (n, 7) as pa1..3 pb1..3 ps, forces (n, 3), q (n, 3))."""
    x = state() if x is None else x
    p, force, q = [], [], []
    for k in range(n):
        m = sensors.measure(k * 0.002, x, ps, f)
        p.append(m.pa + m.pb + [m.ps])
        force.append(m.f_tip)
        q.append(m.q)
    return np.array(p), np.array(force), np.array(q)


@pytest.fixture(scope="module")
def noisy(sensor_params):
    x = state()
    p, f, _ = draw(Sensors(sensor_params, seed=3), N_DRAWS, x)
    truth_p = np.array(x[6:12] + [790825.0])
    truth_f = np.array([1.0, -2.0, 30.0])
    return p - truth_p, f - truth_f


def test_parameters_follow_the_spec(sensor_params):
    assert sensor_params.encoder_counts_per_rev == 432000
    assert sensor_params.encoder_step_rad == pytest.approx(ENCODER_STEP_RAD, rel=1e-15)
    assert sensor_params.pressure_noise_pa == PRESSURE_STD_PA
    assert sensor_params.force_noise_n == FORCE_STD_N


def test_encoder_readings_are_counts_within_half_a_count(sensor_params):
    rng = np.random.default_rng(11)
    truths = np.concatenate(
        [
            rng.uniform(-math.pi, math.pi, 3000),
            np.array([0.0, 1e-9, -1e-9, ENCODER_STEP_RAD * 0.4999, ENCODER_STEP_RAD * 0.5001, -ENCODER_STEP_RAD * 7.6]),
        ]
    )
    for noise in (True, False):
        s = Sensors(sensor_params, seed=0, noise=noise)
        readings = []
        for k in range(0, len(truths) - 2, 3):
            readings += s.measure(0.0, state(q=tuple(truths[k : k + 3])), 790825.0).q
        readings = np.array(readings)
        truth = truths[: len(readings)]
        counts = readings / ENCODER_STEP_RAD
        assert np.all(np.abs(counts - np.round(counts)) < 1e-6), "an encoder reading is not a whole count"
        assert np.all(np.abs(readings - truth) <= 0.5 * ENCODER_STEP_RAD * (1 + 1e-9)), "reading off by more than half a count"
    # quantisation is not the identity: a truth between counts reads a count
    r = Sensors(sensor_params, 0).quantise_angle_rad(0.3 * ENCODER_STEP_RAD)
    assert r == 0.0
    assert Sensors(sensor_params, 0).quantise_angle_rad(0.7 * ENCODER_STEP_RAD) == pytest.approx(ENCODER_STEP_RAD)


def test_pressure_noise_std_and_no_offset(noisy):
    dp, _ = noisy
    std = dp.std(axis=0)
    mean = dp.mean(axis=0)
    channels = ["pa1", "pa2", "pa3", "pb1", "pb2", "pb3", "ps"]
    for c, name in enumerate(channels):
        assert abs(std[c] - PRESSURE_STD_PA) < 0.05 * PRESSURE_STD_PA, f"{name}: noise std {std[c]:.1f} Pa"
        # the standard error of the mean is 300 / sqrt(20000) = 2.1 Pa
        assert abs(mean[c]) < 12.0, f"{name}: noise mean {mean[c]:.1f} Pa, an offset"
    # Gaussian white noise: about 68 % within one sigma
    within = np.mean(np.abs(dp) < PRESSURE_STD_PA)
    assert 0.66 < within < 0.70


def test_pressure_noise_is_white_and_independent(noisy):
    dp, _ = noisy
    for c in range(dp.shape[1]):
        lag1 = np.corrcoef(dp[:-1, c], dp[1:, c])[0, 1]
        assert abs(lag1) < 0.04, f"channel {c}: lag-1 correlation {lag1:.3f}"
    corr = np.corrcoef(dp.T)
    off = corr[~np.eye(len(corr), dtype=bool)]
    assert np.max(np.abs(off)) < 0.04, "noise of different channels is correlated"


def test_force_noise_std(noisy):
    _, df = noisy
    std = df.std(axis=0)
    for c, name in enumerate(("fx", "fy", "fz")):
        assert abs(std[c] - FORCE_STD_N) < 0.05 * FORCE_STD_N, f"{name}: noise std {std[c]:.3f} N"
        assert abs(df[:, c].mean()) < 0.02, f"{name}: offset {df[:, c].mean():.3f} N"


def test_same_seed_same_readings_different_seeds_differ(sensor_params):
    a = draw(Sensors(sensor_params, seed=42), 5000)
    b = draw(Sensors(sensor_params, seed=42), 5000)
    c = draw(Sensors(sensor_params, seed=43), 5000)
    for x, y in zip(a, b):
        assert np.array_equal(x, y)
    assert not np.any(a[0] == c[0]), "different seeds gave a common pressure reading"
    assert not np.any(a[1] == c[1])
    assert np.array_equal(a[2], c[2]), "encoders are noise-free: the seed must not change them"


def test_successive_readings_differ(sensor_params):
    s = Sensors(sensor_params, seed=1)
    x = state()
    m1, m2 = s.measure(0.0, x, 790825.0), s.measure(0.002, x, 790825.0)
    assert m1.pa != m2.pa and m1.pb != m2.pb and m1.ps != m2.ps


def test_noise_false_returns_exact_readings(sensor_params):
    s = Sensors(sensor_params, seed=5, noise=False)
    x = state(pa=(101325.0, 433333.25, 790825.0), pb=(123456.789, 2.5e5, 7.0e5))
    for k in range(10):
        m = s.measure(0.002 * k, x, 790000.5, (0.25, -1.5, 12.0))
        assert m.t == 0.002 * k
        assert m.pa == x[6:9]
        assert m.pb == x[9:12]
        assert m.ps == 790000.5
        assert m.f_tip == [0.25, -1.5, 12.0]
        assert m.q == [s.quantise_angle_rad(v) for v in x[0:3]]


def test_measure_does_not_modify_the_state(sensor_params):
    s = Sensors(sensor_params, seed=2)
    x = state()
    before = list(x)
    m = s.measure(0.0, x, 790825.0)
    m.pa[0] += 1.0
    m.pb[0] += 1.0
    assert x == before
