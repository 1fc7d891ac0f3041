"""Friction of piston seals, cables and joints (MODEL.md §7.1), seen at the joints."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from lab.jit import kernel
from lab.model.friction import stribeck_friction
from lab.params import RobotParams
from lab.sim.effects.base import CompiledEffect, Diagnosis, check_joints, joint_mask, per_joint, register
from lab.sim.signals import S_QD, S_TAIR, S_TEXT, TORQUES

__all__ = ["Friction", "stribeck_friction"]


@kernel
def friction_hook(hook, x, off, EP, po, P, S, dx):
    """Parameters: joints, coulomb, static, stribeck, viscous (3 each), smoothing, load(3)."""
    if hook != TORQUES:
        return
    for j in range(3):
        if EP[po + j]:
            S[S_TEXT + j] -= stribeck_friction(
                S[S_QD + j], EP[po + 3 + j], EP[po + 6 + j], EP[po + 9 + j], EP[po + 12 + j], EP[po + 15],
                EP[po + 16 + j], S[S_TAIR + j],
            )  # fmt: skip


def _draw_coulomb(coulomb_nm: float, joint: int) -> str:
    """Seal friction with MODEL.md §7.1's breakaway about 1.7 x Coulomb."""
    return f"friction:joints={joint},coulomb_nm={coulomb_nm:.3f},static_nm={1.7 * coulomb_nm:.3f}"


# --- the diagnosis's candidate (rigid-body level): tau_C s + b qd per joint by non-negative
# least squares, s a smoothed Coulomb law tanh(qd/eps) or the Dahl state of the diagnosis (a
# LuGre-like presliding spring), the law and its one shape parameter picked from short lists
FRICTION_SMOOTHING_RAD_S = (0.003, 0.01, 0.03, 0.1)  #: Coulomb law tanh(qd / eps)
FRICTION_KAPPA_PER_RAD = (20.0, 60.0, 200.0, 600.0)  #: Dahl law, 1 / presliding travel


def _shapes(g, j: int) -> list[tuple[dict, np.ndarray]]:
    """The unit friction laws tried on joint index ``j``: (description, (n,) shape) pairs."""
    qd = g.qd[:, j]
    out = [({"law": "coulomb", "smoothing_rad_s": eps}, np.tanh(qd / eps)) for eps in FRICTION_SMOOTHING_RAD_S]
    out += [({"law": "dahl", "presliding_rad": 1.0 / kappa}, g.dahl(j, kappa)) for kappa in FRICTION_KAPPA_PER_RAD]
    return out


def _fit(tools, bundle):
    params: dict[int, dict] = {}
    for j in range(3):
        users = [(n, g) for n, g in enumerate(bundle.rigids) if g.usable and j in g.free]
        if not users:
            continue
        shapes = {n: _shapes(g, j) for n, g in users}
        best = None
        for m in range(len(shapes[users[0][0]])):
            x = np.vstack([np.column_stack([shapes[n][m][1][g.fit], g.qd[g.fit, j]]) for n, g in users])
            y = np.concatenate([bundle.base_rigid[n][g.fit, j] for n, g in users])
            scale = np.maximum(np.sqrt(np.mean(x**2, axis=0)), 1e-12)
            sol, res = nnls(x / scale, y)
            if best is None or res < best[0]:
                best = (res, m, sol / scale)
        if not best[2].any():
            continue
        _, m, (tc, b) = best
        params[j] = {"coulomb_nm": float(tc), "viscous_nm_s": float(b), **shapes[users[0][0]][m][0]}
    return tools.rigid_candidate(bundle, tools.Term("friction", params), per_joint=True)


def friction_torque(g, j: int, p: dict) -> np.ndarray:
    """(n,) friction torque of joint index ``j`` under the law of ``p`` along the measured speed."""
    qd = g.qd[:, j]
    law = p.get("law")
    if law == "stribeck":
        keys = ("coulomb_nm", "static_nm", "stribeck_rad_s", "viscous_nm_s", "smoothing_rad_s", "load_coeff")
        return stribeck_friction(qd, *(p[k] for k in keys), g.tau[:, j])
    if law == "dahl":
        shape = g.dahl(j, 1.0 / p["presliding_rad"])
    else:
        shape = np.tanh(qd / p["smoothing_rad_s"])
    return p["coulomb_nm"] * shape + p["viscous_nm_s"] * qd


def _torques(g, params: dict) -> np.ndarray:
    out = np.zeros((g.run.n, 3))
    for j, p in params.items():
        out[:, j] += friction_torque(g, j, p)
    return out


def _known(eff: Friction, spec: str) -> dict:
    keys = ("coulomb_nm", "static_nm", "stribeck_rad_s", "viscous_nm_s", "load_coeff")
    return {
        j - 1: {"law": "stribeck", **{k: getattr(eff, k)[j - 1] for k in keys}, "smoothing_rad_s": eff.smoothing_rad_s}
        for j in eff.joints
    }


def _unseen(ex: dict, joints) -> str:
    if not ex["moving_joints"]:
        return "no joint moves in any run"
    return f"{ex['motion_text']} with {sum(ex['velocity_reversals'])} velocity reversals"


DIAGNOSIS = Diagnosis(
    level="rigid",
    stage="torques",
    fit=_fit,
    apply=_torques,
    known=_known,
    unseen=_unseen,
    regressor=lambda g, js: g.qd[:, js],
    regressor_label="joint speed [rad/s]",
)


@register
@dataclass(frozen=True)
class Friction(CompiledEffect):
    """Stribeck + Coulomb + viscous joint friction, MODEL.md §7.1, written at the joint:

    tau_f = [tau_C + mu_L |tau_air| + (tau_S - tau_C) exp(-(qd/qd_s)^2)] tanh(qd/qd_eps) + b qd,

    subtracted from the joint torque as in (27). Per-joint tuples (or one value for all);
    ``joints`` lists the joints (1..3) it acts on.
    """

    joints: tuple[int, ...] = (1, 2, 3)
    coulomb_nm: float | tuple[float, ...] = 1.6
    static_nm: float | tuple[float, ...] = 2.7
    stribeck_rad_s: float | tuple[float, ...] = 0.22
    viscous_nm_s: float | tuple[float, ...] = 0.2
    smoothing_rad_s: float = 0.03
    load_coeff: float | tuple[float, ...] = 0.0  #: mu_L of the load-dependent part, on |r A (P_a - P_b)|

    name = "friction"
    description = "Coulomb / viscous / Stribeck friction of piston seals, cables and joints"
    smallest = "friction:coulomb_nm=1.3+1.3+0.6,static_nm=1.3+1.3+0.6,viscous_nm_s=0"
    hooks = ("torques",)
    compiled_hook = staticmethod(friction_hook)
    diagnosis = DIAGNOSIS

    @staticmethod
    def draw(rng, joint: int) -> str:
        return _draw_coulomb(rng.uniform(1.3, 1.9) if joint < 3 else rng.uniform(0.6, 0.85), joint)

    def __post_init__(self) -> None:
        for f in ("coulomb_nm", "static_nm", "stribeck_rad_s", "viscous_nm_s", "load_coeff"):
            object.__setattr__(self, f, per_joint(getattr(self, f), f"friction {f}"))
        object.__setattr__(self, "joints", check_joints(self.joints, "friction"))
        if self.smoothing_rad_s <= 0 or min(self.stribeck_rad_s) <= 0:  # type: ignore[arg-type]
            raise ValueError("friction: smoothing_rad_s and stribeck_rad_s must be positive")

    @classmethod
    def from_piston(
        cls,
        params: RobotParams,
        joints: tuple[int, ...] = (1, 2, 3),
        coulomb_n: float = 50.0,
        static_n: float = 85.0,
        stribeck_m_s: float = 7e-3,
        viscous_n_s_m: float = 200.0,
        smoothing_m_s: float = 1e-3,
        load_coeff: float = 0.0,
    ) -> Friction:
        """MODEL.md §7.1's piston-seal law F(v), v = r qd, seen at each joint: tau = r F.

        Defaults are the middle of §7.1's ranges (F_C 40-60 N, F_S 70-100 N, v_s 5-10 mm/s,
        b_v 100-300 N s/m, tanh smoothing 1 mm/s as §8.2).
        """
        r = [c.pulley_radius_m for c in params.cylinders]
        return cls(
            joints=joints,
            coulomb_nm=tuple(x * coulomb_n for x in r),
            static_nm=tuple(x * static_n for x in r),
            stribeck_rad_s=tuple(stribeck_m_s / x for x in r),
            viscous_nm_s=tuple(x * x * viscous_n_s_m for x in r),
            smoothing_rad_s=smoothing_m_s / max(r),
            load_coeff=load_coeff,
        )

    def max_rate_per_s(self, params: RobotParams, min_inertia_kgm2: float) -> float:
        slope = max(self.static_nm) / self.smoothing_rad_s + max(self.viscous_nm_s)  # type: ignore[arg-type]
        return slope / min_inertia_kgm2

    def joint_torque_nm(self, j: int, qd: float, tau_air_nm: float = 0.0) -> float:
        """Friction torque of joint index ``j`` (0-based) at velocity ``qd`` [N m], opposing motion."""
        return stribeck_friction(
            float(qd),
            self.coulomb_nm[j],  # type: ignore[index]
            self.static_nm[j],  # type: ignore[index]
            self.stribeck_rad_s[j],  # type: ignore[index]
            self.viscous_nm_s[j],  # type: ignore[index]
            self.smoothing_rad_s,
            self.load_coeff[j],  # type: ignore[index]
            float(tau_air_nm),
        )

    def pack(self) -> np.ndarray:
        return np.array(
            [*joint_mask(self.joints), *self.coulomb_nm, *self.static_nm, *self.stribeck_rad_s, *self.viscous_nm_s]  # type: ignore[misc]
            + [self.smoothing_rad_s, *self.load_coeff]  # type: ignore[misc]
        )
