"""The rigid-body and tip-force levels: pressure torque against the inverse dynamics, Eq. (27).

From measured signals only, at every sample of the joints that move (locked joints are left
out: the lock's reaction torque is not measured):

    e = r A (P_a - P_b) - [M(q) qdd + C(q, qd) qd + G(q)] - J^T f              [N m]

with q, qd, qdd cubic Savitzky-Golay estimates from the encoders, the pressures smoothed by
the same filter, and f the force the tip exerts on the environment (LOG_FORMAT.md's fx, fy,
fz) when the run is in contact; without a force sensor a run with a ``contact`` plane has no
rigid-body level. The tip-force level maps the same error to the tip, the pressure-based
estimate of MODEL.md §5.6 minus the sensor: e_F = J^-T e [N], on the samples in contact.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from lab import jit
from lab.diagnosis.data import RunData, noise_std, savgol
from lab.model.arm import ArmModel
from lab.params import RobotParams

WINDOW_S = 0.06  #: cubic Savitzky-Golay window of angles, torques and forces [s]
EDGE_S = 0.05  #: samples this close to either end of a run are left out [s]
CONTACT_N = 5.0  #: a sample is in contact when the measured tip force exceeds this [N]
COND_MAX = 50.0  #: tip-force samples where J is worse conditioned than this are left out


def sg_kernel(window_s: float, dt: float, order: int = 3) -> np.ndarray:
    """The interior smoothing weights of :func:`savgol` (for the noise algebra)."""
    from scipy.signal import savgol_coeffs

    w = int(round(window_s / dt))
    w = max(w, order + 2 + (order % 2 == 0))
    if w % 2 == 0:
        w += 1
    return savgol_coeffs(w, order)


def dahl_state(qd: np.ndarray, kappa: np.ndarray, dt: float) -> np.ndarray:
    """(n, m) normalised friction state s of the Dahl model along the measured speed ``qd``
    (n,), for each stiffness-to-Coulomb ratio kappa [1/rad] in ``kappa`` (m,):

        ds/dt = kappa (qd - |qd| s),  friction torque = tau_C s + b qd,

    integrated exactly over each row (speed held). s follows sgn(qd) after a travel of about
    1/kappa: large kappa is Coulomb friction, small kappa a presliding spring (LuGre-like)."""
    kappa = np.asarray(kappa, dtype=float)
    decay = np.exp(-kappa[None, :] * np.abs(qd)[:, None] * dt)  # each row's, the speed held over it
    out = np.empty((len(qd), len(kappa)))
    _dahl_steps(np.ascontiguousarray(qd, dtype=float), decay, out)  # a column of qd: one compiled signature
    return out


@jit.kernel
def _dahl_steps(qd, decay, out):
    """The rows of :func:`dahl_state` into ``out`` (n, m), from s = 0 (compiled)."""
    state = np.zeros(out.shape[1])
    for k in range(out.shape[0]):
        v = qd[k]
        for j in range(out.shape[1]):
            out[k, j] = state[j]
            target = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else state[j])
            state[j] = target + (state[j] - target) * decay[k, j]


class RigidLevel:
    """One run's torque errors and the regressors of the rigid-body candidates."""

    def __init__(self, run: RunData, params: RobotParams, arm: ArmModel, heavy: ArmModel) -> None:
        self.run = run
        dt = run.dt
        self.free = run.free
        n = run.n
        self.usable = bool(self.free) and (run.contact is None or run.f is not None)
        cyl = params.cylinders
        self.ra = np.array([c.pulley_radius_m * c.area_m2 for c in cyl])
        self.kernel = sg_kernel(WINDOW_S, dt)
        edge = int(round(EDGE_S / dt)) + len(self.kernel) // 2
        idx = np.arange(n)
        self.valid = (idx >= edge) & (idx < n - edge)
        self.fit = self.valid & (idx < run.n_fit - len(self.kernel) // 2)
        self.held = self.valid & (idx >= run.n_fit + len(self.kernel) // 2)
        q = savgol(run.q, WINDOW_S, dt)
        qd = savgol(run.q, WINDOW_S, dt, deriv=1)
        qdd = savgol(run.q, WINDOW_S, dt, deriv=2)
        for j in run.locked:
            q[:, j - 1] = np.median(run.q[:, j - 1])
            qd[:, j - 1] = 0.0
            qdd[:, j - 1] = 0.0
        self.q, self.qd, self.qdd = q, qd, qdd
        self.tau = self.ra * savgol(run.pa - run.pb, WINDOW_S, dt)  #: (n, 3) pressure torque [N m]
        self.f = None if run.f is None else savgol(run.f, WINDOW_S, dt)
        self.in_contact = np.zeros(n, dtype=bool)
        self.err = np.full((n, 3), np.nan)
        self.payload = np.zeros((n, 3))  #: torque of 1 kg more at the tip [N m/kg]
        self.jac = np.zeros((n, 3, 3))
        if not self.usable:
            return
        ident = np.empty((n, 3))
        m0, d0, m1, d1 = arm.model, arm.data, heavy.model, heavy.data
        for k in range(n):
            ident[k] = pin.rnea(m0, d0, q[k], qd[k], qdd[k])
            self.payload[k] = pin.rnea(m1, d1, q[k], qd[k], qdd[k]) - ident[k]
            self.jac[k] = arm.tip_jacobian(q[k])
        if self.f is not None and run.contact is not None:
            ident += np.einsum("kij,ki->kj", self.jac, self.f)  # J^T f
            self.in_contact = np.linalg.norm(self.f, axis=1) > CONTACT_N
        err = self.tau - ident
        for j in range(3):
            if j in self.free:
                self.err[:, j] = err[:, j]
        self.torque_noise = self.ra * np.sqrt(run.pressure_noise_pa[:3] ** 2 + run.pressure_noise_pa[3:] ** 2)
        #: (3,) white noise of the force sensor's axes [N], when its force enters the error
        self.force_noise = noise_std(run.f) if self.f is not None and run.contact is not None else np.zeros(3)

    def dahl(self, j: int, kappa: float) -> np.ndarray:
        """(n,) Dahl friction state of joint index ``j`` for ``kappa`` [1/rad] (cached)."""
        key = (j, float(kappa))
        cache = self.__dict__.setdefault("_dahl", {})
        if key not in cache:
            cache[key] = dahl_state(self.qd[:, j], np.array([kappa]), self.run.dt)[:, 0]
        return cache[key]

    def noise_var(self, delta: np.ndarray, mask: np.ndarray) -> float:
        """Variance [N^2 m^2] of sum_k n_k delta_k over the ``mask`` samples, n the torque error's
        part due to the pressure transducers and the force sensor (white, smoothed by the
        filter; the force through J^T): for the test of :mod:`lab.diagnosis.significance`."""
        total = 0.0
        kern = self.kernel[::-1]
        d = np.where(mask[:, None], np.nan_to_num(delta), 0.0)
        d[:, [j for j in range(3) if j not in self.free]] = 0.0
        for j in self.free:
            b = np.convolve(d[:, j], kern, mode="full")
            total += self.torque_noise[j] ** 2 * float(np.dot(b, b))
        if np.any(self.force_noise):
            for i in range(3):
                b = np.convolve(np.einsum("kj,kj->k", d, self.jac[:, i, :]), kern, mode="full")
                total += self.force_noise[i] ** 2 * float(np.dot(b, b))
        return total

    def noise_ms(self) -> np.ndarray:
        """(n, 3) expected square of the noise in each sample's error [N^2 m^2]."""
        g2 = float(np.dot(self.kernel, self.kernel))
        out = np.broadcast_to(self.torque_noise**2 * g2, (self.run.n, 3)).copy()
        if np.any(self.force_noise):
            out += np.einsum("kij,i->kj", self.jac**2, self.force_noise**2) * g2
        return out

    def _tip_map(self) -> np.ndarray:
        """(n, 3, 3) J^-T on well-conditioned samples in contact, nan elsewhere (cached)."""
        if getattr(self, "_jinv_t", None) is None:
            out = np.full((self.run.n, 3, 3), np.nan)
            if self.f is not None and len(self.free) == 3:
                rows = np.nonzero(self.in_contact & self.valid)[0]
                if len(rows):
                    jt = np.transpose(self.jac[rows], (0, 2, 1))
                    good = np.linalg.cond(jt) < COND_MAX
                    out[rows[good]] = np.linalg.inv(jt[good])
            self._jinv_t = out
        return self._jinv_t

    def tip_noise(self) -> np.ndarray:
        """(n,) expected squared norm of the noise in each sample's tip-force error [N^2]:
        J^-T (torque noise) plus the force sensor's own noise (nan off contact)."""
        g2 = float(np.dot(self.kernel, self.kernel))
        inv = self._tip_map()
        return np.einsum("kij,j->k", inv**2, self.torque_noise**2 * g2) + float(np.sum(self.force_noise**2)) * g2

    def tip_errors(self, err: np.ndarray) -> np.ndarray:
        """(n, 3) tip-force error J^-T e [N] on well-conditioned samples in contact, else nan."""
        return np.einsum("kij,kj->ki", self._tip_map(), np.nan_to_num(err))
