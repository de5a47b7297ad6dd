"""Triangular solves and a Cholesky row deletion whose cost follows ``n``, not the capacity.

The GPIS keeps the upper Cholesky factor ``U = L^T`` of its ``n`` observations in the leading
``n x n`` block of a ``(cap, cap)`` buffer whose padding is the identity. XLA's own triangular
solve (LAPACK ``trsm`` on XLA:CPU) works on the whole buffer, so an update at ``n = 256`` in a
buffer of 4096 cost as much as one at ``n = 4096``, and ``strsm`` with one right-hand side ran at
a fraction of ``strsv``'s speed. Here:

* :func:`solve_lower` (``L^{-1} b``) and :func:`solve_upper` (``L^{-T} b``) read only the leading
  ``n x n`` triangle, in place in the buffer (leading dimension ``cap``); rows ``>= n`` of the
  result are those of ``b``, as a solve with the identity padding gives;
* :func:`cholesky_delete` removes observation ``i`` from the factor and from ``w = L^{-1} r`` in
  place (later rows and columns move up/left, a rank-one update with rotations), touching
  ``O(n^2)`` entries and no copy of the buffer;
* :func:`set_columns` writes the new rows of ``L`` an update appends (columns of the row-major
  ``L^T``: strided) where the update is accepted, touching the ``n + k`` entries of each column
  above the diagonal instead of reading and writing all ``cap`` of it.

Backends (:func:`backend`): on CPU, native kernels called through the XLA FFI (C, compiled on
first use; see :mod:`jaxgpis.gpis._native`). They run one pass over the factor for up to 8
right-hand sides and call BLAS ``trsm`` for wider blocks. Elsewhere (GPU, or
``JAXGPIS_TRIANGULAR=xla``, or without a C compiler) the same functions fall back to XLA's solve
on the full buffer and a row loop for the deletion (correct, cost ``O(cap^2)`` / ``O(n cap)``).

Transformations:

* ``jit``, ``lax.scan``: yes; in a donated update the factor is solved and modified in place.
* autodiff: the solves are :func:`jax.lax.custom_linear_solve` s (forward and reverse mode in
  ``b``, and in ``Lt`` through a dense product that is only evaluated for a tangent of ``Lt``);
  :func:`cholesky_delete` is not differentiable.
* ``vmap``: over right-hand sides with one shared factor the batch becomes extra columns of one
  solve (one pass over the factor for up to 8 columns); over states (batched factors) the kernel
  loops over the batch on one core, reading each factor in place (cost: the sum of the
  unbatched solves, no copy). :func:`cholesky_delete` batched over indices of one unbatched
  factor copies the factor once per batch element (each result is a different factor).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax
from jax.custom_batching import custom_vmap
from jax.scipy.linalg import solve_triangular

from jaxgpis.gpis import _native

__all__ = ["backend", "cholesky_delete", "set_columns", "solve_lower", "solve_upper"]

_FLOATS = (jnp.dtype(jnp.float32), jnp.dtype(jnp.float64))


def backend() -> str:
    """``"native"`` when the FFI kernels are built and registered (CPU), else ``"xla"``.

    Builds the kernels on the first call. On other platforms than CPU the XLA path is used
    whatever this says.
    """
    return "native" if _native.available() else "xla"


# ----------------------------------------------------------------------------------------------
# the FFI calls, with their batching rules


def _ffi_solve(target: str):
    @custom_vmap
    def core(Lt, li, b, n):
        # unbatched: Lt (cap, cap), li and n (), b (cap,) or (cap, m); batched: Lt (cap, cap) or
        # (Bl, cap, cap), li (Bb,) the factor of each right-hand side, b (Bb, cap, m), n (Bb,).
        # The result overwrites b's buffer where XLA can donate it.
        call = jax.ffi.ffi_call(
            target, jax.ShapeDtypeStruct(b.shape, b.dtype), input_output_aliases={2: 0}
        )
        return call(Lt, li, b, n)

    @core.def_vmap
    def rule(axis_size, in_batched, Lt, li, b, n):
        A = axis_size
        Lb, lb, bb, nb = in_batched
        single = li.ndim - lb == 0
        vector = False
        if single:  # to the batched layout with one batch element (Lt stays 2-D if unbatched)
            li, n = li[..., None], n[..., None]
            vector = b.ndim - bb == 1
            if vector:
                b = b[..., None]
            b = jnp.expand_dims(b, 1 if bb else 0)
            if Lb:
                Lt = jnp.expand_dims(Lt, 1)
        Bb, cap, m = b.shape[-3:]
        if not (Lb or lb or nb):
            # one shared factor: the new axis becomes more columns of one solve
            if not bb:
                b = jnp.broadcast_to(b, (A, *b.shape))
            cols = jnp.moveaxis(b, 0, 2).reshape(Bb, cap, A * m)
            out = jnp.moveaxis(core(Lt, li, cols, n).reshape(Bb, cap, A, m), 2, 0)
        else:
            li = li if lb else jnp.broadcast_to(li, (A, Bb))
            if Lb:
                if Lt.ndim == 3:  # a batched 2-D factor
                    Lt = Lt[:, None]
                Bl = Lt.shape[1]
                li = li + (jnp.arange(A, dtype=li.dtype) * Bl)[:, None]
                Lt = Lt.reshape(A * Bl, cap, cap)
            b = b if bb else jnp.broadcast_to(b, (A, *b.shape))
            n = n if nb else jnp.broadcast_to(n, (A, Bb))
            out = core(Lt, li.reshape(-1), b.reshape(A * Bb, cap, m), n.reshape(-1))
            out = out.reshape(A, Bb, cap, m)
        if single:
            out = out[:, 0, :, 0] if vector else out[:, 0]
        return out, True

    return core


_SOLVE = {
    False: _ffi_solve(_native.TARGETS["solve_lower"]),
    True: _ffi_solve(_native.TARGETS["solve_upper"]),
}


@custom_vmap
def _ffi_delete(Lt, w, i, n):
    # unbatched: Lt (cap, cap), w (cap,), i and n (); batched: a leading (B,) on all four
    call = jax.ffi.ffi_call(
        _native.TARGETS["chol_delete"],
        (jax.ShapeDtypeStruct(Lt.shape, Lt.dtype), jax.ShapeDtypeStruct(w.shape, w.dtype)),
        input_output_aliases={0: 0, 1: 1},
    )
    return tuple(call(Lt, w, i, n))


@_ffi_delete.def_vmap
def _ffi_delete_rule(axis_size, in_batched, Lt, w, i, n):
    A = axis_size
    single = i.ndim - in_batched[2] == 0
    args = []
    for x, batched in zip((Lt, w, i, n), in_batched, strict=True):
        if single:
            x = jnp.expand_dims(x, 1 if batched else 0)
        # a factor shared by the batch is copied: every element gets its own result
        args.append(x if batched else jnp.broadcast_to(x, (A, *x.shape)))
    B = args[2].shape[1]
    Lt, w = _ffi_delete(*(x.reshape(A * B, *x.shape[2:]) for x in args))
    Lt, w = Lt.reshape(A, B, *Lt.shape[1:]), w.reshape(A, B, *w.shape[1:])
    if single:
        Lt, w = Lt[:, 0], w[:, 0]
    return (Lt, w), (True, True)


@custom_vmap
def _ffi_set_columns(Lt, block, start, ok):
    # unbatched: Lt (cap, cap), block (cap, k), start and ok (); batched: a leading (B,) on all
    call = jax.ffi.ffi_call(
        _native.TARGETS["set_columns"],
        jax.ShapeDtypeStruct(Lt.shape, Lt.dtype),
        input_output_aliases={0: 0},
    )
    return call(Lt, block, start, ok)


@_ffi_set_columns.def_vmap
def _ffi_set_columns_rule(axis_size, in_batched, Lt, block, start, ok):
    A = axis_size
    args = []
    for x, batched in zip((Lt, block, start, ok), in_batched, strict=True):
        # a factor shared by the batch is copied: every element gets its own result
        args.append(x if batched else jnp.broadcast_to(x, (A, *x.shape)))
    # a vmap of a vmap: flatten the leading batch axes into one
    lead = args[2].shape
    flat = [x.reshape(-1, *x.shape[len(lead) :]) for x in args]
    out = _ffi_set_columns(*flat)
    return out.reshape(*lead, *out.shape[1:]), True


# ----------------------------------------------------------------------------------------------
# solves


def _use_native(method: str | None, *arrays) -> bool:
    if method not in (None, "native", "xla"):
        raise ValueError(f"method must be None, 'native' or 'xla', got {method!r}")
    if method == "xla":
        return False
    usable = all(a.dtype == arrays[0].dtype for a in arrays) and arrays[0].dtype in _FLOATS
    if method == "native":
        if not usable:
            raise ValueError("method='native' needs float32 or float64 operands of one dtype")
        if not _native.available():
            raise RuntimeError(f"native triangular kernels unavailable: {_native.build_error()}")
        return True
    return usable and _native.available()


def _apply(Lt, x, n, upper: bool):
    """``A x`` for the operator the solve inverts: ``L`` (or ``L^T``) on rows/columns ``< n``
    of the buffer, the identity elsewhere (only evaluated for tangents of ``Lt``)."""
    cap = Lt.shape[-1]
    valid = jnp.arange(cap) < n
    U = jnp.triu(jnp.where(valid[:, None] & valid[None, :], Lt, 0))
    v = valid if x.ndim == 1 else valid[:, None]
    A = U if upper else U.T
    return A @ jnp.where(v, x, 0) + jnp.where(v, 0, x)


def _solve(Lt, b, n, upper: bool, method: str | None):
    Lt = jnp.asarray(Lt)
    b = jnp.asarray(b)
    n = jnp.asarray(n, jnp.int32)
    if Lt.ndim != 2 or Lt.shape[0] != Lt.shape[1] or b.shape[:1] != Lt.shape[:1]:
        raise ValueError(
            f"triangular solve: Lt must be (cap, cap) and b (cap,) or (cap, m), "
            f"got {Lt.shape} and {b.shape}"
        )
    if b.ndim not in (1, 2) or n.ndim != 0:
        raise ValueError(f"triangular solve: b must be 1-D or 2-D and n a scalar, got {b.shape}")
    if not _use_native(method, Lt, b):
        return _xla_solve(Lt, b, upper)

    def native(Lt, rhs, n, up):
        return _SOLVE[up](Lt, jnp.zeros((), jnp.int32), rhs, n)

    def pick(Lt, rhs, n, up):
        return lax.platform_dependent(
            Lt,
            rhs,
            n,
            cpu=lambda L, r, k: native(L, r, k, up),
            default=lambda L, r, k: _xla_solve(L, r, up),
        )

    return lax.custom_linear_solve(
        lambda x: _apply(Lt, x, n, upper),
        b,
        solve=lambda _, rhs: pick(Lt, rhs, n, upper),
        transpose_solve=lambda _, rhs: pick(Lt, rhs, n, not upper),
    )


def _xla_solve(Lt, b, upper: bool):
    # ``Lt.T`` is a free reinterpretation for LAPACK (column-major): no cap x cap copy
    return solve_triangular(Lt.T, b, lower=True, trans="T" if upper else 0)


def solve_lower(Lt: jax.Array, b: jax.Array, n, method: str | None = None) -> jax.Array:
    """``L^{-1} b`` with ``L = Lt^T`` restricted to the leading ``n x n`` block.

    Args:
        Lt: ``(cap, cap)`` upper factor ``L^T`` (row-major), the identity beyond ``n``.
        b: ``(cap,)`` or ``(cap, m)`` right-hand side(s), same dtype as ``Lt``.
        n: int scalar (may be traced), ``0 <= n <= cap``.
        method: None (the native kernels where available, see :func:`backend`), ``"native"``
            (raise if unavailable) or ``"xla"`` (XLA's solve on the full buffer).

    Returns:
        Same shape as ``b``: rows ``< n`` solved, rows ``>= n`` equal to ``b``'s.
    """
    return _solve(Lt, b, n, upper=False, method=method)


def solve_upper(Lt: jax.Array, b: jax.Array, n, method: str | None = None) -> jax.Array:
    """``L^{-T} b`` (i.e. ``Lt x = b``) on the leading ``n x n`` block; see :func:`solve_lower`."""
    return _solve(Lt, b, n, upper=True, method=method)


# ----------------------------------------------------------------------------------------------
# deletion


def cholesky_delete(
    Lt: jax.Array, w: jax.Array, n, i, method: str | None = None
) -> tuple[jax.Array, jax.Array]:
    """Delete observation ``i`` from the factor ``Lt`` and from ``w = L^{-1} r``, in place.

    For ``G = L L^T`` of ``n`` observations, returns the factor of ``G`` without row/column
    ``i`` (observations after ``i`` move down one slot) and ``w`` with entry ``i`` removed,
    both with ``n - 1`` valid rows: row/column ``n - 1`` of the buffer becomes the identity
    padding and ``w[n - 1] = 0``. The trailing block is a rank-one update of the old one,
    applied with rotations (LINPACK ``dchud``), ``O((n - i)^2 + i (n - i))`` operations.

    Args:
        Lt: ``(cap, cap)`` upper factor, identity padding beyond ``n``.
        w: ``(cap,)``, same dtype.
        n: int scalar, the number of valid observations.
        i: int scalar; outside ``[0, n)`` the inputs are returned unchanged.
        method: as in :func:`solve_lower` (``"xla"``: a loop over rows, ``O(n cap)``).

    Returns:
        ``(Lt, w)``. With the state donated under ``jit`` the buffers are updated in place.
    """
    Lt, w = jnp.asarray(Lt), jnp.asarray(w)
    n = jnp.asarray(n, jnp.int32)
    i = jnp.asarray(i, jnp.int32)
    if Lt.ndim != 2 or Lt.shape[0] != Lt.shape[1] or w.shape != Lt.shape[:1]:
        raise ValueError(f"cholesky_delete: Lt (cap, cap) and w (cap,), got {Lt.shape}, {w.shape}")
    if _use_native(method, Lt, w):
        return lax.platform_dependent(
            Lt, w, n, i, cpu=lambda *a: _ffi_delete(a[0], a[1], a[3], a[2]), default=_delete_xla
        )
    return _delete_xla(Lt, w, n, i)


def _delete_xla(Lt, w, n, i):
    """Row-by-row version of the deletion in XLA (in place in a loop carry, ``O(n cap)``)."""
    cap = Lt.shape[-1]
    dtype = Lt.dtype
    col = jnp.arange(cap)
    ok = (i >= 0) & (i < n)
    nn = n - 1
    ic = jnp.clip(i, 0, cap - 1)
    x = jnp.where((col >= i) & (col < nn), jnp.roll(Lt[ic], -1), 0.0)

    def lead(r, Lt):
        row = Lt[r]
        new = jnp.where(col >= i, jnp.roll(row, -1), row)
        return Lt.at[r].set(jnp.where(col >= nn, 0.0, new))

    def trail(k, carry):
        Lt, x, z, w = carry
        row = jnp.roll(Lt[k + 1], -1)  # row[c] = old U[k + 1, c + 1]
        lkk, xk = row[k], x[k]
        r = jnp.sqrt(lkk**2 + xk**2)
        c, s = r / lkk, xk / lkk
        after = (col > k) & (col < nn)
        new = jnp.where(after, (row + s * x) / c, 0.0)
        new = jnp.where(col == k, r, new)
        x = jnp.where(after, c * x - s * new, x)
        wk = (w[k + 1] + s * z) / c
        return Lt.at[k].set(new.astype(dtype)), x, c * z - s * wk, w.at[k].set(wk)

    Lt = lax.fori_loop(0, jnp.where(ok, i, 0), lead, Lt)
    start, stop = jnp.where(ok, i, 0), jnp.where(ok, nn, 0)
    Lt, _, _, w = lax.fori_loop(start, stop, trail, (Lt, x, w[ic], w))
    last = jnp.clip(nn, 0, cap - 1)
    Lt = Lt.at[last].set(jnp.where(ok, (col == last).astype(dtype), Lt[last]))
    w = w.at[last].set(jnp.where(ok, 0.0, w[last]))
    return Lt, w


# ----------------------------------------------------------------------------------------------
# appending columns


def _set_columns_xla(Lt, block, start, ok):
    """The same write in XLA: the whole ``(cap, k)`` column block read and written."""
    k = block.shape[-1]
    zero = jnp.zeros((), jnp.int32)
    old = lax.dynamic_slice(Lt, (zero, start), (Lt.shape[0], k))
    return lax.dynamic_update_slice(Lt, jnp.where(ok, block, old), (zero, start))


@jax.custom_jvp
def _set_columns(Lt, block, start, ok):
    return lax.platform_dependent(
        Lt,
        block,
        start,
        ok,
        cpu=lambda L, b, s, o: _ffi_set_columns(L, b, s, o.astype(jnp.int32)),
        default=_set_columns_xla,
    )


@_set_columns.defjvp
def _set_columns_jvp(primals, tangents):
    Lt, block, start, ok = primals
    dLt, dblock, _, _ = tangents
    # linear in (Lt, block): the tangent is the same write of the tangents (in XLA, only
    # evaluated where a derivative is asked for)
    return _set_columns(Lt, block, start, ok), _set_columns_xla(dLt, dblock, start, ok)


def set_columns(Lt: jax.Array, block: jax.Array, start, ok, method: str | None = None) -> jax.Array:
    """Columns ``[start, start + k)`` of the upper factor ``Lt`` set to ``block`` where ``ok``.

    The columns of the row-major ``L^T`` are the rows of ``L`` an update appends. ``block``
    rows ``>= start + k`` must be zero, as those of ``Lt`` are (below the diagonal of an upper
    factor): the native kernel writes only rows ``< start + k``, in place (no read of the old
    column, no copy of the buffer under a donated ``jit``); XLA's version reads and writes the
    whole ``(cap, k)`` block. Differentiable in ``Lt`` and ``block``.

    Args:
        Lt: ``(cap, cap)`` upper factor.
        block: ``(cap, k)``, same dtype, zero in rows ``>= start + k``.
        start: int scalar, ``0 <= start <= cap - k``.
        ok: bool scalar; where False, ``Lt`` is returned unchanged.
        method: as in :func:`solve_lower`.

    Returns:
        The new ``(cap, cap)`` factor.
    """
    Lt, block = jnp.asarray(Lt), jnp.asarray(block)
    start = jnp.asarray(start, jnp.int32)
    ok = jnp.asarray(ok, bool)
    if Lt.ndim != 2 or Lt.shape[0] != Lt.shape[1] or block.ndim != 2:
        raise ValueError(
            f"set_columns: Lt (cap, cap) and block (cap, k), got {Lt.shape}, {block.shape}"
        )
    if block.shape[0] != Lt.shape[0] or block.shape[1] > Lt.shape[0]:
        raise ValueError(
            f"set_columns: block must be (cap, k <= cap), got {block.shape} for {Lt.shape}"
        )
    if start.ndim != 0 or ok.ndim != 0:
        raise ValueError("set_columns: start and ok must be scalars")
    if not _use_native(method, Lt, block):
        return _set_columns_xla(Lt, block, start, ok)
    return _set_columns(Lt, block, start, ok)
