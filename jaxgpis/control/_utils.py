"""Small numerical helpers shared by the control modules (private)."""

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike


def float_dtype(*xs: ArrayLike) -> jnp.dtype:
    """The floating dtype ``xs`` promote to (Python scalars are weak and do not promote)."""
    dt = jnp.result_type(*xs)
    return dt if jnp.issubdtype(dt, jnp.floating) else jnp.result_type(dt, float)


def as_matrix(k: ArrayLike, d: int, dtype: jnp.dtype) -> Array:
    """Turn a scalar, a (d,) diagonal or a (d, d) matrix into a (d, d) matrix of ``dtype``."""
    k = jnp.asarray(k, dtype)
    if k.ndim == 0:
        return k * jnp.eye(d, dtype=dtype)
    if k.ndim == 1:
        if k.shape != (d,):
            raise ValueError(f"gain vector has shape {k.shape}, expected ({d},)")
        return jnp.diag(k)
    if k.shape != (d, d):
        raise ValueError(f"gain matrix has shape {k.shape}, expected ({d}, {d})")
    return k


def safe_norm(v: Array) -> Array:
    """Euclidean norm with a finite (zero) gradient at v = 0."""
    sq = jnp.sum(v * v)
    nonzero = sq > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1)), 0)


def safe_unit(v: Array) -> Array:
    """v / |v|, and 0 (with finite gradients) where v = 0."""
    nrm = safe_norm(v)
    return jnp.where(nrm > 0, v / jnp.where(nrm > 0, nrm, 1), jnp.zeros_like(v))


def value_and_jacfwd(phi: Callable[[Array], Array], q: Array) -> tuple[Array, Array]:
    """phi(q) and its (d, n) Jacobian by forward mode, evaluating phi's primal only once."""
    y, f_jvp = jax.linearize(phi, q)
    basis = jnp.eye(q.shape[0], dtype=q.dtype)
    jac = jax.vmap(f_jvp, out_axes=-1)(basis)
    return y, jnp.reshape(jac, (-1, q.shape[0]))
