"""Closed-form rigid-body model of the pneumatic 3R arm, written out from the specs.

Independent of Pinocchio and of the URDF: the formulas of MODEL.md 1.5 (M, C in Christoffel
form, G) and 1.1 (tip Jacobian), the tip position of ROBOT_SPEC.md, and the parameter values
of ROBOT_SPEC.md typed in by hand. Used by tests/test_arm.py as the reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ArmParams:
    """ROBOT_SPEC.md "Rigid bodies" and "Frames and joint conventions"."""

    d1: float = 0.30
    a2: float = 0.4572
    a3: float = 0.4572
    I1: float = 0.030  # link 1 about the joint-1 axis
    m2: float = 4.0
    lc2: float = 0.20
    Ia2: float = 0.007
    It2: float = 0.080
    m3: float = 1.8
    lc3: float = 0.22
    Ia3: float = 0.002
    It3: float = 0.032
    mt: float = 0.5  # tool, point mass at the tip
    g: float = 9.81


SPEC = ArmParams()


def _trig(q):
    q1, q2, q3 = (float(v) for v in q)
    return (
        np.cos(q1),
        np.sin(q1),
        np.cos(q2),
        np.sin(q2),
        np.cos(q3),
        np.sin(q3),
        np.cos(q2 + q3),
        np.sin(q2 + q3),
    )


def tip_position(q, p: ArmParams = SPEC) -> np.ndarray:
    """ROBOT_SPEC: rho = a2 c2 + a3 c23; x = rho c1; y = rho s1; z = d1 + a2 s2 + a3 s23."""
    c1, s1, c2, s2, _, _, c23, s23 = _trig(q)
    rho = p.a2 * c2 + p.a3 * c23
    return np.array([rho * c1, rho * s1, p.d1 + p.a2 * s2 + p.a3 * s23])


def jacobian(q, p: ArmParams = SPEC) -> np.ndarray:
    """MODEL.md 1.1, xdot = J qd."""
    c1, s1, c2, s2, _, _, c23, s23 = _trig(q)
    rho = p.a2 * c2 + p.a3 * c23
    zr = p.a2 * s2 + p.a3 * s23
    return np.array(
        [
            [-rho * s1, -c1 * zr, -c1 * p.a3 * s23],
            [rho * c1, -s1 * zr, -s1 * p.a3 * s23],
            [0.0, rho, p.a3 * c23],
        ]
    )


def jacobian_det(q, p: ArmParams = SPEC) -> float:
    """MODEL.md 1.1: det J = -a2 a3 s3 rho."""
    _, _, c2, _, _, s3, c23, _ = _trig(q)
    rho = p.a2 * c2 + p.a3 * c23
    return -p.a2 * p.a3 * s3 * rho


def mass_matrix(q, p: ArmParams = SPEC) -> np.ndarray:
    """MODEL.md 1.5, M(q)."""
    _, _, c2, s2, c3, _, c23, s23 = _trig(q)
    rho3 = p.a2 * c2 + p.lc3 * c23
    rhot = p.a2 * c2 + p.a3 * c23
    m11 = (
        p.I1
        + p.Ia2 * s2**2
        + p.It2 * c2**2
        + p.m2 * p.lc2**2 * c2**2
        + p.Ia3 * s23**2
        + p.It3 * c23**2
        + p.m3 * rho3**2
        + p.mt * rhot**2
    )
    m22 = (
        p.It2
        + p.It3
        + p.m2 * p.lc2**2
        + p.m3 * (p.a2**2 + p.lc3**2 + 2 * p.a2 * p.lc3 * c3)
        + p.mt * (p.a2**2 + p.a3**2 + 2 * p.a2 * p.a3 * c3)
    )
    m23 = p.It3 + p.m3 * (p.lc3**2 + p.a2 * p.lc3 * c3) + p.mt * (p.a3**2 + p.a2 * p.a3 * c3)
    m33 = p.It3 + p.m3 * p.lc3**2 + p.mt * p.a3**2
    return np.array([[m11, 0.0, 0.0], [0.0, m22, m23], [0.0, m23, m33]])


def coriolis_matrix(q, qd, p: ArmParams = SPEC) -> np.ndarray:
    """MODEL.md 1.5, C(q, qd) in Christoffel form."""
    _, _, c2, s2, _, s3, c23, s23 = _trig(q)
    qd1, qd2, qd3 = (float(v) for v in qd)
    rho3 = p.a2 * c2 + p.lc3 * c23
    rhot = p.a2 * c2 + p.a3 * c23
    d2 = (
        (p.Ia2 - p.It2 - p.m2 * p.lc2**2) * s2 * c2
        + (p.Ia3 - p.It3) * s23 * c23
        - p.m3 * rho3 * (p.a2 * s2 + p.lc3 * s23)
        - p.mt * rhot * (p.a2 * s2 + p.a3 * s23)
    )
    d3 = (p.Ia3 - p.It3) * s23 * c23 - (p.m3 * p.lc3 * rho3 + p.mt * p.a3 * rhot) * s23
    h = (p.m3 * p.lc3 + p.mt * p.a3) * p.a2 * s3
    return np.array(
        [
            [d2 * qd2 + d3 * qd3, d2 * qd1, d3 * qd1],
            [-d2 * qd1, -h * qd3, -h * (qd2 + qd3)],
            [-d3 * qd1, h * qd2, 0.0],
        ]
    )


def gravity(q, p: ArmParams = SPEC) -> np.ndarray:
    """MODEL.md 1.5, G(q)."""
    _, _, c2, _, _, _, c23, _ = _trig(q)
    k3 = p.m3 * p.lc3 + p.mt * p.a3
    g2 = p.g * ((p.m2 * p.lc2 + p.m3 * p.a2 + p.mt * p.a2) * c2 + k3 * c23)
    g3 = p.g * k3 * c23
    return np.array([0.0, g2, g3])
