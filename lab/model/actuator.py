"""Torque from the pressure difference and its rate split into f and g, Eqs. (8)-(13)."""

from __future__ import annotations

import numpy as np

from lab.model.chamber import C_SIZE, cylinder_coefficients
from lab.model.valve import V_SIZE, valve_coefficients
from lab.params import CylinderParams, RobotParams

#: Per joint: the cylinder's array (lab.model.chamber layout) then the valve's (lab.model.valve).
C_VALVE = C_SIZE
JOINT = C_SIZE + V_SIZE


def actuator_coefficients(params: RobotParams) -> np.ndarray:
    """The three joints' cylinders and valves as one array (JOINT floats a joint)."""
    joints = zip(params.cylinders, params.valves)
    return np.concatenate([np.concatenate([cylinder_coefficients(c), valve_coefficients(v)]) for c, v in joints])


def torque_nm(cyl: CylinderParams, pa_pa: float, pb_pa: float) -> float:
    """tau = r A (P_a - P_b), Eq. (8): positive drives q positive [N m]."""
    return cyl.pulley_radius_m * cyl.area_m2 * (pa_pa - pb_pa)


def kappa_m3(cyl: CylinderParams, k: float) -> float:
    """(k-1) r A, the gain from volume-normalised flow to torque rate in (9) [m^3]."""
    return (k - 1.0) * cyl.pulley_radius_m * cyl.area_m2


def air_stiffness_nm_per_rad(cyl: CylinderParams, k: float, va_m3: float, vb_m3: float, pa_pa: float, pb_pa: float) -> float:
    """k_air = k r^2 A^2 (P_a/V_a + P_b/V_b), the pneumatic spring [N m/rad] (MODEL.md §3)."""
    ra = cyl.pulley_radius_m * cyl.area_m2
    return k * ra * ra * (pa_pa / va_m3 + pb_pa / vb_m3)


def motion_term_f(
    cyl: CylinderParams, k: float, va_m3: float, vb_m3: float, qd_rad_s: float, pa_pa: float, pb_pa: float
) -> float:
    """f = -k r^2 A^2 qd (P_a/V_a + P_b/V_b), Eq. (12) [N m/s]."""
    if qd_rad_s == 0.0:
        return 0.0
    return -air_stiffness_nm_per_rad(cyl, k, va_m3, vb_m3, pa_pa, pb_pa) * qd_rad_s


def valve_term_g(cyl: CylinderParams, k: float, va_m3: float, vb_m3: float, ua_w: float, ub_w: float) -> float:
    """g = (k-1) r A (u_a/V_a - u_b/V_b), Eq. (11) [N m/s]."""
    return kappa_m3(cyl, k) * (ua_w / va_m3 - ub_w / vb_m3)
