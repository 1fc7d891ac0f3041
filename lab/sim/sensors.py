"""Sensor models of ROBOT_SPEC.md: what the controller and the log see of the plant.

Encoders quantise the angle to 432 000 counts/rev; the pressure transducers are absolute with
white noise; the F/T sensor reports the force the robot exerts on the environment, with noise.
Noise comes from a seeded generator, drawn in blocks so a tick costs a few list operations.
"""

from __future__ import annotations

import numpy as np

from lab.control.measurement import Measurement
from lab.params import N_JOINTS, SensorParams


class Sensors:
    """Applies the sensor models; ``noise=False`` gives exact (but still quantised) readings."""

    BLOCK = 4096

    def __init__(self, params: SensorParams, seed: int | None = 0, noise: bool = True) -> None:
        self.params = params
        self.noise = noise
        self._rng = np.random.default_rng(seed)
        self._step = params.encoder_step_rad
        self._buf: list[list[float]] = []
        self._k = self.BLOCK

    def _draw(self) -> list[float]:
        if self._k >= self.BLOCK:
            p = self.params
            z = self._rng.standard_normal((self.BLOCK, 2 * N_JOINTS + 4))
            z[:, : 2 * N_JOINTS + 1] *= p.pressure_noise_pa
            z[:, 2 * N_JOINTS + 1 :] *= p.force_noise_n
            self._buf = z.tolist()
            self._k = 0
        row = self._buf[self._k]
        self._k += 1
        return row

    def quantise_angle_rad(self, q: float) -> float:
        """The encoder reading: the nearest count [rad]."""
        return round(q / self._step) * self._step

    def measure(self, t: float, x: list[float], ps_pa: float, f_env_n=(0.0, 0.0, 0.0)) -> Measurement:
        """Read the sensors on plant state ``x`` (q, qd, pa, pb, ...)."""
        st = self._step
        q = [round(x[0] / st) * st, round(x[1] / st) * st, round(x[2] / st) * st]  # quantise_angle_rad
        if not self.noise:
            return Measurement(t, q, list(x[6:9]), list(x[9:12]), ps_pa, [float(v) for v in f_env_n])
        n = self._draw()
        return Measurement(
            t,
            q,
            [x[6] + n[0], x[7] + n[1], x[8] + n[2]],
            [x[9] + n[3], x[10] + n[4], x[11] + n[5]],
            ps_pa + n[6],
            [f_env_n[0] + n[7], f_env_n[1] + n[8], f_env_n[2] + n[9]],
        )
