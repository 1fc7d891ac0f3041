"""The compiled plant: one derivative of the whole model and the RK4 steps over a tick.

Everything here runs on flat float arrays (``lab.jit.kernel``: numba, no GIL, cached):

- ``P``: the plant coefficients (per joint: cylinder then valve; then air, supply band,
  driver limit, end stops, free joints, table), built once by :func:`plant_coefficients`;
- ``RB``: the rigid body's coefficients (:mod:`lab.model.rigid_body`, from the URDF);
- the effects as a table: kind, state offset and parameter offset per effect (``EK``,
  ``EO``, ``EPO``) and their parameters ``EP`` (each effect's ``pack``), in hook order;
- ``S``: the signals of one evaluation (:data:`S_SIZE` floats; the layout of
  :mod:`lab.sim.signals`, which the effects' compiled hooks read too).

The derivative runs in stages (begin, supply hooks, driver limit, current hooks, valve flows,
flow hooks, pressure rates, torques, torque hooks, motion). :func:`derivative` chains them with
every effect compiled; a plant with an effect written in Python chains the same stages from
Python with its hooks in between (slowly, see ``lab.sim.plant``).

The derivative runs four times an RK4 step, so it allocates nothing and calls little: its
scratch arrays (:func:`scratch`) are made once a run (:func:`rk4_in`, the compiled tick), and
it calls an effect's hook only where the effect implements it (:data:`HOOK_BITS`). Each array
(or view) handed to a compiled function that is not inlined costs a reference count up and
down (atomic operations, about 10 ns the pair, more than most stages' arithmetic), so the hot
path passes tuples of floats where it can.
"""

from __future__ import annotations

import math

import numpy as np

from lab.jit import kernel
from lab.model.actuator import C_VALVE, JOINT, actuator_coefficients
from lab.model.chamber import C_A, C_QA, C_QB, C_R, volumes
from lab.model.rigid_body import POSE, bodies, mass_of_bodies, rnea, solve_free, tip_kinematics, tip_of_bodies
from lab.model.valve import PLANT_EXTENSION, V_SIZE, flows_w
from lab.sim.effects import (
    EFFECTS,
    delay,
    flow_saturation,
    friction,
    heat_transfer,
    leakage,
    supply_pressure_drop,
    valve_dynamics,
)
from lab.sim.signals import (  # noqa: F401  (the layout, for the core's users)
    CURRENT,
    FLOWS,
    HOOK_NAMES,
    S_ICMD,
    S_IV,
    S_PA,
    S_PB,
    S_PS,
    S_Q,
    S_QD,
    S_SIZE,
    S_T,
    S_TAIR,
    S_TEXT,
    S_UA,
    S_UB,
    S_VA,
    S_VB,
    SUPPLY,
    TORQUES,
)  # fmt: skip

N = 3
# --- the plant coefficients P -------------------------------------------------------------
G0 = N * JOINT  #: per joint first: the cylinder's and the valve's arrays (lab.model.actuator)
K, P_ATM, CP, T_S, R_GAS, PS, LO, HI, I_LIM, STOP_K, STOP_C, FREE = (G0 + i for i in range(12))
N_FREE, TABLE, T_Z, T_K, T_C, T_MU, T_SLIP = (FREE + 3 + i for i in range(7))
Q_LO = T_SLIP + 1  #: joint angles at which a chamber's volume reaches zero (3, then 3)
Q_HI = Q_LO + 3
P_SIZE = Q_HI + 3
# --- effect kinds: the compiled hooks of lab/sim/effects/ the core lists ---------------------
PYTHON, DELAY, VALVE_DYNAMICS, FLOW_SATURATION, FRICTION, LEAKAGE, HEAT_TRANSFER, SUPPLY_DROP = range(-1, 7)


@kernel
def begin(t, x, P, S, dx):
    """Copy the base states into S, the nominal supply, zero flows, torques and dx."""
    S[:] = 0.0
    S[S_T] = t
    for n in range(12):
        S[S_Q + n] = x[n]
    S[S_PS] = P[PS]
    dx[:] = 0.0


@kernel
def driver_limit(P, i_cmd, S):
    """The held command through the driver's saturation; the valve current starts equal to it."""
    lim = P[I_LIM]
    for j in range(N):
        i = i_cmd[j]
        S[S_ICMD + j] = lim if i > lim else (-lim if i < -lim else i)
        S[S_IV + j] = S[S_ICMD + j]


@kernel
def valve_flows(P, S):
    """Chamber volumes (2)-(3) and the valve flows (15)-(16) on the (clamped) band of S's supply."""
    ps = S[S_PS]
    if ps == P[PS]:
        lo, hi = P[LO], P[HI]
    else:
        ext = PLANT_EXTENSION * (ps - P[P_ATM])
        lo, hi = P[P_ATM] - ext, ps + ext
    for j in range(N):
        b = j * JOINT
        S[S_VA + j], S[S_VB + j] = volumes(P[b : b + C_VALVE], S[S_Q + j])
        v = P[b + C_VALVE : b + C_VALVE + V_SIZE]
        S[S_UA + j], S[S_UB + j] = flows_w(v, S[S_IV + j], S[S_PA + j], S[S_PB + j], ps, lo, hi)


@kernel
def pressure_rates(P, S, dx):
    """dP_a/dt, dP_b/dt of Eqs. (6)-(7) with dV_b/dt = -dV_a/dt."""
    k = P[K]
    for j in range(N):
        b = j * JOINT
        dva = P[b + C_A] * P[b + C_R] * S[S_QD + j]
        dx[6 + j] = ((k - 1.0) * S[S_UA + j] - k * S[S_PA + j] * dva) / S[S_VA + j]
        dx[9 + j] = ((k - 1.0) * S[S_UB + j] + k * S[S_PB + j] * dva) / S[S_VB + j]


@kernel
def joint_torques(P, S):
    """tau_air = r A (P_a - P_b), Eq. (8), and the pistons' end stops (free joints only)."""
    for j in range(N):
        b = j * JOINT
        r = P[b + C_R]
        S[S_TAIR + j] = r * P[b + C_A] * (S[S_PA + j] - S[S_PB + j])
        q = S[S_Q + j]
        pen = 0.0
        if q < P[b + C_QA]:
            pen = q - P[b + C_QA]
        elif q > P[b + C_QB]:
            pen = q - P[b + C_QB]
        if pen != 0.0 and P[N_FREE] > 0:
            S[S_TEXT + j] = -r * r * (P[STOP_K] * pen + P[STOP_C] * S[S_QD + j])


@kernel
def contact_force(plane_z, k_e, c_e, mu, slip_v, pos, v, f):
    """Force of a table (plane z, spring k_e, damper c_e, smoothed Coulomb mu) on a tip at ``pos``
    moving at ``v`` [N], base frame; zero out of contact."""
    f[:] = 0.0
    depth = plane_z - pos[2]
    if depth <= 0.0:
        return
    fn = k_e * depth - c_e * v[2]
    if fn <= 0.0:
        return
    speed = math.hypot(v[0], v[1])
    f[2] = fn
    if speed > 0.0:
        ft = mu * fn * math.tanh(speed / slip_v) / speed
        f[0], f[1] = -ft * v[0], -ft * v[1]


@kernel
def _table_force_of(P, pos, jac, qd, f):
    v = (
        jac[0, 0] * qd[0] + jac[0, 1] * qd[1] + jac[0, 2] * qd[2],
        jac[1, 0] * qd[0] + jac[1, 1] * qd[1] + jac[1, 2] * qd[2],
        jac[2, 0] * qd[0] + jac[2, 1] * qd[1] + jac[2, 2] * qd[2],
    )
    contact_force(P[T_Z], P[T_K], P[T_C], P[T_MU], P[T_SLIP], pos, v, f)


@kernel
def table_force(P, RB, q, qd, f):
    """Force of the plant's table on the tip [N], base frame (zero with no table)."""
    f[:] = 0.0
    if P[TABLE] == 0.0:
        return
    pos, jac = np.zeros(3), np.zeros((3, 3))
    tip_kinematics(RB, q, pos, jac)
    _table_force_of(P, pos, jac, qd, f)


#: rows of the scratch's vectors (:func:`scratch`): zero stays zero
V_BIAS, V_F, V_POS, V_ZERO = range(4)


@kernel
def scratch(n_x):
    """The scratch arrays of :func:`derivative_in` and :func:`rk4_in` for ``n_x`` states: the RK4
    stages (5 x n_x: k1..k4, z), the bodies' poses (lab.model.rigid_body), the mass matrix and
    the tip Jacobian (2 x 3 x 3), the motion's vectors (V_BIAS..V_ZERO)."""
    return np.zeros((5, n_x)), np.zeros((N + 1, POSE)), np.zeros((2, 3, 3)), np.zeros((4, 3))


@kernel
def motion(P, RB, S, dx):
    """q'' of the free joints from (27) with the table's force through J^T; q' = qd."""
    motion_in(P, RB, S, dx, scratch(0))


@kernel
def motion_in(P, RB, S, dx, W):
    """:func:`motion` with the scratch ``W`` of :func:`scratch` (the joint torques as tuples:
    every array view made here costs a reference count up and down)."""
    if P[N_FREE] == 0:
        return
    pose, mass, vecs = W[1], W[2][0], W[3]
    q, qd = S[S_Q : S_Q + 3], S[S_QD : S_QD + 3]
    tau = (S[S_TAIR] + S[S_TEXT], S[S_TAIR + 1] + S[S_TEXT + 1], S[S_TAIR + 2] + S[S_TEXT + 2])
    bodies(RB, q, pose)  # once: the table and the dynamics share the poses
    if P[TABLE] != 0.0:
        pos, f, jac = vecs[V_POS], vecs[V_F], W[2][1]
        tip_of_bodies(pose, pos, jac)
        _table_force_of(P, pos, jac, qd, f)
        tau = (
            tau[0] + (jac[0, 0] * f[0] + jac[1, 0] * f[1] + jac[2, 0] * f[2]),
            tau[1] + (jac[0, 1] * f[0] + jac[1, 1] * f[1] + jac[2, 1] * f[2]),
            tau[2] + (jac[0, 2] * f[0] + jac[1, 2] * f[1] + jac[2, 2] * f[2]),
        )
    bias = vecs[V_BIAS]
    mass_of_bodies(RB, pose, mass)
    rnea(RB, pose, qd, vecs[V_ZERO], 1.0, bias)
    free = (P[FREE], P[FREE + 1], P[FREE + 2])
    qdd = solve_free(mass, (tau[0] - bias[0], tau[1] - bias[1], tau[2] - bias[2]), free)
    for j in range(N):
        if free[j]:
            dx[j] = qd[j]
            dx[3 + j] = qdd[j]


# --- the effects ----------------------------------------------------------------------------


#: the listed hooks in the order of their kinds (DELAY first)
LISTED = (
    delay.delay_hook, valve_dynamics.spool_hook, flow_saturation.saturation_hook, friction.friction_hook,
    leakage.leak_hook, heat_transfer.heat_hook, supply_pressure_drop.supply_hook,
)  # fmt: skip


def kind_of(effect) -> int:
    """The kind of an effect whose compiled hook :func:`effect_hook` lists, else :data:`PYTHON`
    (the plant then runs its hooks between the compiled stages, from Python)."""
    return _kind_of_class(type(effect))


def _kind_of_class(cls) -> int:
    hook = getattr(cls, "compiled_hook", None)
    return next((k for k, f in enumerate(LISTED) if f is hook), PYTHON)


def _hook_bits() -> np.ndarray:
    bits = np.zeros(len(LISTED), np.int64)
    for cls in EFFECTS.values():
        kind = _kind_of_class(cls)
        if kind != PYTHON:
            for name in getattr(cls, "hooks", ()):
                bits[kind] |= 1 << HOOK_NAMES.index(name)
    return bits


#: HOOK_BITS[kind]: bit h set where the listed effects of that kind implement hook h (their
#: ``hooks``, the only ones the plant's Python stages call): the core calls no others.
HOOK_BITS = _hook_bits()


@kernel
def effect_hook(hook, kind, x, off, EP, po, P, S, dx):
    """One effect's ``hook``: its states are ``x[off:]``, rates ``dx[off:]``, parameters ``EP[po:]``.

    Each effect's file (lab/sim/effects/) holds its compiled hook and the layout of its
    parameters (``pack``); this listing dispatches to them by kind. numba compiles the calls
    in, so a listed effect runs at the core's speed; an unlisted one still runs (see
    :func:`kind_of`). A new compiled effect joins the listing with one line here and in
    :data:`LISTED`.
    """
    if kind == DELAY:
        delay.delay_hook(hook, x, off, EP, po, P, S, dx)
    elif kind == VALVE_DYNAMICS:
        valve_dynamics.spool_hook(hook, x, off, EP, po, P, S, dx)
    elif kind == FLOW_SATURATION:
        flow_saturation.saturation_hook(hook, x, off, EP, po, P, S, dx)
    elif kind == FRICTION:
        friction.friction_hook(hook, x, off, EP, po, P, S, dx)
    elif kind == LEAKAGE:
        leakage.leak_hook(hook, x, off, EP, po, P, S, dx)
    elif kind == HEAT_TRANSFER:
        heat_transfer.heat_hook(hook, x, off, EP, po, P, S, dx)
    elif kind == SUPPLY_DROP:
        supply_pressure_drop.supply_hook(hook, x, off, EP, po, P, S, dx)


#: The hooks as values read from an array: numba compiles a function called with a constant
#: argument once per constant, so ``run_hooks(SUPPLY, ...)`` would compile the effects' hooks
#: five times over; ``run_hooks(HOOK[SUPPLY], ...)`` compiles them once.
HOOK = np.arange(len(HOOK_NAMES), dtype=np.int64)


@kernel
def implements(kind, hook):
    """Whether the listed effect ``kind`` has ``hook`` (:data:`HOOK_BITS`)."""
    return kind >= 0 and (HOOK_BITS[kind] >> hook) & 1 != 0


@kernel
def run_hooks(hook, x, P, EK, EO, EPO, EP, S, dx):
    for e in range(EK.shape[0]):
        if implements(EK[e], hook):
            effect_hook(hook, EK[e], x, EO[e], EP, EPO[e], P, S, dx)


@kernel
def derivative(t, x, i_cmd, P, RB, EK, EO, EPO, EP, S, dx):
    """dx/dt of the whole plant at ``t`` with the held command ``i_cmd`` [mA] (every effect compiled)."""
    derivative_in(t, x, i_cmd, P, RB, EK, EO, EPO, EP, S, dx, scratch(0))


@kernel
def derivative_in(t, x, i_cmd, P, RB, EK, EO, EPO, EP, S, dx, W):
    """:func:`derivative` with the scratch ``W`` of :func:`scratch`: each stage, then the hooks
    of the effects that implement it (in the loop, not through :func:`run_hooks`: a call less)."""
    begin(t, x, P, S, dx)
    for hook in range(len(HOOK_NAMES)):  # SUPPLY, CURRENT, FLOWS, TORQUES
        if hook == CURRENT:
            driver_limit(P, i_cmd, S)
        elif hook == FLOWS:
            valve_flows(P, S)
        elif hook == TORQUES:
            pressure_rates(P, S, dx)
            joint_torques(P, S)
        for e in range(EK.shape[0]):
            if implements(EK[e], hook):
                effect_hook(hook, EK[e], x, EO[e], EP, EPO[e], P, S, dx)
    motion_in(P, RB, S, dx, W)


@kernel
def rk4(t, x, i_cmd, h, n_sub, P, RB, EK, EO, EPO, EP, S):
    """``n_sub`` classical RK4 steps of ``h`` [s] with the current held (ZOH, §8.2); a new state."""
    y = x.copy()
    rk4_in(t, y, i_cmd, h, n_sub, P, RB, EK, EO, EPO, EP, S, scratch(x.shape[0]))
    return y


@kernel
def rk4_in(t, y, i_cmd, h, n_sub, P, RB, EK, EO, EPO, EP, S, W):
    """:func:`rk4` on ``y`` in place, with the scratch ``W`` of :func:`scratch` (made once a run)."""
    n = y.shape[0]
    k1, k2, k3, k4, z = W[0][0], W[0][1], W[0][2], W[0][3], W[0][4]
    hh, h6 = 0.5 * h, h / 6.0
    for _ in range(n_sub):
        derivative_in(t, y, i_cmd, P, RB, EK, EO, EPO, EP, S, k1, W)
        for m in range(n):
            z[m] = y[m] + hh * k1[m]
        derivative_in(t + hh, z, i_cmd, P, RB, EK, EO, EPO, EP, S, k2, W)
        for m in range(n):
            z[m] = y[m] + hh * k2[m]
        derivative_in(t + hh, z, i_cmd, P, RB, EK, EO, EPO, EP, S, k3, W)
        for m in range(n):
            z[m] = y[m] + h * k3[m]
        derivative_in(t + h, z, i_cmd, P, RB, EK, EO, EPO, EP, S, k4, W)
        for m in range(n):
            y[m] += h6 * (k1[m] + 2.0 * (k2[m] + k3[m]) + k4[m])
        t += h


@kernel
def state_check(x, P):
    """(warnings, problem, index) of a state: pressures more than 2 % outside [P_atm, P_s] are
    warnings; problem 1 non-finite x[index], 2 pressure far outside, 3 absurd velocity of joint
    ``index``, 4 chamber crushed by joint ``index``, else 0."""
    for n in range(x.shape[0]):
        if not math.isfinite(x[n]):
            return 0, 1, n
    warn = 0
    for n in range(6, 12):
        v = x[n]
        if v < 0.25 * P[P_ATM] or v > 1.5 * P[PS]:
            return warn, 2, n
        if v < 0.98 * P[P_ATM] or v > 1.02 * P[PS]:
            warn += 1
    for j in range(N):
        if abs(x[3 + j]) > 100.0:
            return warn, 3, j
        if not P[Q_LO + j] < x[j] < P[Q_HI + j]:
            return warn, 4, j
    return warn, 0, 0


def plant_coefficients(
    params,
    p_supply_pa: float | None = None,
    current_limit_ma: float | None = None,
    end_stop_n_m: float = 0.0,
    end_stop_n_s_m: float = 0.0,
    free: tuple[int, ...] = (),
    table=None,
) -> np.ndarray:
    """The array P of a plant: ``params`` (lab.params.RobotParams), the regulated supply (None: the
    nominal one), the driver limit (None: none), end stops, the free joints (0-based), a table
    (lab.sim.plant.TableContact or None)."""
    air = params.air
    ps = air.p_supply_pa if p_supply_pa is None else p_supply_pa
    out = np.zeros(P_SIZE)
    out[:G0] = actuator_coefficients(params)
    for j, c in enumerate(params.cylinders):
        out[Q_LO + j] = c.q_a_end_rad - c.dead_volume_a_m3 / (c.area_m2 * c.pulley_radius_m)
        out[Q_HI + j] = c.q_b_end_rad + c.dead_volume_b_m3 / (c.area_m2 * c.pulley_radius_m)
    ext = PLANT_EXTENSION * (ps - air.p_atm_pa)
    out[K], out[P_ATM], out[CP] = air.k, air.p_atm_pa, air.cp_j_per_kg_k
    out[T_S], out[R_GAS] = air.t_supply_k, air.r_gas_j_per_kg_k
    out[PS], out[LO], out[HI] = ps, air.p_atm_pa - ext, ps + ext
    out[I_LIM] = math.inf if current_limit_ma is None else current_limit_ma
    out[STOP_K], out[STOP_C] = end_stop_n_m, end_stop_n_s_m
    for j in free:
        out[FREE + j] = 1.0
    out[N_FREE] = len(free)
    if table is not None:
        out[TABLE] = 1.0
        out[T_Z], out[T_K], out[T_C] = table.plane_z_m, table.stiffness_n_m, table.damping_n_s_m
        out[T_MU], out[T_SLIP] = table.friction_coeff, table.slip_smoothing_m_s
    return out


def base_coefficients(params) -> np.ndarray:
    """P of ``params`` (nominal supply, no options), for an effect's hooks run on their own."""
    if params is None:
        from lab.params import load_params

        params = load_params()
    return plant_coefficients(params)
