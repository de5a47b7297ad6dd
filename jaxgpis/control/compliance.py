"""Joint-space PD law with directional compliance (eq. 20-23)."""

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from jaxgpis.control._utils import as_matrix
from jaxgpis.numerics import float_dtype


def compliance_projector(p: ArrayLike, gamma: ArrayLike) -> Array:
    """P_p^gamma = I_n - gamma p (p^T p)^{-1} p^T (eq. 22).

    Scales the component along p by (1 - gamma) and leaves its orthogonal complement unchanged.
    p is rescaled by its largest entry first (no overflow/underflow in p^T p); for p = 0 the
    identity is returned, with finite gradients.

    Args:
        p: (n,) direction of compliance in joint space.
        gamma: compliance weight in [0, 1]; 1 removes the stiffness along p entirely.

    Returns:
        (n, n) symmetric matrix.
    """
    p = jnp.asarray(p)
    dt = float_dtype(p, gamma)
    p = p.astype(dt)
    scale = jnp.max(jnp.abs(p))
    nonzero = scale > 0
    u = p / jnp.where(nonzero, scale, 1)
    uu = jnp.dot(u, u)
    outer = jnp.outer(u, u) / jnp.where(nonzero, uu, 1)
    eye = jnp.eye(p.shape[0], dtype=dt)
    return eye - jnp.where(nonzero, jnp.asarray(gamma, dt), 0) * outer


def compliant_stiffness(
    kp_base: ArrayLike, j_pos: ArrayLike, n: ArrayLike, gamma: ArrayLike
) -> Array:
    """Joint stiffness Kp_hat = P Kp_base P with P = P_p^gamma and p = J_pos^T n_F (eq. 21-23).

    Makes the joint-space PD compliant in the joint direction that moves the end-effector along the
    estimated surface normal, so that the surface estimate shapes the stiffness.

    Args:
        kp_base: hand-tuned joint stiffness, scalar, (n,) diagonal or (n, n).
        j_pos: (3, n) position Jacobian at q.
        n: (3,) estimated unit normal at the end-effector.
        gamma: compliance weight in [0, 1].

    Returns:
        (n, n) joint stiffness matrix.
    """
    j_pos = jnp.asarray(j_pos)
    dt = float_dtype(j_pos, n)
    j_pos = j_pos.astype(dt)
    p = j_pos.T @ jnp.asarray(n, dt)
    proj = compliance_projector(p, jnp.asarray(gamma, dt))
    return proj @ as_matrix(kp_base, j_pos.shape[1], dt) @ proj


def pd_torque(
    q: ArrayLike,
    qdot: ArrayLike,
    q_star: ArrayLike,
    qdot_star: ArrayLike,
    kp_hat: ArrayLike,
    kd_hat: ArrayLike,
    u_f: ArrayLike | None = None,
) -> Array:
    """Joint-space PD law u = Kp_hat (q* - q) + Kd_hat (qdot* - qdot) + u_f (eq. 20).

    This is the fast (1 kHz) inner loop; q*, qdot* come from the slow IK loop (eq. 18-19).

    Args:
        q: (n,) measured configuration.
        qdot: (n,) measured joint velocity.
        q_star: (n,) IK position reference.
        qdot_star: (n,) IK velocity reference.
        kp_hat: joint stiffness: scalar, (n,) diagonal or (n, n) (e.g. :func:`compliant_stiffness`).
        kd_hat: joint damping: scalar, (n,) diagonal or (n, n).
        u_f: (n,) additional force-control torque (e.g. the limit force controller), or None.

    Returns:
        (n,) joint torques u.
    """
    q = jnp.asarray(q)
    dt = float_dtype(q, qdot)
    q, qdot = q.astype(dt), jnp.asarray(qdot, dt)
    nq = q.shape[0]
    u = as_matrix(kp_hat, nq, dt) @ (jnp.asarray(q_star, dt) - q)
    u = u + as_matrix(kd_hat, nq, dt) @ (jnp.asarray(qdot_star, dt) - qdot)
    if u_f is not None:
        u = u + jnp.asarray(u_f, dt)
    return u
