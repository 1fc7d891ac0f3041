"""The arm's rigid body for the compiled core: M(q), C(q, qd) qd + G(q) and the tip kinematics
of MODEL.md Eq. (27), from the URDF's inertial parameters read through Pinocchio at start-up.

:func:`rigid_body_coefficients` takes, per joint, the placement in its parent (rotation,
translation), the rotation axis and the body inertia (mass, centre of mass, inertia about it,
fixed links such as the tool already merged by Pinocchio), and the tip frame's offset on
joint 3. The compiled functions then run the recursive Newton-Euler algorithm in base-frame
coordinates on that flat array; tests/test_rigid_body.py checks them against Pinocchio.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from lab.jit import kernel

N = 3
#: Per-joint block of the coefficient array: R_place (9, row-major), t_place (3), axis (3),
#: mass (1), centre of mass (3), inertia about the centre of mass (9), all in the joint frame.
BLOCK = 28
TIP = N * BLOCK  #: tip offset in joint 3's frame (3), then gravity (3) [m, m/s^2]
SIZE = TIP + 6


def rigid_body_coefficients(model: pin.Model, tip_frame_id: int) -> np.ndarray:
    """The flat coefficient array of a 3-joint revolute chain (Pinocchio model, tip frame id)."""
    data = model.createData()
    q0 = pin.neutral(model)
    pin.computeJointJacobians(model, data, q0)
    out = np.zeros(SIZE)
    for i in range(1, N + 1):
        b = (i - 1) * BLOCK
        place = model.jointPlacements[i]
        axis = pin.getJointJacobian(model, data, i, pin.ReferenceFrame.LOCAL)[3:, i - 1]
        inertia = model.inertias[i]
        out[b : b + 9] = place.rotation.reshape(-1)
        out[b + 9 : b + 12] = place.translation
        out[b + 12 : b + 15] = axis / np.linalg.norm(axis)
        out[b + 15] = inertia.mass
        out[b + 16 : b + 19] = inertia.lever
        out[b + 19 : b + 28] = inertia.inertia.reshape(-1)
    out[TIP : TIP + 3] = model.frames[tip_frame_id].placement.translation
    out[TIP + 3 : TIP + 6] = model.gravity.linear
    return out


@kernel
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@kernel
def bodies(rb, q, rot, org, axis, com, inertia):
    """Base-frame pose of each joint frame: rotation ``rot[i]``, origin ``org[i]`` (``org[3]``: the
    tip), axis ``axis[i]``, centre-of-mass offset ``com[i]`` from the origin and the inertia
    about the centre of mass ``inertia[i]`` (Rodrigues' formula for each joint rotation)."""
    r_prev = np.eye(3)
    p_prev = np.zeros(3)
    for i in range(N):
        b = i * BLOCK
        place = rb[b : b + 9].reshape(3, 3)
        a = rb[b + 12 : b + 15]
        s, c = math.sin(q[i]), math.cos(q[i])
        k = np.zeros((3, 3))
        k[0, 1], k[0, 2], k[1, 2] = -a[2], a[1], -a[0]
        k[1, 0], k[2, 0], k[2, 1] = a[2], -a[1], a[0]
        rq = np.eye(3) + s * k + (1.0 - c) * (k @ k)
        r_parent = r_prev @ place
        org[i] = p_prev + r_prev @ rb[b + 9 : b + 12]
        rot[i] = r_parent @ rq
        axis[i] = r_parent @ a
        com[i] = rot[i] @ rb[b + 16 : b + 19]
        inertia[i] = rot[i] @ rb[b + 19 : b + 28].reshape(3, 3) @ rot[i].T
        r_prev, p_prev = rot[i], org[i]
    org[N] = p_prev + r_prev @ rb[TIP : TIP + 3]


@kernel
def rnea(rb, org, axis, com, inertia, qd, qdd, gravity_on, tau):
    """tau = M qdd + C qd + G (times ``gravity_on``), the Newton-Euler recursion in base axes."""
    w = np.zeros(3)
    al = np.zeros(3)
    acc = -gravity_on * rb[TIP + 3 : TIP + 6]  # the base accelerates against gravity
    p_prev = np.zeros(3)
    f = np.zeros((N, 3))
    n = np.zeros((N, 3))
    t1, t2, t3 = np.zeros(3), np.zeros(3), np.zeros(3)
    for i in range(N):
        r = org[i] - p_prev
        _cross(w, r, t1)
        _cross(w, t1, t2)
        _cross(al, r, t3)
        acc = acc + t3 + t2
        wz = axis[i] * qd[i]
        _cross(w, wz, t1)
        al = al + axis[i] * qdd[i] + t1
        w = w + wz
        c = com[i]
        _cross(w, c, t1)
        _cross(w, t1, t2)
        _cross(al, c, t3)
        m = rb[i * BLOCK + 15]
        f[i] = m * (acc + t3 + t2)
        iw = inertia[i] @ w
        _cross(w, iw, t1)
        n[i] = inertia[i] @ al + t1
        p_prev = org[i]
    f_next = np.zeros(3)
    n_next = np.zeros(3)
    for i in range(N - 1, -1, -1):
        _cross(com[i], f[i], t1)
        _cross(org[i + 1] - org[i], f_next, t2) if i < N - 1 else t2.fill(0.0)
        n_next = n[i] + t1 + n_next + t2
        f_next = f[i] + f_next
        tau[i] = axis[i] @ n_next


@kernel
def dynamics_terms(rb, q, qd, mass, bias):
    """M(q) into ``mass`` (3x3) and C(q, qd) qd + G(q) into ``bias`` (3)."""
    rot, org = np.zeros((N, 3, 3)), np.zeros((N + 1, 3))
    axis, com, inertia = np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3, 3))
    bodies(rb, q, rot, org, axis, com, inertia)
    zero, col = np.zeros(N), np.zeros(N)
    for j in range(N):
        e = np.zeros(N)
        e[j] = 1.0
        rnea(rb, org, axis, com, inertia, zero, e, 0.0, col)
        mass[:, j] = col
    rnea(rb, org, axis, com, inertia, qd, zero, 1.0, bias)


@kernel
def tip_kinematics(rb, q, pos, jac):
    """Tip position (base frame) into ``pos`` and its 3x3 translational Jacobian into ``jac``."""
    rot, org = np.zeros((N, 3, 3)), np.zeros((N + 1, 3))
    axis, com, inertia = np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3, 3))
    bodies(rb, q, rot, org, axis, com, inertia)
    pos[:] = org[N]
    t = np.zeros(3)
    for i in range(N):
        _cross(axis[i], org[N] - org[i], t)
        jac[:, i] = t


@kernel
def solve_free(mass, rhs, free, out):
    """out = M^-1 rhs on the free joints (``free[j]`` = 1), 0 on the locked ones (Gaussian elimination)."""
    idx = np.zeros(N, np.int64)
    n = 0
    for j in range(N):
        out[j] = 0.0
        if free[j]:
            idx[n] = j
            n += 1
    a = np.zeros((N, N + 1))
    for r in range(n):
        for c in range(n):
            a[r, c] = mass[idx[r], idx[c]]
        a[r, n] = rhs[idx[r]]
    for c in range(n):
        for r in range(c + 1, n):
            f = a[r, c] / a[c, c]
            for k in range(c, n + 1):
                a[r, k] -= f * a[c, k]
    for r in range(n - 1, -1, -1):
        s = a[r, n]
        for k in range(r + 1, n):
            s -= a[r, k] * out[idx[k]]
        out[idx[r]] = s / a[r, r]
