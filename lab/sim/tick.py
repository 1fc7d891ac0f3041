"""The whole controller tick compiled (MODEL.md §8.2): sensors, control law, D/A, RK4, checks, log row.

:func:`advance` runs n ticks of each of several simulations without leaving the compiled core
(and without the GIL): at tick k (t_k = k T_c) the sensors read the plant (noise rows from the
block the Python side draws with the seeded generator, :class:`lab.sim.sensors.Sensors`), the control
law (:func:`lab.control.law.law_currents`) computes the currents, the D/A quantises them, the
plant is integrated over the tick with the current held, the state is checked and the tick's
log row (:data:`lab.sim.simulator.MEASURED_COLUMNS`, then the law's references) is written.
It stops early when the noise block is used up or something diverged; the caller
(:class:`lab.sim.simulator.CompiledSimulation`) draws more noise or raises.
"""

from __future__ import annotations

import numpy as np

from lab.control.law import OUTER_NOT_FINITE, law_currents
from lab.jit import kernel
from lab.model.valve import dac_quantise
from lab.sim import kernel as plant_kernel
from lab.sim.sensors import read_sensors

#: ``out`` of :func:`advance`: ticks done, status, next noise row, pressure warnings, problem, index
DONE, STATUS, NOISE_ROW, WARNINGS, PROBLEM, INDEX = range(6)
OUT_SIZE = 6
#: status: all ticks done, the noise block is used up, the outer law's torque or the current is
#: not finite (``bad`` holds it), the state left the physical range (``x`` holds it)
FINISHED, NEED_NOISE, OUTER_BAD, CURRENT_BAD, DIVERGED = range(5)
N_MEASURED = 17


@kernel
def supply_pa(t, x, P, EK, EO, EPO, EP, S, scratch):
    """The supply pressure at the valve inlets in state ``x`` (the supply hooks of the effects)."""
    plant_kernel.begin(t, x, P, S, scratch)
    plant_kernel.run_hooks(plant_kernel.HOOK[plant_kernel.SUPPLY], x, P, EK, EO, EPO, EP, S, scratch)
    return S[plant_kernel.S_PS]


@kernel
def advance(jobs):
    """The ticks of every job of ``jobs``, one after the other: a typed list of tuples
    ``(ctl, period, h, n_sub, x, P, RB, EK, EO, EPO, EP, S, enc_step, Z, noisy, dac, K, G, C, rbc,
    act, rows, states, out, bad)`` (:meth:`lab.sim.simulator.CompiledSimulation.job`), each up to
    ``n_ticks = ctl[0]`` ticks from tick ``tick0 = ctl[1]`` and state ``x`` (updated in place):
    rows and true states into ``rows``/``states``; ``out`` (OUT_SIZE ints) reports;
    ``out[NOISE_ROW]`` is the next row of ``Z`` on entry and on return. ``dac``: the D/A's step
    [mA] (3) then top code (3). One call steps many simulations: the GIL is given up and taken
    back once for all of them."""
    for job in jobs:
        ctl, period, h, n_sub, x, P, RB, EK, EO, EPO, EP, S = job[:12]
        enc_step, Z, noisy, dac, K, G, C, rbc, act, rows, states, out, bad = job[12:]
        n_ticks, tick0 = ctl[0], ctl[1]
        n_x = x.shape[0]
        scratch, y, W = np.zeros(n_x), np.zeros(n_x), plant_kernel.scratch(n_x)  # once a job: a tick allocates nothing
        q, pa, pb, f, f_env = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
        i_ctrl, i_cmd = np.zeros(3), np.zeros(3)
        n_ref = rows.shape[1] - N_MEASURED
        ref = np.zeros(max(n_ref, 1))
        zk = out[NOISE_ROW]
        out[STATUS] = FINISHED
        done = 0
        while done < n_ticks:
            if noisy and zk >= Z.shape[0]:
                out[STATUS] = NEED_NOISE
                break
            t = (tick0 + done) * period
            for m in range(n_x):
                states[done, m] = x[m]
            ps_true = supply_pa(t, x, P, EK, EO, EPO, EP, S, scratch)
            f_env[:] = 0.0
            if P[plant_kernel.TABLE] != 0.0:
                plant_kernel.table_force(P, RB, x[0:3], x[3:6], f)
                for r in range(3):
                    f_env[r] = -f[r]
            ps_m = read_sensors(x, ps_true, f_env, enc_step, Z[zk], noisy, q, pa, pb, f)
            if noisy:
                zk += 1
            if law_currents(K, G, C, rbc, act, t, q, pa, pb, ps_m, i_ctrl, ref) == OUTER_NOT_FINITE:
                for j in range(3):
                    bad[j] = ref[n_ref - 3 + j]
                out[STATUS] = OUTER_BAD
                break
            finite = True
            for j in range(3):
                finite = finite and np.isfinite(i_ctrl[j])
            if not finite:
                bad[:] = i_ctrl
                out[STATUS] = CURRENT_BAD
                break
            for j in range(3):
                i_cmd[j] = dac_quantise(dac[j], dac[3 + j], i_ctrl[j])
            y[:] = x
            plant_kernel.rk4_in(t, y, i_cmd, h, n_sub, P, RB, EK, EO, EPO, EP, S, W)
            warn, problem, index = plant_kernel.state_check(y, P)
            x[:] = y
            if problem != 0:
                out[STATUS], out[PROBLEM], out[INDEX] = DIVERGED, problem, index
                break
            out[WARNINGS] += warn
            row = rows[done]
            row[0] = t
            for j in range(3):
                row[1 + j], row[4 + j], row[7 + j], row[10 + j], row[14 + j] = q[j], pa[j], pb[j], i_cmd[j], f[j]
            row[13] = ps_m
            for r in range(n_ref):
                row[N_MEASURED + r] = ref[r]
            done += 1
        out[DONE], out[NOISE_ROW] = done, zk
