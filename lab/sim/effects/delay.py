"""A transport delay between the commanded current and the valve's response (MODEL.md §7.9)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lab.jit import kernel
from lab.params import RobotParams
from lab.sim.effects.base import CompiledEffect, Diagnosis, check_joints, joint_mask, register
from lab.sim.signals import CURRENT, S_IV, S_T

#: changes of the command the history holds: at the fastest tick (2 kHz) 2 s of them, twice
#: the longest delay allowed
HISTORY = 4096
_D, _MASK, _COUNT, _HEAD, _TIMES = 0, 1, 4, 5, 6  #: the layout of the parameters and memory
_VALUES = _TIMES + HISTORY


@kernel
def delay_hook(hook, x, off, EP, po, P, S, dx):
    """The current the valve sees is the input of ``delay_s`` ago (zero before the start).

    The input (the held command: the delay is the first current-stage effect) is piecewise
    constant, so the memory ``EP[po + 4:]`` keeps the times at which it changed and its values
    (a ring of :data:`HISTORY`): (count, newest index, times, values). A time earlier than the
    newest change starts a new run: the history is cleared.
    """
    if hook != CURRENT:
        return
    t = S[S_T]
    count, head = int(EP[po + _COUNT]), int(EP[po + _HEAD])
    times, values = po + _TIMES, po + _VALUES
    if count > 0 and t < EP[times + head]:
        count = 0
    changed = count == 0
    if not changed and t > EP[times + head]:
        for j in range(3):
            if S[S_IV + j] != EP[values + 3 * head + j]:
                changed = True
    if changed:
        head = (head + 1) % HISTORY if count > 0 else 0
        count = min(count + 1, HISTORY)
        EP[times + head] = t
        for j in range(3):
            EP[values + 3 * head + j] = S[S_IV + j]
        EP[po + _COUNT], EP[po + _HEAD] = count, head
    target = t - EP[po + _D] + 1e-12
    k = head
    found = False
    for _ in range(count):  # newest first: the delayed value is a few changes back
        if EP[times + k] <= target:
            found = True
            break
        k = (k - 1) % HISTORY
    for j in range(3):
        if EP[po + _MASK + j]:
            S[S_IV + j] = EP[values + 3 * k + j] if found else 0.0


# --- the diagnosis's candidate: the logged command delayed, searched per joint
DELAY_GRID_S = (0.0005, 0.001, 0.0015, 0.0025, 0.004, 0.006, 0.009, 0.014, 0.02, 0.03)


def delayed(i_ma: np.ndarray, delay_s, dt: float) -> np.ndarray:
    """(n, 3) row averages of the command delayed by ``delay_s`` per joint (zero before the start)."""
    n = len(i_ma)
    out = np.empty_like(i_ma)
    for j in range(i_ma.shape[1]):
        d = float(np.broadcast_to(delay_s, (i_ma.shape[1],))[j]) / dt
        whole = int(np.floor(d))
        frac = d - whole
        x = np.concatenate([np.zeros(whole + 1), i_ma[:, j]])  # x[m + whole + 1] = i[m]
        k = np.arange(n)
        cur = x[k + 1]  # i[k - whole]
        prev = x[k]  # i[k - whole - 1]
        out[:, j] = frac * prev + (1.0 - frac) * cur
    return out


def _delayed(i: np.ndarray, params: dict, c) -> np.ndarray:
    d = np.nan_to_num(params["delay_s"])
    return delayed(i, d, c.dt) if np.any(d > 0) else i


DIAGNOSIS = Diagnosis(
    level="chamber",
    stage="current",
    fit=lambda tools, bundle: tools.searched(bundle, "delay", "delay_s", DELAY_GRID_S),
    apply=_delayed,
    known=lambda eff, spec: {j - 1: {"delay_s": eff.delay_s} for j in eff.joints},
    unseen=lambda ex, joints: f"currents too slow or too small to show a delay (peaks {ex['peaks_text']} mA)",
    combine={"delay_s": "add"},
)


@register
@dataclass(frozen=True)
class Delay(CompiledEffect):
    """A transport delay ``delay_s`` [s] between the commanded current and the valve.

    The command is piecewise constant (held per tick); the valve sees the command of
    ``t - delay_s`` (zero before the start). The history of the command's changes is the
    effect's only memory, in its packed parameters: a plant with a delay must be integrated
    forward in time, as the simulator does (an earlier time starts a new run).
    """

    joints: tuple[int, ...] = (1, 2, 3)
    delay_s: float = 0.003

    name = "delay"
    description = "a transport delay between the commanded current and the valve's response"
    smallest = "delay:delay_s=0.002"
    order = 10
    hooks = ("current",)
    compiled_hook = staticmethod(delay_hook)
    diagnosis = DIAGNOSIS

    @staticmethod
    def draw(rng, joint: int) -> str:
        return f"delay:joints={joint},delay_s={rng.uniform(0.002, 0.006):.4f}"

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", check_joints(self.joints, "delay"))
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 1.0):
            raise ValueError(f"delay: delay_s must be in 0..1 s, got {self.delay_s!r}")

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        """A step of 0.5 ms at most, so the delayed command's switch is not smeared over a whole tick."""
        return 0.6 / 5e-4 if self.delay_s > 0 else 0.0

    def pack(self) -> np.ndarray:
        out = np.zeros(_VALUES + 3 * HISTORY)
        out[_D] = self.delay_s
        out[_MASK : _MASK + 3] = joint_mask(self.joints)
        return out
