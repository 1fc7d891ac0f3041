"""The signals of one evaluation of the plant's derivative, as the compiled core holds them.

``S`` is a flat float array: the time, the supply pressure, then the arrays of
:data:`SIGNAL_ARRAYS`, three floats (one per joint) each (:class:`lab.sim.effects.base.Signals`
is the same layout as Python lists). The hooks an effect may implement are numbered
:data:`SUPPLY` .. :data:`TORQUES`, in the order the derivative calls them. The plant
(:mod:`lab.sim.kernel`) and every effect's compiled hook (:mod:`lab.sim.effects`) read this
one layout.
"""

from __future__ import annotations

#: the per-joint arrays of S after (t, ps), in order
SIGNAL_ARRAYS = ("q", "qd", "pa", "pb", "i_cmd", "i_valve", "va", "vb", "u_a", "u_b", "tau_air", "tau_ext")
S_T, S_PS, S_Q, S_QD, S_PA, S_PB, S_ICMD, S_IV, S_VA, S_VB, S_UA, S_UB, S_TAIR, S_TEXT = (
    0, 1, 2, 5, 8, 11, 14, 17, 20, 23, 26, 29, 32, 35,
)  # fmt: skip
S_SIZE = 2 + 3 * len(SIGNAL_ARRAYS)
SUPPLY, CURRENT, FLOWS, TORQUES = range(4)
HOOK_NAMES = ("supply", "current", "flows", "torques")
