"""The hierarchy of MODEL.md §5.3: an outer law gives tau_d, the torque loop (17) tracks it.

tau_d is clipped to each joint's torque capacity, and its rate comes from the backward
difference (tau_d[n] - tau_d[n-1]) / T_c (MODEL.md §5.7). Velocities come from differencing
the encoder angles, as on the real arm; one estimate serves both levels.
"""

from __future__ import annotations

import numpy as np

from lab.control.measurement import Measurement
from lab.control.torque import EncoderVelocity, NonlinearTorque, ProportionalTorque
from lab.errors import SimulationDiverged


class TorqueHierarchy:
    """Level 1 under any outer law: ``currents(m, tau_d)`` -> valve currents [mA]."""

    def __init__(self, torque_loop: NonlinearTorque | ProportionalTorque, effort_nm) -> None:
        self.torque_loop = torque_loop
        self.effort = np.asarray(effort_nm, dtype=float)
        self.velocity = EncoderVelocity()
        self._tau_prev: np.ndarray | None = None
        self._t_prev = 0.0

    def joint_velocity(self, m: Measurement) -> list[float]:
        """Encoder-difference velocity of this tick [rad/s] (call once per tick, before ``currents``)."""
        return self.velocity.update(m.t, m.q)

    def currents(self, m: Measurement, qd: list[float], tau_d) -> tuple[list[float], list[float]]:
        """(currents [mA], the clipped tau_d [N m]) for this tick."""
        raw = np.asarray(tau_d, dtype=float)
        if not np.all(np.isfinite(raw)):
            raise SimulationDiverged(f"outer loop returned a non-finite torque {raw.tolist()} at t = {m.t:.4f} s")
        tau = np.clip(raw, -self.effort, self.effort)
        if self._tau_prev is None or m.t <= self._t_prev:
            dtau = np.zeros(3)
        else:
            dtau = (tau - self._tau_prev) / (m.t - self._t_prev)
        self._tau_prev, self._t_prev = tau, m.t
        tau_l = tau.tolist()
        return self.torque_loop.current_ma(m, tau_l, dtau.tolist(), qd), tau_l
