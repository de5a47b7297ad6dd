"""Shared numerical helpers: safe norms and square roots, dtypes, the tangent frame (eq. 13, 15).

The one home of these small pieces: the kernels, the GPIS core, the shapes, the strategies and the
controller all import them from here (``control`` imports nothing else of the package). Every
function works on single points and is batched with ``vmap``; the safe variants have finite
(zero) gradients where the plain formula would give NaN.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

__all__ = [
    "check_array",
    "check_number",
    "check_vector",
    "chunked_map",
    "float_dtype",
    "is_concrete",
    "nan_unless_finite",
    "pad_rows",
    "safe_norm",
    "safe_sqrt",
    "safe_unit",
    "tangent_basis",
    "tangent_projector",
    "value_and_jacfwd",
]


def float_dtype(*xs: ArrayLike) -> Any:
    """The floating dtype ``xs`` promote to (Python scalars are weak and do not promote).

    Integer or boolean inputs give JAX's default float (float32, or float64 under x64).
    """
    dt = jnp.result_type(*xs)
    return dt if jnp.issubdtype(dt, jnp.floating) else jnp.result_type(dt, float)


def is_concrete(*trees: Any) -> bool:
    """True when no leaf of ``trees`` is a tracer (i.e. the call is eager, not under jit/vmap)."""
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(trees))


def safe_sqrt(s: ArrayLike) -> Array:
    """``sqrt(s)`` for ``s > 0`` and 0 elsewhere, with a zero (not infinite) gradient at 0."""
    s = jnp.asarray(s)
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1)), 0)


def safe_norm(v: ArrayLike, axis: int | None = -1, keepdims: bool = False) -> Array:
    """Euclidean norm along ``axis`` with a zero (not NaN) gradient at the origin."""
    v = jnp.asarray(v)
    return safe_sqrt(jnp.sum(v * v, axis=axis, keepdims=keepdims))


def safe_unit(v: ArrayLike, axis: int = -1) -> Array:
    """``v / |v|`` along ``axis``, and 0 (with finite gradients) where ``v = 0``."""
    v = jnp.asarray(v)
    nrm = safe_norm(v, axis=axis, keepdims=True)
    return jnp.where(nrm > 0, v / jnp.where(nrm > 0, nrm, 1), jnp.zeros_like(v))


def tangent_basis(n: ArrayLike) -> Array:
    """``(d - 1, d)`` orthonormal rows spanning the plane orthogonal to the normal ``n``.

    * ``d = 3``: Frisvad's closed form (J. Graphics Tools 2012),
      ``t1 = (1 - nx^2 / (1 + nz), -nx ny / (1 + nz), -nx)``, ``t2 = n x t1``, so that
      ``(t1, t2, n)`` is a right-handed frame (eq. 13). It is smooth on the whole sphere except
      at ``n = (0, 0, -1)``, where the limit depends on the direction of approach; exactly there
      ``t1 = (0, -1, 0)``. For ``nz < 0`` the factor ``1 / (1 + nz)`` is evaluated as
      ``(1 - nz) / (nx^2 + ny^2)`` (the same number for unit ``n``), so there is no cancellation
      near that pole; a final Gram-Schmidt pass keeps the frame orthonormal to working
      precision. A continuous tangent field on the sphere cannot exist, so one such direction is
      unavoidable; the projector (eq. 15) and the stiffness (eq. 12) do not depend on it.
    * ``d = 2``: the normal turned by +90 degrees (smooth everywhere).
    * other ``d``: a Householder reflection mapping ``e_0`` to ``-sign(n_0) n``.

    Args:
        n: ``(d,)`` normal (normalised here).

    Returns:
        ``(d - 1, d)`` rows ``T`` with ``T T^T = I`` and ``T n = 0``.
    """
    n = jnp.asarray(n)
    n = safe_unit(n.astype(float_dtype(n)))
    d = n.shape[-1]
    if d == 2:
        return jnp.stack([-n[1], n[0]])[None]
    if d != 3:
        s = jnp.where(n[0] >= 0, 1.0, -1.0).astype(n.dtype)
        u = n + s * jnp.eye(d, dtype=n.dtype)[0]
        H = jnp.eye(d, dtype=n.dtype) - 2.0 * jnp.outer(u, u) / jnp.dot(u, u)
        return H[1:]
    nx, ny, nz = n[0], n[1], n[2]
    s = nx * nx + ny * ny
    upper = nz >= 0
    pole = (~upper) & (s <= 0)
    # Both branches equal 1 / (1 + nz) for unit n; each is used where it is well conditioned.
    inv = jnp.where(
        upper, 1 / (1 + jnp.where(upper, nz, 0)), (1 - nz) / jnp.where(pole | upper, 1, s)
    )
    t1 = jnp.stack([1 - nx * nx * inv, -nx * ny * inv, -nx])
    t1 = jnp.where(pole, jnp.array([0.0, -1.0, 0.0], n.dtype), t1)
    t1 = safe_unit(t1 - jnp.dot(t1, n) * n)
    t2 = jnp.cross(n, t1)
    return jnp.stack([t1, t2])


def tangent_projector(n: ArrayLike) -> Array:
    """The tangent-plane projector ``P_n = I - n n^T`` (eq. 15).

    Args:
        n: ``(d,)`` unit normal.

    Returns:
        ``(d, d)`` symmetric idempotent matrix with ``P n = 0``.
    """
    n = jnp.asarray(n)
    n = n.astype(float_dtype(n))
    return jnp.eye(n.shape[-1], dtype=n.dtype) - jnp.outer(n, n)


def value_and_jacfwd(phi: Callable[[Array], Array], q: Array) -> tuple[Array, Array]:
    """``phi(q)`` and its ``(m, n)`` Jacobian by forward mode, evaluating phi's primal once."""
    y, f_jvp = jax.linearize(phi, q)
    basis = jnp.eye(q.shape[0], dtype=q.dtype)
    jac = jax.vmap(f_jvp, out_axes=-1)(basis)
    return y, jnp.reshape(jac, (-1, q.shape[0]))


def pad_rows(
    P: ArrayLike, minimum: int = 16, mask: ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Host-side: the rows of ``P`` padded to ``max(minimum, 2^k)`` rows, and their validity.

    Fixed-capacity inputs for a jitted function that takes a mask: calls with many different
    numbers of rows share a few compiled programs. The padding repeats the first valid row (a
    finite row, where the masked sums would turn a NaN into NaN times 0); the rows of ``P``
    are kept as they are.

    Args:
        P: ``(k, ...)`` rows (converted with ``np.asarray``; their dtype is kept).
        minimum: the fewest rows returned.
        mask: ``(k,)`` validity of the rows of ``P`` (all valid by default).

    Returns:
        ``(rows, valid)``: ``(size, ...)`` rows and the ``(size,)`` bool mask, False in the
        padding.
    """
    P = np.asarray(P)
    k = len(P)
    valid = np.ones(k, bool) if mask is None else np.asarray(mask, bool)
    size = max(int(minimum), 1 << max(0, k - 1).bit_length())
    good = np.flatnonzero(valid)
    fill = P[good[0]] if len(good) else np.zeros(P.shape[1:], P.dtype)
    rows = np.empty((size, *P.shape[1:]), P.dtype)
    rows[:k] = P
    rows[k:] = fill
    return rows, np.concatenate([valid, np.zeros(size - k, bool)])


def chunked_map(fn: Callable[[Any], ArrayLike], X: ArrayLike, chunk: int) -> np.ndarray:
    """Host-side: ``fn`` over fixed-size chunks of ``X``, concatenated (one compilation).

    Every call gets exactly ``chunk`` rows (the last chunk is padded by repeating its last row,
    and the padding is dropped from the result), so a jitted ``fn`` compiles once and memory
    stays bounded by ``chunk``.

    Args:
        fn: batch function ``(chunk, ...) -> (chunk, ...)``, typically jitted.
        X: ``(m, ...)`` inputs (converted with ``np.asarray``).
        chunk: rows per call, ``>= 1``.

    Returns:
        ``(m, ...)`` numpy array of ``fn``'s outputs (its dtype and trailing shape; for
        ``m = 0`` found by ``jax.eval_shape`` without evaluating ``fn``).
    """
    X = np.asarray(X)
    chunk = int(chunk)
    if chunk < 1:
        raise ValueError(f"chunked_map: chunk must be >= 1, got {chunk}")
    m = len(X)
    if m == 0:
        spec = jax.eval_shape(fn, jax.ShapeDtypeStruct((chunk, *X.shape[1:]), X.dtype))
        return np.empty((0, *spec.shape[1:]), spec.dtype)
    out = None
    for s in range(0, m, chunk):
        part = X[s : s + chunk]
        k = len(part)
        if k < chunk:
            part = np.concatenate([part, np.repeat(part[-1:], chunk - k, axis=0)])
        res = np.asarray(fn(part))
        if out is None:
            out = np.empty((m, *res.shape[1:]), res.dtype)
        out[s : s + k] = res[:k]
    return out


def check_number(
    value: Any,
    name: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    integer: bool = False,
    error: type[Exception] = ValueError,
) -> float:
    """Validate one host-side number (Python, NumPy or a concrete JAX scalar) at an API boundary.

    Args:
        value: the number.
        name: the argument's name, used in the message.
        lo, hi: allowed range (``lo < value`` when ``lo_open``, else ``lo <= value``).
        integer: require an integral value.
        error: the exception type raised.

    Returns:
        The value as a Python float (or int when ``integer``).

    Raises:
        error: naming ``name`` and the allowed range, for non-numbers, NaN/inf, out of range.
    """
    rng = _range_text(lo, hi, lo_open)
    try:
        arr = np.asarray(value)
        if arr.shape != () or arr.dtype.kind not in "biuf":
            raise TypeError
        v = float(arr)
    except (TypeError, ValueError):
        raise error(f"{name} must be a number in {rng}, got {value!r}") from None
    if not math.isfinite(v):
        raise error(f"{name} must be finite (in {rng}), got {v}")
    if integer and v != int(v):
        raise error(f"{name} must be an integer in {rng}, got {v}")
    if (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and v > hi):
        raise error(f"{name} must be in {rng}, got {v:g}")
    return int(v) if integer else v


def check_vector(
    value: Any, name: str, size: int = 3, nonzero: bool = False, error=ValueError
) -> np.ndarray:
    """Validate a host-side ``(size,)`` vector: finite, and non-zero if asked. Returns float64."""
    try:
        v = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise error(f"{name} must be a ({size},) vector of numbers, got {value!r}") from None
    if v.shape != (size,):
        raise error(f"{name} must have shape ({size},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise error(f"{name} must be finite, got {v.tolist()}")
    if nonzero and not np.any(v != 0):
        raise error(f"{name} must be a non-zero vector, got {v.tolist()}")
    return v


def _range_text(lo, hi, lo_open) -> str:
    left = f"({'-inf' if lo is None else lo}" if lo_open or lo is None else f"[{lo}"
    return f"{left}, {'inf)' if hi is None else f'{hi}]'}"


def check_array(
    value: Any,
    name: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    error: type[Exception] = ValueError,
) -> np.ndarray:
    """Validate a concrete host or device array of any shape: real, finite, within a range.

    The array form of :func:`check_number` (every element is checked), e.g. a hyperparameter
    batched for ``vmap``. Reads the values to the host, so call it only on concrete arrays
    (see :func:`is_concrete`), at a boundary.

    Args:
        value: a number or array (Python, NumPy or a concrete JAX array).
        name: the argument's name, used in the message.
        lo, hi: allowed range (``lo < value`` when ``lo_open``, else ``lo <= value``).
        error: the exception type raised.

    Returns:
        The values as a NumPy array.

    Raises:
        error: naming ``name`` and the allowed range, for a non-real dtype, NaN/inf, or a value
            out of range (the first offending value is quoted).
    """
    rng = _range_text(lo, hi, lo_open)
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        arr = np.asarray(None)
    if arr.dtype.kind not in "biuf":
        raise error(f"{name} must be a real number (or array) in {rng}, got {value!r}")
    arr_f = arr.astype(np.float64)
    bad = ~np.isfinite(arr_f)
    if lo is not None:
        bad |= (arr_f <= lo) if lo_open else (arr_f < lo)
    if hi is not None:
        bad |= arr_f > hi
    if np.any(bad):
        v = float(arr_f[bad].flat[0]) if arr_f.ndim else float(arr_f)
        what = "finite (in" if not math.isfinite(v) else "in"
        tail = ")" if not math.isfinite(v) else ""
        raise error(f"{name} must be {what} {rng}{tail}, got {v:g}")
    return arr


@jax.custom_jvp
def nan_unless_finite(x: ArrayLike) -> Array:
    """Scalar ``0`` when every entry of ``x`` is finite, else ``NaN``; derivatives likewise.

    Add it to a result computed from ``x`` so that a NaN or inf input gives NaN in the value
    *and* in every derivative (``jax.grad``, ``jax.hessian``) instead of a finite number that
    ignores the bad input (e.g. the prior mean far from all data). The derivatives of every
    order are ``0`` for finite ``x`` (so they leave the result's derivatives unchanged) and NaN
    otherwise.

    Args:
        x: array of any shape (floating).

    Returns:
        ``()`` array of ``x``'s dtype.
    """
    x = jnp.asarray(x)
    return jnp.where(jnp.all(jnp.isfinite(x)), 0.0, jnp.nan).astype(x.dtype)


@nan_unless_finite.defjvp
def _nan_unless_finite_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    p = nan_unless_finite(x)
    # linear in dx, so it transposes for reverse mode; NaN * dx is NaN for the bad input
    return p, p * jnp.sum(dx)
