"""Sensor models of ROBOT_SPEC.md: what the controller and the log see of the plant.

Encoders quantise the angle to 432 000 counts/rev; the pressure transducers are absolute with
white noise; the F/T sensor reports the force the robot exerts on the environment, with noise.
Noise comes from a seeded generator, drawn in blocks of :data:`Sensors.BLOCK` ticks (one row of
:data:`NOISE_COLUMNS` a tick, in the order pa, pb, ps, f); the compiled tick reads the same
block, so a seed gives the same run on either path.
"""

from __future__ import annotations

import numpy as np

from lab.control.measurement import Measurement
from lab.jit import kernel
from lab.params import N_JOINTS, SensorParams

NOISE_COLUMNS = 2 * N_JOINTS + 4


@kernel
def read_sensors(x, ps_pa, f_env, step, z, noisy, q, pa, pb, f):
    """The readings of plant state ``x`` into q, pa, pb, f; returns the measured supply [Pa].
    ``z``: this tick's noise row (used if ``noisy``); ``f_env``: the true force on the environment."""
    for j in range(3):
        q[j] = round(x[j] / step) * step
    if not noisy:
        for j in range(3):
            pa[j], pb[j], f[j] = x[6 + j], x[9 + j], f_env[j]
        return ps_pa
    for j in range(3):
        pa[j], pb[j], f[j] = x[6 + j] + z[j], x[9 + j] + z[3 + j], f_env[j] + z[7 + j]
    return ps_pa + z[6]


class Sensors:
    """Applies the sensor models; ``noise=False`` gives exact (but still quantised) readings."""

    BLOCK = 4096

    def __init__(self, params: SensorParams, seed: int | None = 0, noise: bool = True) -> None:
        self.params = params
        self.noise = noise
        self._rng = np.random.default_rng(seed)
        self._step = params.encoder_step_rad
        self.block = np.zeros((1, NOISE_COLUMNS))  #: the noise rows of this block (a row of zeros without noise)
        self.k = 0 if not noise else 1  #: the next row of ``block`` to use

    @property
    def encoder_step_rad(self) -> float:
        return self._step

    def refill(self) -> None:
        """A new block of noise rows when the current one is used up (nothing without noise)."""
        if self.noise and self.k >= len(self.block):
            p = self.params
            z = self._rng.standard_normal((self.BLOCK, NOISE_COLUMNS))
            z[:, : 2 * N_JOINTS + 1] *= p.pressure_noise_pa
            z[:, 2 * N_JOINTS + 1 :] *= p.force_noise_n
            self.block, self.k = z, 0

    def quantise_angle_rad(self, q: float) -> float:
        """The encoder reading: the nearest count [rad]."""
        return round(q / self._step) * self._step

    def measure(self, t: float, x, ps_pa: float, f_env_n=(0.0, 0.0, 0.0)) -> Measurement:
        """Read the sensors on plant state ``x`` (q, qd, pa, pb, ...)."""
        self.refill()
        q, pa, pb, f = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
        ps = read_sensors(
            np.asarray(x, dtype=float), float(ps_pa), np.asarray(f_env_n, dtype=float), self._step, self.block[self.k],
            self.noise, q, pa, pb, f,
        )  # fmt: skip
        self.k += self.noise
        return Measurement(t, q.tolist(), pa.tolist(), pb.tolist(), float(ps), f.tolist())
