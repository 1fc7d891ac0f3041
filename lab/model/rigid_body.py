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
def matvec(m, v, out):
    """out = m v for a 3x3 ``m`` (written out: small products compile and run faster than BLAS)."""
    for r in range(3):
        out[r] = m[r, 0] * v[0] + m[r, 1] * v[1] + m[r, 2] * v[2]


@kernel
def _transport(w, al, r, acc, out):
    """out = acc + al x r + w x (w x r): the acceleration of a point ``r`` further on the body."""
    c0 = w[1] * r[2] - w[2] * r[1]
    c1 = w[2] * r[0] - w[0] * r[2]
    c2 = w[0] * r[1] - w[1] * r[0]
    out0 = acc[0] + al[1] * r[2] - al[2] * r[1] + w[1] * c2 - w[2] * c1
    out1 = acc[1] + al[2] * r[0] - al[0] * r[2] + w[2] * c0 - w[0] * c2
    out2 = acc[2] + al[0] * r[1] - al[1] * r[0] + w[0] * c1 - w[1] * c0
    out[0], out[1], out[2] = out0, out1, out2


@kernel
def bodies(rb, q, rot, org, axis, com, inertia):
    """Base-frame pose of each joint frame: rotation ``rot[i]``, origin ``org[i]`` (``org[3]``: the
    tip), axis ``axis[i]``, centre-of-mass offset ``com[i]`` from the origin and the inertia
    about the centre of mass ``inertia[i]`` (Rodrigues' formula for each joint rotation)."""
    r_prev = np.eye(3)
    p_prev = np.zeros(3)
    rp = np.zeros((3, 3))
    rq = np.zeros((3, 3))
    tmp = np.zeros((3, 3))
    for i in range(N):
        b = i * BLOCK
        a0, a1, a2 = rb[b + 12], rb[b + 13], rb[b + 14]
        s, c = math.sin(q[i]), math.cos(q[i])
        v = 1.0 - c
        rq[0, 0], rq[0, 1], rq[0, 2] = c + a0 * a0 * v, a0 * a1 * v - a2 * s, a0 * a2 * v + a1 * s
        rq[1, 0], rq[1, 1], rq[1, 2] = a1 * a0 * v + a2 * s, c + a1 * a1 * v, a1 * a2 * v - a0 * s
        rq[2, 0], rq[2, 1], rq[2, 2] = a2 * a0 * v - a1 * s, a2 * a1 * v + a0 * s, c + a2 * a2 * v
        for r in range(3):
            org[i, r] = p_prev[r]
            for k in range(3):
                org[i, r] += r_prev[r, k] * rb[b + 9 + k]
                rp[r, k] = 0.0
                for m in range(3):
                    rp[r, k] += r_prev[r, m] * rb[b + 3 * m + k]
        for r in range(3):
            axis[i, r] = rp[r, 0] * a0 + rp[r, 1] * a1 + rp[r, 2] * a2
            for k in range(3):
                rot[i, r, k] = rp[r, 0] * rq[0, k] + rp[r, 1] * rq[1, k] + rp[r, 2] * rq[2, k]
        for r in range(3):
            com[i, r] = rot[i, r, 0] * rb[b + 16] + rot[i, r, 1] * rb[b + 17] + rot[i, r, 2] * rb[b + 18]
            for k in range(3):
                tmp[r, k] = rot[i, r, 0] * rb[b + 19 + k] + rot[i, r, 1] * rb[b + 22 + k] + rot[i, r, 2] * rb[b + 25 + k]
        for r in range(3):
            for k in range(3):
                inertia[i, r, k] = tmp[r, 0] * rot[i, k, 0] + tmp[r, 1] * rot[i, k, 1] + tmp[r, 2] * rot[i, k, 2]
        for r in range(3):
            p_prev[r] = org[i, r]
            for k in range(3):
                r_prev[r, k] = rot[i, r, k]
    for r in range(3):
        org[N, r] = p_prev[r] + r_prev[r, 0] * rb[TIP] + r_prev[r, 1] * rb[TIP + 1] + r_prev[r, 2] * rb[TIP + 2]


@kernel
def rnea(rb, org, axis, com, inertia, qd, qdd, gravity_on, tau):
    """tau = M qdd + C qd + G (times ``gravity_on``), the Newton-Euler recursion in base axes."""
    work = np.zeros((10 + 2 * N, 3))  # one allocation: the vectors below are its rows
    w, al, acc, t1, t2, t3, rr, wz = work[0], work[1], work[2], work[3], work[4], work[5], work[6], work[7]
    fn, nn, f, n = work[8], work[9], work[10 : 10 + N], work[10 + N : 10 + 2 * N]
    for r in range(3):
        acc[r] = -gravity_on * rb[TIP + 3 + r]  # the base accelerates against gravity
    for i in range(N):
        for r in range(3):
            rr[r] = org[i, r] - (org[i - 1, r] if i > 0 else 0.0)
            wz[r] = axis[i, r] * qd[i]
        _transport(w, al, rr, acc, acc)
        _cross(w, wz, t1)
        for r in range(3):
            al[r] += axis[i, r] * qdd[i] + t1[r]
            w[r] += wz[r]
        _transport(w, al, com[i], acc, t3)
        m = rb[i * BLOCK + 15]
        for r in range(3):
            f[i, r] = m * t3[r]
        matvec(inertia[i], w, t2)
        _cross(w, t2, t1)
        matvec(inertia[i], al, t3)
        for r in range(3):
            n[i, r] = t3[r] + t1[r]
    for i in range(N - 1, -1, -1):
        _cross(com[i], f[i], t1)
        if i < N - 1:
            for r in range(3):
                rr[r] = org[i + 1, r] - org[i, r]
            _cross(rr, fn, t2)
        else:
            t2[:] = 0.0
        for r in range(3):
            nn[r] += n[i, r] + t1[r] + t2[r]
            fn[r] += f[i, r]
        tau[i] = axis[i, 0] * nn[0] + axis[i, 1] * nn[1] + axis[i, 2] * nn[2]


@kernel
def body_arrays():
    """Empty arrays for :func:`bodies`: rot, org, axis, com, inertia."""
    return np.zeros((N, 3, 3)), np.zeros((N + 1, 3)), np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3, 3))


@kernel
def mass_of_bodies(rb, org, axis, com, inertia, mass):
    """M = sum over the bodies k of m_k J_vk^T J_vk + J_wk^T I_k J_wk into ``mass``, from the poses
    of :func:`bodies`: joint i moves body k's centre at a_i x (c_k - o_i) and turns it about a_i."""
    v = np.zeros((N, N, 3))  # v[k, i]: the velocity of body k's centre per unit rate of joint i <= k
    for k in range(N):
        for i in range(k + 1):
            d0 = org[k, 0] + com[k, 0] - org[i, 0]
            d1 = org[k, 1] + com[k, 1] - org[i, 1]
            d2 = org[k, 2] + com[k, 2] - org[i, 2]
            v[k, i, 0] = axis[i, 1] * d2 - axis[i, 2] * d1
            v[k, i, 1] = axis[i, 2] * d0 - axis[i, 0] * d2
            v[k, i, 2] = axis[i, 0] * d1 - axis[i, 1] * d0
    for i in range(N):
        for j in range(i, N):
            s = 0.0
            for k in range(j, N):
                s += rb[k * BLOCK + 15] * (v[k, i, 0] * v[k, j, 0] + v[k, i, 1] * v[k, j, 1] + v[k, i, 2] * v[k, j, 2])
                ik = inertia[k]
                for r in range(3):
                    s += axis[i, r] * (ik[r, 0] * axis[j, 0] + ik[r, 1] * axis[j, 1] + ik[r, 2] * axis[j, 2])
            mass[i, j] = s
            mass[j, i] = s


@kernel
def dynamics_of_bodies(rb, org, axis, com, inertia, qd, mass, bias):
    """M into ``mass`` and C qd + G into ``bias`` from the poses of :func:`bodies`."""
    mass_of_bodies(rb, org, axis, com, inertia, mass)
    rnea(rb, org, axis, com, inertia, qd, np.zeros(N), 1.0, bias)


@kernel
def dynamics_terms(rb, q, qd, mass, bias):
    """M(q) into ``mass`` (3x3) and C(q, qd) qd + G(q) into ``bias`` (3)."""
    rot, org, axis, com, inertia = body_arrays()
    bodies(rb, q, rot, org, axis, com, inertia)
    dynamics_of_bodies(rb, org, axis, com, inertia, qd, mass, bias)


@kernel
def coriolis_times(rb, q, qd, v, out):
    """C(q, qd) v with C in Christoffel form (Mdot - 2C skew-symmetric) into ``out``.

    The Christoffel symbols are symmetric in their last two indices, so C(q, qd) v is the
    symmetric bilinear form of the quadratic h(w) = C(q, w) w (Newton-Euler without gravity
    and acceleration): C(q, qd) v = (h(qd + v) - h(qd - v)) / 4 (polarization).
    """
    rot, org, axis, com, inertia = body_arrays()
    bodies(rb, q, rot, org, axis, com, inertia)
    coriolis_of_bodies(rb, org, axis, com, inertia, qd, v, out)


@kernel
def coriolis_of_bodies(rb, org, axis, com, inertia, qd, v, out):
    """:func:`coriolis_times` from the poses of :func:`bodies`."""
    zero, hp, hm, up, um = np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N)
    for j in range(N):
        up[j], um[j] = qd[j] + v[j], qd[j] - v[j]
    rnea(rb, org, axis, com, inertia, up, zero, 0.0, hp)
    rnea(rb, org, axis, com, inertia, um, zero, 0.0, hm)
    for j in range(N):
        out[j] = 0.25 * (hp[j] - hm[j])


@kernel
def gravity_torques(rb, q, out):
    """G(q) into ``out`` [N m]."""
    rot, org, axis, com, inertia = body_arrays()
    bodies(rb, q, rot, org, axis, com, inertia)
    zero = np.zeros(N)
    rnea(rb, org, axis, com, inertia, zero, zero, 1.0, out)


@kernel
def tip_bias_acceleration(rb, q, qd, out):
    """J'(q, qd) qd: the tip point's acceleration at qdd = 0, base axes [m/s^2]."""
    rot, org, axis, com, inertia = body_arrays()
    bodies(rb, q, rot, org, axis, com, inertia)
    w, al, acc = np.zeros(3), np.zeros(3), np.zeros(3)
    t1, rr, wz = np.zeros(3), np.zeros(3), np.zeros(3)
    for i in range(N + 1):
        for r in range(3):
            rr[r] = org[i, r] - (org[i - 1, r] if i > 0 else 0.0)
        _transport(w, al, rr, acc, acc)
        if i < N:
            for r in range(3):
                wz[r] = axis[i, r] * qd[i]
            _cross(w, wz, t1)
            for r in range(3):
                al[r] += t1[r]
                w[r] += wz[r]
    out[:] = acc


@kernel
def tip_of_bodies(org, axis, pos, jac):
    """Tip position into ``pos`` and its translational Jacobian into ``jac`` from :func:`bodies`."""
    t, d = np.zeros(3), np.zeros(3)
    for i in range(N):
        for r in range(3):
            pos[r] = org[N, r]
            d[r] = org[N, r] - org[i, r]
        _cross(axis[i], d, t)
        for r in range(3):
            jac[r, i] = t[r]


@kernel
def tip_kinematics(rb, q, pos, jac):
    """Tip position (base frame) into ``pos`` and its 3x3 translational Jacobian into ``jac``."""
    rot, org, axis, com, inertia = body_arrays()
    bodies(rb, q, rot, org, axis, com, inertia)
    tip_of_bodies(org, axis, pos, jac)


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
def solve_free(mass, rhs, free, out):
    """out = M^-1 rhs on the free joints (``free[j]`` = 1), 0 on the locked ones."""
    idx = np.zeros(N, np.int64)
    n = 0
    for j in range(N):
        out[j] = 0.0
        if free[j]:
            idx[n] = j
            n += 1
    a, b, x = np.zeros((n, n)), np.zeros(n), np.zeros(n)
    for r in range(n):
        b[r] = rhs[idx[r]]
        for c in range(n):
            a[r, c] = mass[idx[r], idx[c]]
    solve(a, b, x)
    for r in range(n):
        out[idx[r]] = x[r]
