"""Rigid-body model of the pneumatic 3R arm, through Pinocchio.

The left-hand side of MODEL.md Eq. (27),

    M(q) qdd + C(q, qd) qd + G(q) = tau - tau_f(qd) + J^T F_ext,

computed from ``robot_description/pneumatic_3r.urdf`` (the numbers of ROBOT_SPEC.md). The
closed form of MODEL.md 1.5 is reproduced to rounding (tests/test_arm.py). The tool (0.5 kg
point mass at the tip) is part of the URDF, so M, C and G here include it; ``tip_mass_extra_kg``
adds a further point mass at the tip (a payload; -0.5 gives the bare arm, whose values are the
"typical values" quoted in MODEL.md 1.5: those were computed without the tool).

All quantities are SI; q, qd, tau are length-3 sequences or arrays; results are numpy arrays
(copies, safe to keep). One ``pinocchio.Data`` is reused, so an ``ArmModel`` is not
thread-safe.
"""

from __future__ import annotations

from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin

from lab import ROBOT_DESCRIPTION_DIR
from lab.errors import ParameterError
from lab.model.rigid_body import rigid_body_coefficients

DEFAULT_URDF = ROBOT_DESCRIPTION_DIR / "pneumatic_3r.urdf"

JOINT_NAMES = ("joint1", "joint2", "joint3")
TIP_FRAME = "tip"
TOOL_LINK = "tool"

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _link_mass(xml: str, link_name: str) -> float:
    """Mass of one URDF link (0 if the link or its inertial is absent)."""
    for link in ElementTree.fromstring(xml).iter("link"):
        if link.get("name") == link_name:
            mass = link.find("inertial/mass")
            return 0.0 if mass is None else float(mass.get("value"))
    return 0.0


class ArmModel:
    """M, C, G, forward dynamics, tip kinematics and energies of the arm (MODEL.md Eq. (27))."""

    def __init__(
        self,
        urdf_path: Path = DEFAULT_URDF,
        gravity_m_s2: float = 9.81,
        tip_mass_extra_kg: float = 0.0,
    ) -> None:
        path = Path(urdf_path)
        if not path.is_file():
            raise ParameterError(f"URDF not found: {path}")
        try:
            xml = path.read_text()
            model = pin.buildModelFromXML(xml)
            tool_mass = _link_mass(xml, TOOL_LINK)
        except Exception as exc:  # pinocchio raises plain RuntimeError / ValueError
            raise ParameterError(f"URDF {path} could not be loaded: {exc}") from exc

        names = tuple(model.names[1:])
        if names != JOINT_NAMES or model.nq != 3 or model.nv != 3:
            raise ParameterError(f"URDF {path}: expected revolute joints {JOINT_NAMES}, found {names}")
        if not model.existFrame(TIP_FRAME):
            raise ParameterError(f"URDF {path}: no frame '{TIP_FRAME}'")

        self._tip_id = model.getFrameId(TIP_FRAME)
        tip_frame = model.frames[self._tip_id]
        if tip_frame.parentJoint != 3:
            raise ParameterError(f"URDF {path}: frame '{TIP_FRAME}' is not on joint3")

        extra = float(tip_mass_extra_kg)
        if not np.isfinite(extra) or tool_mass + extra < 0.0:
            raise ParameterError(
                f"tip_mass_extra_kg = {tip_mass_extra_kg}: the tip mass (tool {tool_mass} kg + extra) must be >= 0"
            )
        if extra != 0.0:
            point = pin.Inertia(extra, tip_frame.placement.translation.copy(), np.zeros((3, 3)))
            model.inertias[3] = model.inertias[3] + point

        g = float(gravity_m_s2)
        model.gravity.linear = np.array([0.0, 0.0, -g])

        self.urdf_path = path
        self.gravity_m_s2 = g
        self.tip_mass_kg = tool_mass + extra
        self.model = model
        self.data = model.createData()
        self.nq: int = model.nq
        self.q_lower_rad: np.ndarray = model.lowerPositionLimit.copy()
        self.q_upper_rad: np.ndarray = model.upperPositionLimit.copy()
        self.effort_nm: np.ndarray = model.effortLimit.copy()
        self.velocity_rad_s: np.ndarray = model.velocityLimit.copy()
        self._zero = np.zeros(model.nv)
        #: the compiled core's form of this rigid body (lab.model.rigid_body), read from the model once
        self.coefficients: np.ndarray = rigid_body_coefficients(model, self._tip_id)
        self._iu = np.triu_indices(model.nv, 1)

    # ------------------------------------------------------------------ dynamics
    def mass_matrix(self, q) -> np.ndarray:
        """M(q), symmetric positive definite [kg m^2]."""
        m = pin.crba(self.model, self.data, np.asarray(q, dtype=float)).copy()
        m.T[self._iu] = m[self._iu]
        return m

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """C(q, qd) in Christoffel form (Mdot - 2C skew-symmetric) [N m s]."""
        return pin.computeCoriolisMatrix(
            self.model,
            self.data,
            np.asarray(q, dtype=float),
            np.asarray(qd, dtype=float),
        ).copy()

    def gravity(self, q) -> np.ndarray:
        """G(q) [N m]."""
        return pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, dtype=float)).copy()

    def nonlinear_effects(self, q, qd) -> np.ndarray:
        """C(q, qd) qd + G(q) [N m]."""
        return pin.nonLinearEffects(
            self.model,
            self.data,
            np.asarray(q, dtype=float),
            np.asarray(qd, dtype=float),
        ).copy()

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """qdd = M^-1 (tau - C qd - G) [rad/s^2] (articulated-body algorithm)."""
        return pin.aba(
            self.model,
            self.data,
            np.asarray(q, dtype=float),
            np.asarray(qd, dtype=float),
            np.asarray(tau, dtype=float),
        ).copy()

    # ------------------------------------------------------------------ tip kinematics
    def tip_position(self, q) -> np.ndarray:
        """Position of frame 'tip' in the base frame [m]."""
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return pin.updateFramePlacement(self.model, self.data, self._tip_id).translation.copy()

    def tip_jacobian(self, q) -> np.ndarray:
        """3x3 translational Jacobian of 'tip' (xdot = J qd), base-frame axes [m/rad]."""
        jac = pin.computeFrameJacobian(self.model, self.data, np.asarray(q, dtype=float), self._tip_id, _LWA)
        return jac[:3, :].copy()

    def tip_jacobian_dot_qd(self, q, qd) -> np.ndarray:
        """Jdot qd: the tip-point acceleration at qdd = 0 (classical, base-frame axes) [m/s^2]."""
        pin.forwardKinematics(
            self.model,
            self.data,
            np.asarray(q, dtype=float),
            np.asarray(qd, dtype=float),
            self._zero,
        )
        return pin.getFrameClassicalAcceleration(self.model, self.data, self._tip_id, _LWA).linear.copy()

    # ------------------------------------------------------------------ energies
    def tip_inverse_kinematics(self, x_m, q_guess, tol_m: float = 1e-12, max_iter: int = 50) -> np.ndarray:
        """Joint angles placing the tip at ``x_m`` (base frame), by Newton from ``q_guess``.

        The branch (elbow up or down) is the one ``q_guess`` lies on. Raises ``ValueError``
        naming the point when it is out of reach or the Jacobian is singular on the way.
        """
        x = np.asarray(x_m, dtype=float)
        q = np.asarray(q_guess, dtype=float).copy()
        for _ in range(max_iter):
            err = x - self.tip_position(q)
            if float(np.linalg.norm(err)) < tol_m:
                return q
            jac = self.tip_jacobian(q)
            if abs(np.linalg.det(jac)) < 1e-9:
                break
            q += np.linalg.solve(jac, err)
        raise ValueError(f"tip position {x.tolist()} m: no inverse kinematics near q = {np.asarray(q_guess).tolist()} rad")

    def kinetic_energy(self, q, qd) -> float:
        """0.5 qd^T M(q) qd [J]."""
        return float(
            pin.computeKineticEnergy(
                self.model,
                self.data,
                np.asarray(q, dtype=float),
                np.asarray(qd, dtype=float),
            )
        )

    def potential_energy(self, q) -> float:
        """Gravity potential of the moving bodies (turret, links 2-3, tool, payload) [J]; zero at base z = 0."""
        return float(pin.computePotentialEnergy(self.model, self.data, np.asarray(q, dtype=float)))
