"""Gradient (surface-normal) observations: rows observing ``a f(x) + v . grad f(x)``.

A state with a ``coef`` buffer (``init(..., gradients=True)`` or :func:`enable_gradients`)
holds linear functionals of the GP besides values; their covariances are
:func:`jaxgpis.kernels.functional_covariance`. A measured normal (eq. 5) becomes ``d - 1``
tangential derivative rows (:func:`add_normal`), using the tangent frame of eq. 13.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxgpis.gpis.factor import value_coef
from jaxgpis.gpis.types import GPISError, GPISState, Status
from jaxgpis.gpis.update import append_block
from jaxgpis.gpis.validate import NO_COEF_MESSAGE, check_points, guarded, require_room
from jaxgpis.numerics import is_concrete, tangent_basis

__all__ = [
    "add_gradient",
    "add_normal",
    "add_observations",
    "enable_gradients",
    "gradient_coef",
    "tangent_basis",
]


def enable_gradients(state: GPISState) -> GPISState:
    """Host-side: the same model with a ``coef`` buffer, ready for gradient observations.

    Its existing rows are values. The pytree structure changes (a new leaf), so jitted functions
    retrace once; value-only models skip the functional bookkeeping entirely.
    """
    if state.coef is not None:
        return state
    return state._replace(coef=value_coef(state.capacity, state.dim, state.dtype))


_append_jit = jax.jit(append_block)


def add_observations(state: GPISState, X, coef, y) -> GPISState:
    """Add ``k`` linear observations ``y_i = coef[i, 0] f(X[i]) + coef[i, 1:] . grad f(X[i])``.

    The general form of :func:`add_many` (a block append of ``k`` rows, all or nothing); values,
    partial and directional derivatives can be mixed in one block. The noise variance of a row is
    ``coef[i, 0]^2 noise^2 + |coef[i, 1:]|^2 gradient_noise^2`` and its prior mean
    ``coef[i, 0] m`` (with a prior function ``state.prior``: ``coef[i, 0] m(x) + coef[i, 1:] .
    grad m(x)``). Eager calls on a value-only state enable gradients first (host-side);
    under ``jit`` the state must already have them (:func:`enable_gradients`).

    Args:
        state: current state.
        X: ``(k, d)`` points.
        coef: ``(k, d + 1)`` functional coefficients.
        y: ``(k,)`` observed values.
    """
    X = check_points(X, state.dim, "add_observations", batch=True, name="X")
    k = X.shape[0]
    coef = jnp.asarray(coef)
    y = jnp.asarray(y)
    if coef.shape != (k, state.dim + 1) or y.shape != (k,):
        raise GPISError(
            f"add_observations: need coef ({k}, {state.dim + 1}) and y ({k},), got "
            f"{coef.shape} and {y.shape}"
        )
    if k == 0:
        return state
    if k > state.capacity:
        raise GPISError(
            f"add_observations: {k} rows exceed the capacity {state.capacity}", Status.FULL
        )
    if is_concrete(state, X, coef, y):
        state = enable_gradients(state)
    elif state.coef is None:
        raise GPISError(f"add_observations: {NO_COEF_MESSAGE}")
    return guarded(
        "add_observations",
        append_block,
        _append_jit,
        state,
        X,
        y,
        coef,
        check=lambda: require_room(state, k, "add_observations"),
    )


def gradient_coef(dim: int, directions=None, value: bool = False, dtype=None) -> jax.Array:
    """Coefficients (for :func:`add_observations`) of derivative observations at one point.

    Args:
        dim: input dimension ``d``.
        directions: ``(m, d)`` directions ``v`` (rows observe ``v . grad f``); default the axes.
        value: prepend a value row ``(1, 0, ..)``.
        dtype: float dtype.

    Returns:
        ``(m [+1], d + 1)`` coefficient rows.
    """
    dtype = dtype or jnp.result_type(float)
    V = jnp.eye(dim, dtype=dtype) if directions is None else jnp.asarray(directions, dtype)
    C = jnp.concatenate([jnp.zeros((V.shape[0], 1), dtype), V], axis=1)
    if value:
        C = jnp.concatenate([value_coef(1, dim, dtype), C], axis=0)
    return C


def add_gradient(state: GPISState, x, g, value=None) -> GPISState:
    """Observe the gradient ``grad f(x) = g``: appends ``d`` rows (``d + 1`` with a value).

    Args:
        state: current state (with gradients, see :func:`add_observations`).
        x: ``(d,)`` point.
        g: ``(d,)`` observed gradient.
        value: optionally also observe ``f(x) = value`` in the same block (e.g. ``0.0`` for a
            contact with a measured normal).
    """
    x = check_points(x, state.dim, "add_gradient", batch=False, name="x")
    g = jnp.asarray(g)
    if g.shape != (state.dim,):
        raise GPISError(f"add_gradient: g must have shape ({state.dim},), got {g.shape}")
    dtype = state.dtype
    C = gradient_coef(state.dim, value=value is not None, dtype=dtype)
    y = g.astype(dtype)
    if value is not None:
        y = jnp.concatenate([jnp.asarray(value, dtype).reshape(1), y])
    X = jnp.broadcast_to(x.astype(dtype), (C.shape[0], state.dim))
    return add_observations(state, X, C, y)


def add_normal(state: GPISState, x, normal, magnitude=None, value=None) -> GPISState:
    """Observe a measured surface normal at ``x`` (the normal is ``grad f / |grad f|``, eq. 5).

    A normal fixes the direction of the gradient but not its length, so two forms exist:

    * ``magnitude=None`` (default): the ``d - 1`` tangential derivatives are zero
      (``t . grad f(x) = 0`` for the orthonormal tangent basis :func:`tangent_basis`) -- no
      assumption on the gradient's length; the sign of the normal is carried by the value data
      around it. The posterior does not depend on which orthonormal basis of the tangent plane
      is used (the rows have equal, independent noise).
    * ``magnitude=s``: the full gradient ``grad f(x) = s n`` (``d`` rows), as in Dragiev et al.;
      ``s`` must match the model's slope at the surface, or the level set is distorted; that
      slope is not known in advance (0.7-10 at the box's contacts in one exploration, see
      README), which is why the tangent form is the default.

    Args:
        state: current state (with gradients, see :func:`add_observations`).
        x: ``(d,)`` point.
        normal: ``(d,)`` outward normal (normalised here; zero or non-finite is rejected).
        magnitude: None or the gradient length ``s``.
        value: optionally also observe ``f(x) = value`` in the same block (``0.0`` on contact).
    """
    x = check_points(x, state.dim, "add_normal", batch=False, name="x")
    normal = jnp.asarray(normal, state.dtype)
    if normal.shape != (state.dim,):
        raise GPISError(f"add_normal: normal must have shape ({state.dim},), got {normal.shape}")
    norm = jnp.linalg.norm(normal)
    if is_concrete(normal) and not (bool(jnp.isfinite(norm)) and float(norm) > 0):
        raise GPISError("add_normal: the normal must be finite and non-zero", Status.NONFINITE)
    # inside jit a zero normal gives NaN directions, which the block append rejects (NONFINITE)
    n_hat = normal / norm
    dtype = state.dtype
    if magnitude is None:
        # tangent_basis would turn a NaN normal into a finite frame: keep the NaN
        bad = ~jnp.all(jnp.isfinite(n_hat))
        dirs = jnp.where(bad, jnp.nan, tangent_basis(n_hat))
        y = jnp.zeros((state.dim - 1,), dtype)
    else:
        dirs, y = jnp.eye(state.dim, dtype=dtype), jnp.asarray(magnitude, dtype) * n_hat
    C = gradient_coef(state.dim, dirs, value=value is not None, dtype=dtype)
    if value is not None:
        y = jnp.concatenate([jnp.asarray(value, dtype).reshape(1), y])
    X = jnp.broadcast_to(x.astype(dtype), (C.shape[0], state.dim))
    return add_observations(state, X, C, y)
