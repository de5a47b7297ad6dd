"""The 1 kHz compliant PD + limit force law of :func:`jaxgpis.sim.physics.core.pd` in host NumPy,
for the C MuJoCo loop (:func:`~jaxgpis.sim.physics.c_loop.rollout_c`).

Calling the jitted ``core.pd`` once per physics step costs ~80-130 us of dispatch (measured:
43-52 % of a C-loop run, ``mj_step`` 2-7 %); the law itself is a handful of small matrix-vector
products. :class:`HostPD` evaluates the same formulas in float64 NumPy:

* probe: ``u = Kp_hat (q* - q) + Kd (qdot* - qdot) + J^T f_cmd`` with ``J = [I 0]``,
  ``Kp_hat = P Kp P`` (eq. 21-22, ``P = I - gamma p p^T / p^T p``, ``p = J^T n``) computed once per
  100 Hz tick (it depends on n only);
* arm: the tip-built gains of ``core.pd`` (``Kp = tip_stiffness J^T (I - gamma n n^T) J +
  kp_joint I``, ``Kd = tip_damping J^T J + kd_joint I``) applied as matrix-vector products with
  the tip Jacobian J of every step (from MuJoCo's ``mj_jacSite``, the same Jacobian as the
  controller's forward kinematics to 1e-12);
* the limit force controller of :mod:`jaxgpis.control.limit_force` (softplus onset, one-sided
  integral with anti-windup).

Tested against the jitted ``core.pd`` (tests/test_physics_host.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["HostPD"]


def _vec(v: Any, n: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, np.float64), (n,)).copy()


class HostPD:
    """The PD law of one run (constants from its config), see the module docstring.

    Args:
        cfg: the run's :class:`~jaxgpis.sim.physics.config.RolloutConfig` (scalar leaves).
        n_joints: n.
        arm: True for the 7-joint arm (tip-built gains), False for the probe.
        dt: physics timestep [s] (the limit-force integrator's step).
    """

    def __init__(self, cfg: Any, n_joints: int, arm: bool, dt: float):
        p = cfg.controller
        self.n, self.arm, self.dt = int(n_joints), bool(arm), float(dt)
        self.kp = _vec(p.kp_joint, self.n)
        self.kd = _vec(p.kd_joint, self.n)
        self.gamma = float(p.gamma)
        self.f_max, self.k_f, self.k_i = float(p.f_max), float(p.k_f), float(p.k_i)
        self.beta, self.z_max = float(p.f_sharpness), float(p.f_int_max)
        self.ts, self.td = float(cfg.tip_stiffness), float(cfg.tip_damping)
        self._kp_hat: np.ndarray | None = None

    def set_normal(self, n: np.ndarray) -> None:
        """Per 100 Hz tick: the normal n (3,) of the IK references (probe: its ``Kp_hat``)."""
        self.normal = np.asarray(n, np.float64)
        if not self.arm:
            pv = np.concatenate([self.normal, np.zeros(self.n - 3)])  # J^T n, J = [I 0]
            scale = np.max(np.abs(pv))
            P = np.eye(self.n)
            if scale > 0:
                u = pv / scale
                P -= self.gamma * np.outer(u, u) / (u @ u)
            self._kp_hat = P @ (self.kp[:, None] * P)

    def limit_force(self, z: float, force: np.ndarray) -> tuple[float, float]:
        """(new integral z, counter-force magnitude along n) for the filtered force (3,)."""
        e = float(self.normal @ force) - self.f_max
        z = min(max(z + self.dt * self.k_i * e, 0.0), self.z_max)
        return z, self.k_f * float(np.logaddexp(0.0, self.beta * e)) / self.beta + z

    def __call__(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        qs: np.ndarray,
        qds: np.ndarray,
        z: float,
        force: np.ndarray,
        J: np.ndarray | None = None,
    ) -> tuple[np.ndarray, float]:
        """(torques u (n,), new limit-force integral) at joint state (q, qd) with references
        (qs, qds) of the current 100 Hz tick (after :meth:`set_normal`), the filtered force
        (3,) and, for the arm, the tip Jacobian J (3, n) at q."""
        e, ed = qs - q, qds - qd
        z, mag = self.limit_force(z, force)
        f_cmd = mag * self.normal
        if not self.arm:
            u = self._kp_hat @ e + self.kd * ed
            u[:3] += f_cmd
            return u, z
        Jn = self.normal @ J
        Je, Jed = J @ e, J @ ed
        u = self.ts * (J.T @ Je - self.gamma * Jn * (Jn @ e)) + self.kp * e
        u += self.td * (J.T @ Jed) + self.kd * ed
        return u + J.T @ f_cmd, z
