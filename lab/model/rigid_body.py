"""The arm's rigid body for the compiled core: M(q), C(q, qd) qd + G(q) and the tip kinematics
of MODEL.md Eq. (27), from the URDF's inertial parameters read through Pinocchio at start-up.

:func:`rigid_body_coefficients` takes, per joint, the placement in its parent (rotation,
translation), the rotation axis and the body inertia (mass, centre of mass, inertia about it,
fixed links such as the tool already merged by Pinocchio), and the tip frame's offset on
joint 3. The compiled functions then run the recursive Newton-Euler algorithm in base-frame
coordinates on that flat array; tests/test_rigid_body.py checks them against Pinocchio.
:func:`bodies` writes the poses at q into a pose array the caller owns (:func:`pose_array`;
the plant's derivative keeps one for the whole run), and the functions that take it allocate
nothing: they run four times an RK4 step.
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
#: Columns of a row of the pose array of :func:`bodies` (a row per joint, then the tip's), base
#: axes: rotation (9, row-major), origin (3), axis (3), centre-of-mass offset from the origin (3),
#: inertia about the centre of mass (9), then the force and moment :func:`rnea` leaves (3, 3).
ROT, ORG, AXIS, COM, INERTIA, FORCE, MOMENT = 0, 9, 12, 15, 18, 27, 30
POSE = 33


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
def _vec(pose, i, col):
    """Columns ``col..col+2`` of row ``i`` of a pose array, as a tuple."""
    return pose[i, col], pose[i, col + 1], pose[i, col + 2]


@kernel
def _cross(a, b):
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


@kernel
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def matvec(m, v, out):
    """out = m v for a 3x3 ``m`` (written out: small products compile and run faster than BLAS)."""
    for r in range(3):
        out[r] = m[r, 0] * v[0] + m[r, 1] * v[1] + m[r, 2] * v[2]


@kernel
def _inertia_times(pose, i, v):
    """I_i v, with I_i body i's inertia about its centre of mass in base axes (a tuple)."""
    c = INERTIA
    return (
        pose[i, c] * v[0] + pose[i, c + 1] * v[1] + pose[i, c + 2] * v[2],
        pose[i, c + 3] * v[0] + pose[i, c + 4] * v[1] + pose[i, c + 5] * v[2],
        pose[i, c + 6] * v[0] + pose[i, c + 7] * v[1] + pose[i, c + 8] * v[2],
    )


@kernel
def _transport(w, al, r, acc):
    """acc + al x r + w x (w x r): the acceleration of a point ``r`` further on the body (tuples)."""
    c0 = w[1] * r[2] - w[2] * r[1]
    c1 = w[2] * r[0] - w[0] * r[2]
    c2 = w[0] * r[1] - w[1] * r[0]
    return (
        acc[0] + al[1] * r[2] - al[2] * r[1] + w[1] * c2 - w[2] * c1,
        acc[1] + al[2] * r[0] - al[0] * r[2] + w[2] * c0 - w[0] * c2,
        acc[2] + al[0] * r[1] - al[1] * r[0] + w[0] * c1 - w[1] * c0,
    )


@kernel
def pose_array():
    """An empty pose array for :func:`bodies` (N + 1 rows of POSE columns)."""
    return np.zeros((N + 1, POSE))


@kernel
def bodies(rb, q, pose):
    """Base-frame pose of each joint frame at ``q`` into the rows of ``pose`` (:data:`POSE`
    columns: rotation, origin, axis, centre-of-mass offset from the origin, inertia about the
    centre of mass; row N: the tip's origin), Rodrigues' formula for each joint rotation."""
    for i in range(N):
        b = i * BLOCK
        a0, a1, a2 = rb[b + 12], rb[b + 13], rb[b + 14]
        s, c = math.sin(q[i]), math.cos(q[i])
        v = 1.0 - c
        rq0 = (c + a0 * a0 * v, a0 * a1 * v - a2 * s, a0 * a2 * v + a1 * s)
        rq1 = (a1 * a0 * v + a2 * s, c + a1 * a1 * v, a1 * a2 * v - a0 * s)
        rq2 = (a2 * a0 * v - a1 * s, a2 * a1 * v + a0 * s, c + a2 * a2 * v)
        for r in range(3):
            if i == 0:  # the base: identity, at the origin
                e0, e1, e2, p = (1.0 if r == 0 else 0.0), (1.0 if r == 1 else 0.0), (1.0 if r == 2 else 0.0), 0.0
            else:
                e0, e1, e2 = _vec(pose, i - 1, ROT + 3 * r)
                p = pose[i - 1, ORG + r]
            pose[i, ORG + r] = p + e0 * rb[b + 9] + e1 * rb[b + 10] + e2 * rb[b + 11]
            rp0 = e0 * rb[b] + e1 * rb[b + 3] + e2 * rb[b + 6]  # row r of the placed frame's rotation
            rp1 = e0 * rb[b + 1] + e1 * rb[b + 4] + e2 * rb[b + 7]
            rp2 = e0 * rb[b + 2] + e1 * rb[b + 5] + e2 * rb[b + 8]
            pose[i, AXIS + r] = rp0 * a0 + rp1 * a1 + rp2 * a2
            pose[i, ROT + 3 * r] = rp0 * rq0[0] + rp1 * rq1[0] + rp2 * rq2[0]
            pose[i, ROT + 3 * r + 1] = rp0 * rq0[1] + rp1 * rq1[1] + rp2 * rq2[1]
            pose[i, ROT + 3 * r + 2] = rp0 * rq0[2] + rp1 * rq1[2] + rp2 * rq2[2]
        for r in range(3):
            e0, e1, e2 = _vec(pose, i, ROT + 3 * r)
            pose[i, COM + r] = e0 * rb[b + 16] + e1 * rb[b + 17] + e2 * rb[b + 18]
            t0 = e0 * rb[b + 19] + e1 * rb[b + 22] + e2 * rb[b + 25]  # row r of R I_body
            t1 = e0 * rb[b + 20] + e1 * rb[b + 23] + e2 * rb[b + 26]
            t2 = e0 * rb[b + 21] + e1 * rb[b + 24] + e2 * rb[b + 27]
            for k in range(3):
                pose[i, INERTIA + 3 * r + k] = (
                    t0 * pose[i, ROT + 3 * k] + t1 * pose[i, ROT + 3 * k + 1] + t2 * pose[i, ROT + 3 * k + 2]
                )
    for r in range(3):
        e0, e1, e2 = _vec(pose, N - 1, ROT + 3 * r)
        pose[N, ORG + r] = pose[N - 1, ORG + r] + e0 * rb[TIP] + e1 * rb[TIP + 1] + e2 * rb[TIP + 2]


@kernel
def rnea(rb, pose, qd, qdd, gravity_on, tau):
    """tau = M qdd + C qd + G (times ``gravity_on``), the Newton-Euler recursion in base axes from
    the poses of :func:`bodies` (each body's force and moment are left in ``pose``)."""
    w, al = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    acc = (
        -gravity_on * rb[TIP + 3],
        -gravity_on * rb[TIP + 4],
        -gravity_on * rb[TIP + 5],
    )  # the base accelerates against gravity
    for i in range(N):
        o = _vec(pose, i, ORG)
        rr = o if i == 0 else (o[0] - pose[i - 1, ORG], o[1] - pose[i - 1, ORG + 1], o[2] - pose[i - 1, ORG + 2])
        ax = _vec(pose, i, AXIS)
        wz = (ax[0] * qd[i], ax[1] * qd[i], ax[2] * qd[i])
        acc = _transport(w, al, rr, acc)
        t1 = _cross(w, wz)
        al = (al[0] + (ax[0] * qdd[i] + t1[0]), al[1] + (ax[1] * qdd[i] + t1[1]), al[2] + (ax[2] * qdd[i] + t1[2]))
        w = (w[0] + wz[0], w[1] + wz[1], w[2] + wz[2])
        t3 = _transport(w, al, _vec(pose, i, COM), acc)
        m = rb[i * BLOCK + 15]
        t1 = _cross(w, _inertia_times(pose, i, w))
        t3b = _inertia_times(pose, i, al)
        for r in range(3):
            pose[i, FORCE + r] = m * t3[r]
            pose[i, MOMENT + r] = t3b[r] + t1[r]
    nn, fn = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    for i in range(N - 1, -1, -1):
        f = _vec(pose, i, FORCE)
        t1 = _cross(_vec(pose, i, COM), f)
        t2 = (0.0, 0.0, 0.0)
        if i < N - 1:
            rr = (
                pose[i + 1, ORG] - pose[i, ORG],
                pose[i + 1, ORG + 1] - pose[i, ORG + 1],
                pose[i + 1, ORG + 2] - pose[i, ORG + 2],
            )
            t2 = _cross(rr, fn)
        n = _vec(pose, i, MOMENT)
        nn = (nn[0] + (n[0] + t1[0] + t2[0]), nn[1] + (n[1] + t1[1] + t2[1]), nn[2] + (n[2] + t1[2] + t2[2]))
        fn = (fn[0] + f[0], fn[1] + f[1], fn[2] + f[2])
        tau[i] = _dot(_vec(pose, i, AXIS), nn)


@kernel
def _lever(pose, k, i):
    """a_i x (c_k - o_i): the velocity of body k's centre per unit rate of joint i <= k."""
    return _cross(
        _vec(pose, i, AXIS),
        (
            pose[k, ORG] + pose[k, COM] - pose[i, ORG],
            pose[k, ORG + 1] + pose[k, COM + 1] - pose[i, ORG + 1],
            pose[k, ORG + 2] + pose[k, COM + 2] - pose[i, ORG + 2],
        ),
    )


@kernel
def mass_of_bodies(rb, pose, mass):
    """M = sum over the bodies k of m_k J_vk^T J_vk + J_wk^T I_k J_wk into ``mass``, from the poses
    of :func:`bodies`: joint i moves body k's centre at a_i x (c_k - o_i) and turns it about a_i."""
    for i in range(N):
        ai = _vec(pose, i, AXIS)
        for j in range(i, N):
            aj = _vec(pose, j, AXIS)
            s = 0.0
            for k in range(j, N):
                s += rb[k * BLOCK + 15] * _dot(_lever(pose, k, i), _lever(pose, k, j))
                ia = _inertia_times(pose, k, aj)
                for r in range(3):
                    s += ai[r] * ia[r]
            mass[i, j] = s
            mass[j, i] = s


@kernel
def dynamics_terms(rb, q, qd, mass, bias):
    """M(q) into ``mass`` (3x3) and C(q, qd) qd + G(q) into ``bias`` (3)."""
    pose = pose_array()
    bodies(rb, q, pose)
    mass_of_bodies(rb, pose, mass)
    rnea(rb, pose, qd, np.zeros(N), 1.0, bias)


@kernel
def coriolis_times(rb, q, qd, v, out):
    """C(q, qd) v with C in Christoffel form (Mdot - 2C skew-symmetric) into ``out``.

    The Christoffel symbols are symmetric in their last two indices, so C(q, qd) v is the
    symmetric bilinear form of the quadratic h(w) = C(q, w) w (Newton-Euler without gravity
    and acceleration): C(q, qd) v = (h(qd + v) - h(qd - v)) / 4 (polarization).
    """
    pose = pose_array()
    bodies(rb, q, pose)
    coriolis_of_bodies(rb, pose, qd, v, out)


@kernel
def coriolis_of_bodies(rb, pose, qd, v, out):
    """:func:`coriolis_times` from the poses of :func:`bodies`."""
    work = np.zeros((5, N))  # zero, h(qd + v), h(qd - v), qd + v, qd - v
    zero, hp, hm, up, um = work[0], work[1], work[2], work[3], work[4]
    for j in range(N):
        up[j], um[j] = qd[j] + v[j], qd[j] - v[j]
    rnea(rb, pose, up, zero, 0.0, hp)
    rnea(rb, pose, um, zero, 0.0, hm)
    for j in range(N):
        out[j] = 0.25 * (hp[j] - hm[j])


@kernel
def gravity_torques(rb, q, out):
    """G(q) into ``out`` [N m]."""
    pose = pose_array()
    bodies(rb, q, pose)
    zero = np.zeros(N)
    rnea(rb, pose, zero, zero, 1.0, out)


@kernel
def tip_bias_acceleration(rb, q, qd, out):
    """J'(q, qd) qd: the tip point's acceleration at qdd = 0, base axes [m/s^2]."""
    pose = pose_array()
    bodies(rb, q, pose)
    tip_bias_of_bodies(pose, qd, out)


@kernel
def tip_bias_of_bodies(pose, qd, out):
    """:func:`tip_bias_acceleration` from the poses of :func:`bodies`."""
    w, al, acc = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    for i in range(N + 1):
        o = _vec(pose, i, ORG)
        rr = o if i == 0 else (o[0] - pose[i - 1, ORG], o[1] - pose[i - 1, ORG + 1], o[2] - pose[i - 1, ORG + 2])
        acc = _transport(w, al, rr, acc)
        if i < N:
            ax = _vec(pose, i, AXIS)
            wz = (ax[0] * qd[i], ax[1] * qd[i], ax[2] * qd[i])
            t1 = _cross(w, wz)
            al = (al[0] + t1[0], al[1] + t1[1], al[2] + t1[2])
            w = (w[0] + wz[0], w[1] + wz[1], w[2] + wz[2])
    for r in range(3):
        out[r] = acc[r]


@kernel
def tip_of_bodies(pose, pos, jac):
    """Tip position into ``pos`` and its translational Jacobian into ``jac`` from :func:`bodies`."""
    for r in range(3):
        pos[r] = pose[N, ORG + r]
    for i in range(N):
        d = (pos[0] - pose[i, ORG], pos[1] - pose[i, ORG + 1], pos[2] - pose[i, ORG + 2])
        t = _cross(_vec(pose, i, AXIS), d)
        for r in range(3):
            jac[r, i] = t[r]


@kernel
def tip_kinematics(rb, q, pos, jac):
    """Tip position (base frame) into ``pos`` and its 3x3 translational Jacobian into ``jac``."""
    pose = pose_array()
    bodies(rb, q, pose)
    tip_of_bodies(pose, pos, jac)


@kernel
def solve(a, rhs, out):
    """out = a^-1 rhs for a square ``a`` (Gaussian elimination with partial pivoting)."""
    n = rhs.shape[0]
    m = np.zeros((n, n + 1))
    for r in range(n):
        m[r, n] = rhs[r]
        for c in range(n):
            m[r, c] = a[r, c]
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(m[r, c]) > abs(m[piv, c]):
                piv = r
        if piv != c:
            for k in range(n + 1):
                m[c, k], m[piv, k] = m[piv, k], m[c, k]
        for r in range(c + 1, n):
            f = m[r, c] / m[c, c]
            for k in range(c, n + 1):
                m[r, k] -= f * m[c, k]
    for r in range(n - 1, -1, -1):
        s = m[r, n]
        for k in range(r + 1, n):
            s -= m[r, k] * out[k]
        out[r] = s / m[r, r]


@kernel
def solve_free(mass, rhs, free):
    """M^-1 rhs on the free joints (``free[j]`` != 0), 0 on the locked ones, as a tuple (``rhs``
    and ``free``: 3 values each): Cholesky of the 3x3 M whose locked rows and columns are
    replaced by the identity's (M is positive definite)."""
    f0, f1, f2 = free[0] != 0.0, free[1] != 0.0, free[2] != 0.0
    m00 = mass[0, 0] if f0 else 1.0
    m11 = mass[1, 1] if f1 else 1.0
    m22 = mass[2, 2] if f2 else 1.0
    m10 = mass[1, 0] if f0 and f1 else 0.0
    m20 = mass[2, 0] if f0 and f2 else 0.0
    m21 = mass[2, 1] if f1 and f2 else 0.0
    l00 = math.sqrt(m00)
    l10 = m10 / l00
    l20 = m20 / l00
    l11 = math.sqrt(m11 - l10 * l10)
    l21 = (m21 - l20 * l10) / l11
    l22 = math.sqrt(m22 - l20 * l20 - l21 * l21)
    y0 = (rhs[0] if f0 else 0.0) / l00  # L y = rhs, then L^T x = y
    y1 = ((rhs[1] if f1 else 0.0) - l10 * y0) / l11
    y2 = ((rhs[2] if f2 else 0.0) - l20 * y0 - l21 * y1) / l22
    x2 = y2 / l22
    x1 = (y1 - l21 * x2) / l11
    return (y0 - l10 * x1 - l20 * x2) / l00, x1, x2
