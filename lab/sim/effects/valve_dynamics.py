"""Servovalve spool dynamics (MODEL.md §4.5, §7.2): the flow follows the current through a low-pass."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.signal import cont2discrete, lfilter

from lab.jit import kernel
from lab.params import N_JOINTS, RobotParams
from lab.sim.effects.base import CompiledEffect, Diagnosis, check_joints, joint_mask, register
from lab.sim.signals import CURRENT, S_IV


@kernel
def spool_hook(hook, x, off, EP, po, P, S, dx):
    """Parameters: w^2, 2 zeta w, i_max, joints(3); states (i_v, di_v/dt) per joint. The spool
    follows the current the earlier current-stage effects left (a delay before it delays it)."""
    if hook != CURRENT:
        return
    w2, two_zw, top = EP[po], EP[po + 1], EP[po + 2]
    for j in range(3):
        if EP[po + 3 + j]:
            iv = x[off + 2 * j]
            div = x[off + 2 * j + 1]
            dx[off + 2 * j] = div
            dx[off + 2 * j + 1] = w2 * (S[S_IV + j] - iv) - two_zw * div
            S[S_IV + j] = top if iv > top else (-top if iv < -top else iv)


# --- the diagnosis's candidate: a second-order lag of the logged command, searched per joint
VALVE_GRID_HZ = (6.0, 10.0, 15.0, 22.0, 33.0, 50.0, 75.0, 110.0, 170.0, 260.0)
DAMPING = 0.707  #: spool damping of the candidate (MODEL.md §4.5)


@lru_cache(maxsize=256)
def _spool_filter(natural_hz: float, dt: float, damping: float = DAMPING) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of the second-order lag sampled with a held input (exact)."""
    w = 2.0 * np.pi * natural_hz
    num, den, _ = cont2discrete(([w * w], [1.0, 2.0 * damping * w, w * w]), dt, method="zoh")
    return np.ravel(num), np.asarray(den)


def spool_lag(i_ma: np.ndarray, natural_hz, dt: float, i_max_ma: float = 10.0, damping=DAMPING) -> np.ndarray:
    """(n, 3) spool current of a second-order lag (natural frequency ``natural_hz`` and
    ``damping`` per joint; at 0.707, -3 dB and 90 degrees at the natural frequency), driven by
    the held command from rest, clipped to +-``i_max_ma``, averaged over each row (the
    diagnosis's H-step simulator holds one value per row). ``inf`` passes the command."""
    out = np.empty_like(i_ma)
    zeta = np.broadcast_to(np.asarray(damping, dtype=float), (i_ma.shape[1],))
    for j in range(i_ma.shape[1]):
        f = float(np.broadcast_to(natural_hz, (i_ma.shape[1],))[j])
        if not np.isfinite(f):
            out[:, j] = i_ma[:, j]
            continue
        num, den = _spool_filter(f, float(dt), float(zeta[j]))
        y = lfilter(num, den, np.append(i_ma[:, j], i_ma[-1, j]))  # y[k]: spool at t_k (rows < k held; rest at t_0)
        y, nxt = y[:-1], y[1:]  # at t_k and t_k+1
        out[:, j] = np.clip(0.5 * (y + nxt), -i_max_ma, i_max_ma)
    return out


def _lagged(i: np.ndarray, params: dict, c) -> np.ndarray:
    hz, damping = params["bandwidth_hz"], params.get("damping")
    zeta = DAMPING if damping is None else np.where(np.isnan(damping), DAMPING, damping)
    return spool_lag(i, np.where(np.isnan(hz), np.inf, hz), c.dt, float(c.valves.i_max[0]), zeta)


def _known(eff: ValveDynamics, spec: str) -> dict:
    return {j - 1: {"bandwidth_hz": eff.natural_hz, "damping": eff.damping} for j in eff.joints}


DIAGNOSIS = Diagnosis(
    level="chamber",
    stage="current",
    fit=lambda tools, bundle: tools.searched(bundle, "valve_dynamics", "bandwidth_hz", VALVE_GRID_HZ),
    apply=_lagged,
    known=_known,
    unseen=lambda ex, joints: f"currents too slow or too small to show a spool lag (peaks {ex['peaks_text']} mA)",
    cascade=True,
)


@register
@dataclass(frozen=True)
class ValveDynamics(CompiledEffect):
    """Second-order spool lag, MODEL.md §4.5: i_v'' + 2 zeta w i_v' + w^2 i_v = w^2 i_in, with
    i_in the current the earlier current-stage effects leave (the held command, or a delayed
    one; a second spool lag follows the first).

    The spool position is clipped to +-``i_max`` before it reaches the flow surfaces.
    States per joint: (i_v [mA], di_v/dt [mA/s]). Joints not in ``joints`` follow the
    command instantly.
    """

    natural_hz: float = 40.0
    damping: float = 0.707
    i_max_ma: float = 10.0
    joints: tuple[int, ...] = (1, 2, 3)

    name = "valve_dynamics"
    description = "servovalve spool lag: flow follows the current through a low-pass (-3 dB and 90 degrees at about 40 Hz)"
    smallest = "valve_dynamics:natural_hz=40"
    n_states = 2 * N_JOINTS
    order = 20
    hooks = ("current",)
    compiled_hook = staticmethod(spool_hook)
    diagnosis = DIAGNOSIS

    @staticmethod
    def draw(rng, joint: int) -> str:
        return f"valve_dynamics:joints={joint},natural_hz={rng.uniform(15.0, 40.0):.1f}"

    def __post_init__(self) -> None:
        if not (self.natural_hz > 0 and self.damping > 0 and self.i_max_ma > 0):
            raise ValueError(f"valve_dynamics: natural_hz, damping and i_max_ma must be positive, got {self}")
        object.__setattr__(self, "joints", check_joints(self.joints, "valve_dynamics"))
        w = 2.0 * math.pi * self.natural_hz
        object.__setattr__(self, "_coef", (w * w, 2.0 * self.damping * w))

    def initial_states(self, params: RobotParams, x_base: list[float]) -> list[float]:
        return [0.0] * self.n_states

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        return 2.0 * math.pi * self.natural_hz

    def pack(self) -> np.ndarray:
        return np.array([*self._coef, self.i_max_ma, *joint_mask(self.joints)])
