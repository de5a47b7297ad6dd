"""Gain-matrix helper of the control modules (shared numerics: :mod:`jaxgpis.numerics`)."""

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from jaxgpis.numerics import float_dtype, safe_norm, safe_unit, value_and_jacfwd

__all__ = ["as_matrix", "float_dtype", "safe_norm", "safe_unit", "value_and_jacfwd"]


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
