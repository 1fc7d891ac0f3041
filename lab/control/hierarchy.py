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
from lab.jit import kernel

#: Layout of the hierarchy's state: seen (0/1), t of the last tick [s], the last clipped tau_d (3).
HIERARCHY_STATE = 5


@kernel
def clipped_torque(effort, state, t, raw, tau, dtau):
    """tau_d clipped to +-``effort`` into ``tau`` and its backward-difference rate into ``dtau``;
    False (nothing written) if ``raw`` is not finite."""
    for j in range(3):
        if not np.isfinite(raw[j]):
            return False
    for j in range(3):
        e = effort[j]
        tau[j] = -e if raw[j] < -e else (e if raw[j] > e else raw[j])
    if state[0] == 0.0 or t <= state[1]:
        for j in range(3):
            dtau[j] = 0.0
    else:
        for j in range(3):
            dtau[j] = (tau[j] - state[2 + j]) / (t - state[1])
    state[0], state[1] = 1.0, t
    for j in range(3):
        state[2 + j] = tau[j]
    return True


class TorqueHierarchy:
    """Level 1 under any outer law: ``currents(m, tau_d)`` -> valve currents [mA]."""

    def __init__(self, torque_loop: NonlinearTorque | ProportionalTorque, effort_nm) -> None:
        self.torque_loop = torque_loop
        self.effort = np.asarray(effort_nm, dtype=float)
        self.velocity = EncoderVelocity()
        self.state = np.zeros(HIERARCHY_STATE)

    def joint_velocity(self, m: Measurement) -> list[float]:
        """Encoder-difference velocity of this tick [rad/s] (call once per tick, before ``currents``)."""
        return self.velocity.update(m.t, m.q)

    def currents(self, m: Measurement, qd: list[float], tau_d) -> tuple[list[float], list[float]]:
        """(currents [mA], the clipped tau_d [N m]) for this tick."""
        raw = np.asarray(tau_d, dtype=float)
        tau, dtau = np.zeros(3), np.zeros(3)
        if not clipped_torque(self.effort, self.state, float(m.t), raw, tau, dtau):
            raise SimulationDiverged(f"outer loop returned a non-finite torque {raw.tolist()} at t = {m.t:.4f} s")
        tau_l = tau.tolist()
        return self.torque_loop.current_ma(m, tau_l, dtau.tolist(), qd), tau_l
