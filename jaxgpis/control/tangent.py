"""Tangent-plane geometry: basis, projector, stiffness, projected reference (eq. 12-16)."""

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from jaxgpis.numerics import float_dtype, safe_norm, safe_unit
from jaxgpis.numerics import tangent_basis as _tangent_rows
from jaxgpis.numerics import tangent_projector as _tangent_projector


def tangent_basis(n: ArrayLike) -> tuple[Array, Array]:
    """Orthonormal tangent vectors t1, t2 with (t1, t2, n) a right-handed frame (eq. 13).

    The two rows of :func:`jaxgpis.numerics.tangent_basis` (Frisvad's closed form, smooth except
    at n = (0, 0, -1); see there). The stiffness (eq. 12) does not depend on this choice.

    Args:
        n: (3,) surface normal (normalised here).

    Returns:
        (t1, t2): two (3,) unit vectors, t1 . t2 = t1 . n = t2 . n = 0.
    """
    t = _tangent_rows(n)
    return t[0], t[1]


#: The tangent-plane projector P_n = I_3 - n n^T (eq. 15), shared with the strategies.
tangent_projector = _tangent_projector


def position_stiffness(n: ArrayLike, k: ArrayLike, k_normal: ArrayLike = 0.0) -> Array:
    """Anisotropic position-task stiffness/damping K = V diag(k_normal, k, k) V^T (eq. 12-14).

    With V = (n, t1, t2) orthonormal this is k (I - n n^T) + k_normal n n^T, which is what is
    computed (it does not depend on the choice of t1, t2). The paper's choice is k_normal = 0: no
    position control along the normal, so the normal velocity task (eq. 11) acts alone there.

    Args:
        n: (3,) unit normal.
        k: tangential stiffness (or damping), scalar.
        k_normal: stiffness along n, scalar; 0 in the paper.

    Returns:
        (3, 3) symmetric positive semi-definite matrix.
    """
    n = jnp.asarray(n)
    dt = float_dtype(n, k, k_normal)
    n = n.astype(dt)
    nn = jnp.outer(n, n)
    return jnp.asarray(k, dt) * (jnp.eye(3, dtype=dt) - nn) + jnp.asarray(k_normal, dt) * nn


def projected_reference(
    x: ArrayLike,
    d: ArrayLike | Callable[[Array], Array],
    normal_fn: Callable[[Array], Array],
    max_step: ArrayLike,
    max_substeps: int = 4,
) -> Array:
    """Position reference x_ref = x + P_n(x) d, walked along the surface when remote (eq. 16).

    Let L = |P_n(x) d(x)|. If L <= max_step this is exactly eq. 16. Otherwise ("if x_ref is remote,
    the actual reference is interpolated and always projected to the tangent plane") the reference
    is built by walking from x in up to ``max_substeps`` sub-steps of length min(max_step,
    remaining): sub-step i moves along the unit direction of P_n(x_i) d(x_i), i.e. the search
    direction is re-projected onto the local tangent plane at every intermediate point, so the path
    bends with the estimated surface. The total length walked is min(L, max_substeps * max_step).
    With ``max_substeps = 1`` this reduces to the clipped reference x + min(1, max_step / L) P_n(x)
    d. The loop has a static trip count (differentiable, jit/vmap friendly); finished sub-steps are
    no-ops. A sub-step whose projected direction vanishes (d parallel to n) does not move.

    Args:
        x: (3,) current end-effector position.
        d: (3,) exploration direction (its length is the requested step), or a callable x -> (3,).
        normal_fn: estimated unit normal x (3,) -> (3,).
        max_step: largest length of one sub-step (m), > 0.
        max_substeps: static number of sub-steps.

    Returns:
        (3,) reference position x_ref.
    """
    if max_substeps < 1:
        raise ValueError(f"max_substeps must be >= 1, got {max_substeps}")
    x = jnp.asarray(x)
    dt = float_dtype(x)
    x = x.astype(dt)
    if callable(d):
        d_fn = d
    else:
        d_const = jnp.asarray(d, dt)
        d_fn = lambda _x: d_const
    max_step = jnp.asarray(max_step, dt)

    def proj_dir(xi: Array) -> Array:
        n = normal_fn(xi)
        di = jnp.asarray(d_fn(xi), dt)
        return di - jnp.dot(n, di) * n

    total = safe_norm(proj_dir(x))
    remaining = jnp.minimum(total, max_substeps * max_step)

    def body(_: int, carry: tuple[Array, Array]) -> tuple[Array, Array]:
        xi, rem = carry
        step = jnp.minimum(max_step, rem)
        return xi + step * safe_unit(proj_dir(xi)), rem - step

    x_ref, _ = jax.lax.fori_loop(0, max_substeps, body, (x, remaining))
    return x_ref
