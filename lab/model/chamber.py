"""Chamber volumes and the adiabatic pressure dynamics, Eqs. (2)-(7) of MODEL.md §2.1."""

from __future__ import annotations

import numpy as np

from lab.jit import kernel
from lab.params import CylinderParams

#: Layout of a cylinder's coefficient array (the compiled core's form of :class:`CylinderParams`).
C_R, C_A, C_QA, C_QB, C_VA0, C_VB0, C_L, C_BORE = range(8)
C_SIZE = 8


def cylinder_coefficients(cyl: CylinderParams) -> np.ndarray:
    """r, A, q_A_end, q_B_end, V_a0, V_b0, L, bore of one cylinder (SI) as an array."""
    return np.array(
        [cyl.pulley_radius_m, cyl.area_m2, cyl.q_a_end_rad, cyl.q_b_end_rad, cyl.dead_volume_a_m3, cyl.dead_volume_b_m3,
         cyl.stroke_m, cyl.bore_m]
    )  # fmt: skip


def pulley_angle_rad(cyl: CylinderParams, q_rad: float) -> float:
    """theta = q - q_A_end: zero with the piston at the A end (MODEL.md §1.2)."""
    return q_rad - cyl.q_a_end_rad


@kernel
def volumes(c, q_rad):
    """(V_a, V_b) [m^3] of the cylinder array ``c`` (layout above) at ``q_rad`` (a float or an array)."""
    x = c[C_R] * (q_rad - c[C_QA])
    return c[C_A] * x + c[C_VA0], c[C_A] * (c[C_L] - x) + c[C_VB0]


def volumes_m3(cyl: CylinderParams, q_rad: float) -> tuple[float, float]:
    """(V_a, V_b) [m^3]: V_a = A r theta + V_a0 (2), V_b = A (L - r theta) + V_b0 (3)."""
    return volumes(cylinder_coefficients(cyl), q_rad if np.ndim(q_rad) else float(q_rad))


def volume_rate_a_m3_s(cyl: CylinderParams, qd_rad_s: float) -> float:
    """dV_a/dt = A r dtheta/dt = -dV_b/dt (3) [m^3/s]."""
    return cyl.area_m2 * cyl.pulley_radius_m * qd_rad_s


def pressure_rate_pa_s(k: float, v_m3: float, dv_m3_s: float, u_w: float, p_pa: float) -> float:
    """dP/dt = (k-1)/V u - k P dV/dt / V, Eqs. (6)-(7) written for either chamber [Pa/s].

    ``u_w`` is the enthalpy flow into the chamber plus any heat flow into the air [W].
    """
    return ((k - 1.0) * u_w - k * p_pa * dv_m3_s) / v_m3


def pressure_rates_pa_s(
    k: float, va_m3: float, vb_m3: float, dva_m3_s: float, ua_w: float, ub_w: float, pa_pa: float, pb_pa: float
) -> tuple[float, float]:
    """(dP_a/dt, dP_b/dt) of one cylinder, Eqs. (6)-(7), with dV_b/dt = -dV_a/dt [Pa/s]."""
    km1 = k - 1.0
    return (km1 * ua_w - k * pa_pa * dva_m3_s) / va_m3, (km1 * ub_w + k * pb_pa * dva_m3_s) / vb_m3
