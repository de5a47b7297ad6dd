"""Covariance kernels as pure functions of two points.

Every kernel has the signature ``k(x1, x2, length_scale) -> scalar`` for single points ``x1, x2`` of
shape ``(d,)``. Batched evaluation is done with ``jax.vmap`` (see :func:`cross_covariance`), and
derivatives with ``jax.grad``, so a user-supplied kernel only needs to follow the same signature and
be twice differentiable (the GPIS needs the mean's gradient and Hessian, and the variance gradient).

The default is the inverse-multiquadric kernel of the paper (eq. 7), which has no amplitude
parameter: ``k(x, x) = 1 / l``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

Kernel = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]


def _sqdist(x1: jax.Array, x2: jax.Array) -> jax.Array:
    d = x1 - x2
    return jnp.dot(d, d)


def imq(x1: jax.Array, x2: jax.Array, length_scale: jax.Array) -> jax.Array:
    """Inverse-multiquadric kernel, eq. 7: ``(||x1 - x2||^2 + l^2)^(-1/2)``.

    Args:
        x1: ``(d,)`` point.
        x2: ``(d,)`` point.
        length_scale: scalar ``l > 0``.

    Returns:
        Scalar covariance; ``k(x, x) = 1 / l``.
    """
    return jax.lax.rsqrt(_sqdist(x1, x2) + length_scale**2)


def squared_exponential(x1: jax.Array, x2: jax.Array, length_scale: jax.Array) -> jax.Array:
    """Squared-exponential kernel ``exp(-||x1 - x2||^2 / (2 l^2))`` (unit amplitude).

    Args:
        x1: ``(d,)`` point.
        x2: ``(d,)`` point.
        length_scale: scalar ``l > 0``.

    Returns:
        Scalar covariance; ``k(x, x) = 1``.
    """
    return jnp.exp(-0.5 * _sqdist(x1, x2) / length_scale**2)


def matern52(x1: jax.Array, x2: jax.Array, length_scale: jax.Array) -> jax.Array:
    """Matérn-5/2 kernel ``(1 + s + s^2/3) exp(-s)`` with ``s = sqrt(5) ||x1 - x2|| / l``.

    The distance uses a safe square root, so gradients are finite (and exact: zero) at
    ``x1 == x2``. Second derivatives exactly at coincident points are not exact (a measure-zero
    set).

    Args:
        x1: ``(d,)`` point.
        x2: ``(d,)`` point.
        length_scale: scalar ``l > 0``.

    Returns:
        Scalar covariance; ``k(x, x) = 1``.
    """
    d2 = _sqdist(x1, x2)
    positive = d2 > 0
    r = jnp.where(positive, jnp.sqrt(jnp.where(positive, d2, 1.0)), 0.0)
    s = jnp.sqrt(5.0).astype(r.dtype) * r / length_scale
    return (1.0 + s + 5.0 * d2 / (3.0 * length_scale**2)) * jnp.exp(-s)


# Radial profiles k(r^2, l) of the built-in kernels: batched evaluation computes squared distances
# once per axis and applies the profile elementwise, which vectorises far better than a vmap over
# (point, point) pairs with a length-3 inner reduction (about 10x faster on CPU).
imq.radial = lambda d2, l: jax.lax.rsqrt(d2 + l**2)
squared_exponential.radial = lambda d2, l: jnp.exp(-0.5 * d2 / l**2)


def _matern52_radial(d2, l):
    positive = d2 > 0
    r = jnp.where(positive, jnp.sqrt(jnp.where(positive, d2, 1.0)), 0.0)
    s = jnp.sqrt(5.0).astype(r.dtype) * r / l
    return (1.0 + s + 5.0 * d2 / (3.0 * l**2)) * jnp.exp(-s)


matern52.radial = _matern52_radial

KERNELS: dict[str, Kernel] = {
    "imq": imq,
    "se": squared_exponential,
    "squared_exponential": squared_exponential,
    "matern52": matern52,
}


def get_kernel(kernel: str | Kernel) -> Kernel:
    """Resolve a kernel name (``"imq"``, ``"se"``, ``"matern52"``) or pass a callable through.

    Raises:
        ValueError: for an unknown name or a non-callable.
    """
    if callable(kernel):
        return kernel
    if isinstance(kernel, str) and kernel in KERNELS:
        return KERNELS[kernel]
    raise ValueError(f"unknown kernel {kernel!r}; use one of {sorted(KERNELS)} or a callable")


def cross_covariance(
    kernel: Kernel, X1: jax.Array, X2: jax.Array, length_scale: jax.Array
) -> jax.Array:
    """Covariance matrix ``K[i, j] = k(X1[i], X2[j])``.

    Args:
        kernel: a kernel function of two points.
        X1: ``(n1, d)`` points.
        X2: ``(n2, d)`` points.
        length_scale: scalar.

    Returns:
        ``(n1, n2)`` matrix.
    """
    radial = getattr(kernel, "radial", None)
    if radial is not None:
        return radial(pairwise_sqdist(X1, X2), length_scale)
    row = jax.vmap(kernel, in_axes=(None, 0, None))
    return jax.vmap(row, in_axes=(0, None, None))(X1, X2, length_scale)


def pairwise_sqdist(X1: jax.Array, X2: jax.Array) -> jax.Array:
    """Squared distances ``(n1, n2)``, accumulated axis by axis (exact, no cancellation)."""
    d2 = jnp.zeros((X1.shape[0], X2.shape[0]), jnp.result_type(X1, X2))
    for a in range(X1.shape[-1]):
        d2 = d2 + (X1[:, a, None] - X2[None, :, a]) ** 2
    return d2


def kernel_vector(kernel: Kernel, x: jax.Array, X: jax.Array, length_scale: jax.Array) -> jax.Array:
    """``(k(x, X[i]))_i`` for one ``(d,)`` point against ``(n, d)`` points."""
    radial = getattr(kernel, "radial", None)
    if radial is not None:
        d2 = jnp.zeros(X.shape[:1], jnp.result_type(x, X))
        for a in range(X.shape[-1]):
            d2 = d2 + (x[a] - X[:, a]) ** 2
        return radial(d2, length_scale)
    return jax.vmap(kernel, in_axes=(None, 0, None))(x, X, length_scale)
