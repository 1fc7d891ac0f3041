"""The seal friction law of MODEL.md §7.1 (compiled; the plant's friction effect and the fits to
measured seals use this one function)."""

from __future__ import annotations

import numpy as np

from lab.jit import kernel


@kernel
def stribeck_friction(v, coulomb, static, stribeck_v, viscous, smoothing_v, load_coeff=0.0, load=0.0):
    """The seal law of MODEL.md §7.1, in any consistent units (force/velocity or torque/rate):

    F = [F_C + mu_L |load| + (F_S - F_C) exp(-(v/v_s)^2)] tanh(v/v_eps) + b v,

    opposing ``v``; ``load`` is the pressure force A (P_a - P_b) (or the pneumatic torque) and
    ``mu_L`` the load-dependent part (cable hysteresis, seal squeeze rising with pressure).
    Compiled; works on floats and numpy arrays alike (the plant's hook and the fits to measured
    seals use this one function).
    """
    x = v / stribeck_v
    return (coulomb + load_coeff * np.abs(load) + (static - coulomb) * np.exp(-x * x)) * np.tanh(v / smoothing_v) + viscous * v
