"""One linearised inverse-kinematics step over weighted tasks (eq. 17-19)."""

from collections.abc import Sequence
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array
from jax.scipy.linalg import cho_factor, cho_solve
from jax.typing import ArrayLike

from jaxgpis.control._utils import as_matrix
from jaxgpis.control.tasks import Task
from jaxgpis.numerics import float_dtype, value_and_jacfwd


class IKSolution(NamedTuple):
    """Joint-space references of one IK step.

    Attributes:
        q_star: (n,) position reference q* (eq. 18).
        qdot_star: (n,) velocity reference qdot* (eq. 19).
    """

    q_star: Array
    qdot_star: Array


def ik_step(
    q0: ArrayLike,
    tasks: Sequence[Task | tuple],
    posture_weight: ArrayLike = 1e-3,
    posture_damping: ArrayLike | None = None,
) -> IKSolution:
    """Solve the linearised IK problem (eq. 17) for q* (eq. 18) and qdot* (eq. 19).

    With J_i the Jacobian of phi_i at q0 and the regularising posture task phi(q) = q, y_ref = q0,
    ydot_ref = 0 with importances w_p I and w_d I:

        A_p = sum_i J_i^T Kp_i J_i + w_p I,  A_p (q* - q0) = sum_i J_i^T Kp_i (y_ref_i - phi_i(q0)),
        A_d = sum_i J_i^T Kd_i J_i + w_d I,  A_d qdot*     = sum_i J_i^T Kd_i ydot_ref_i.

    The first line is eq. 18 rearranged around q0 (A_p q0 = sum J^T Kp J q0 + w_p q0), which is the
    same solution with better rounding. Both systems are solved by Cholesky (no explicit inverse);
    they are positive definite for any positive semi-definite Kp_i, Kd_i when w_p, w_d > 0, so
    directions with zero task stiffness (the normal direction of the position task, eq. 14) are
    resolved by the regulariser. Kp_i, Kd_i are symmetrised.

    Args:
        q0: (n,) configuration to linearise at.
        tasks: sequence of (phi, y_ref, ydot_ref, Kp, Kd) (:class:`Task` or plain tuples); y_ref
            None means phi(q0), ydot_ref None means 0; gains are scalars, (d,) diagonals or (d, d).
        posture_weight: w_p > 0, importance of the posture regulariser in eq. 18.
        posture_damping: w_d > 0 in eq. 19; defaults to ``posture_weight``.

    Returns:
        :class:`IKSolution` (q_star, qdot_star), each (n,) in q0's dtype.
    """
    if posture_damping is None:
        posture_damping = posture_weight
    for name, w in (("posture_weight", posture_weight), ("posture_damping", posture_damping)):
        if isinstance(w, (int, float)) and not w > 0:
            raise ValueError(f"{name} must be > 0 (it regularises the IK), got {w}")
    q0 = jnp.asarray(q0)
    dt = float_dtype(q0)
    q0 = q0.astype(dt)
    n = q0.shape[0]
    eye = jnp.eye(n, dtype=dt)
    a_p = jnp.asarray(posture_weight, dt) * eye
    a_d = jnp.asarray(posture_damping, dt) * eye
    b_p = jnp.zeros(n, dt)
    b_d = jnp.zeros(n, dt)
    for task in tasks:
        phi, y_ref, ydot_ref, kp, kd = Task(*task)
        y0, jac = value_and_jacfwd(lambda q, phi=phi: jnp.atleast_1d(phi(q)), q0)
        y0, jac = y0.astype(dt), jac.astype(dt)
        d = y0.shape[0]
        kp = as_matrix(kp, d, dt)
        kd = as_matrix(kd, d, dt)
        kp = 0.5 * (kp + kp.T)
        kd = 0.5 * (kd + kd.T)
        err = (
            jnp.zeros(d, dt)
            if y_ref is None
            else jnp.broadcast_to(jnp.asarray(y_ref, dt), (d,)) - y0
        )
        a_p = a_p + jac.T @ kp @ jac
        b_p = b_p + jac.T @ (kp @ err)
        if ydot_ref is not None:
            b_d = b_d + jac.T @ (kd @ jnp.broadcast_to(jnp.asarray(ydot_ref, dt), (d,)))
        a_d = a_d + jac.T @ kd @ jac
    dq = cho_solve(cho_factor(a_p, lower=True), b_p)
    qdot = cho_solve(cho_factor(a_d, lower=True), b_d)
    return IKSolution(q0 + dq, qdot)
