"""The posterior at many points, in blocks: the host-side evaluators behind meshes and planning.

The variance costs one triangular solve, ``O(n^2)``, per point, and a surface mesh has thousands
of vertices; how the points are batched and in which precision decides what a mesh or a global
re-plan costs. Host-side functions (not jittable; they call jitted kernels with fixed shapes):

* :func:`shrink` -- the same model in buffers just large enough for its data (one jitted copy);
* :func:`cast` -- the state in another float dtype. float32 halves the solves' cost where the
  values only rank (planning); measured error on the variance ~1e-5 absolute at n = 2000;
* :func:`block_map` -- a jitted batch function over fixed-size blocks, a few dispatched ahead
  so the runtime can overlap them, the last block padded only to a multiple of ``pad_to``;
* :func:`variance_exact` -- ``V = k(x, x) - ||L^{-1} kappa||^2``, one multi-right-hand-side
  solve ``L^{-1} K`` per block of points;
* :func:`variance_lowrank` -- the same with the cross-covariances interpolated from ``r``
  landmarks among the query points (Nyström on the query side, the data's factor exact):
  ``r`` solves instead of one per point, for ``r << m``.

Low rank, in formulas: landmarks ``Z`` are picked by pivoted Cholesky of ``k`` on a subsample of
the queries until the residual variance ``rho(q) = k(q, q) - k_Z(q)^T K_ZZ^{-1} k_Z(q)`` is below
``tol * k(0)``; then ``kappa(q) ~ K_XZ K_ZZ^{-1} k_Z(q)`` and

    V(q) ~ k(q, q) - phi_q^T M phi_q,   phi_q = L_Z^{-1} k_Z(q),
    M = B^T B,   B = L^{-1} K_XZ L_Z^{-T},

exact at the landmarks. Measured: the error is about ``max rho`` (n = 5000 on a sphere, 7470
vertices: ``tol = 2e-7`` gives 566 landmarks and a largest error of 4e-4 of the variance);
queries whose own residual exceeds ``4 tol k(0)`` are evaluated exactly.
"""

from __future__ import annotations

import functools
import os
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.linalg import blas, lapack, solve_triangular

from jaxgpis.gpis.predict import kappa_matrix
from jaxgpis.gpis.types import GPISError, GPISState
from jaxgpis.kernels import imq, matern52, squared_exponential

__all__ = [
    "LowRankInfo",
    "block_map",
    "cast",
    "lower_factor",
    "shrink",
    "solve_rows",
    "variance_exact",
    "variance_lowrank",
]

#: blocks queued per worker thread before the oldest is collected (bounds the memory in flight)
IN_FLIGHT = 2
#: at most this many landmark candidates (their kernel matrix is ``C^2`` float64)
MAX_CANDIDATES = 4096


def block_map(
    fn: Callable[[jax.Array], Any], X, block: int, pad_to: int = 256, in_flight: int = IN_FLIGHT
) -> np.ndarray:
    """``fn`` over blocks of ``X``, concatenated: ``(m, ...) -> (m, ...)`` numpy.

    Full blocks have ``block`` rows; the last one is padded (repeating its last row) only up to
    a multiple of ``pad_to``, so a jitted ``fn`` compiles for at most ``block / pad_to`` shapes
    and little work is wasted. Blocks are evaluated by a small thread pool (one thread per core,
    at most 4; a jitted call releases the GIL, so blocks run on all cores), at most
    ``in_flight`` per worker at a time.
    """
    X = np.asarray(X)
    block, pad_to = int(block), max(int(pad_to), 1)
    if block < 1:
        raise ValueError(f"block_map: block must be >= 1, got {block}")
    m = len(X)
    if m == 0:
        spec = jax.eval_shape(fn, jax.ShapeDtypeStruct((block, *X.shape[1:]), X.dtype))
        return np.empty((0, *spec.shape[1:]), spec.dtype)

    def work(s):
        part = X[s : s + block]
        k = len(part)
        size = block if k == block else min(block, -(-k // pad_to) * pad_to)
        if k < size:
            part = np.concatenate([part, np.repeat(part[-1:], size - k, axis=0)])
        return np.asarray(fn(jnp.asarray(part)))[:k]

    return np.concatenate(_map(work, range(0, m, block), in_flight))


def _map(work: Callable[[int], Any], starts: range, in_flight: int = IN_FLIGHT) -> list:
    """``[work(s) for s in starts]`` on the pool (inline for one item), in order."""
    if len(starts) <= 1:
        return [work(s) for s in starts]
    pool, limit = _pool(), max(1, int(in_flight)) * _workers()
    out, pending = [], deque()
    for s in starts:
        pending.append(pool.submit(work, s))
        if len(pending) >= limit:
            out.append(pending.popleft().result())
    out.extend(f.result() for f in pending)
    return out


@functools.partial(jax.jit, static_argnums=1)
def _shrink(state: GPISState, cap: int) -> GPISState:
    # rows >= n are padding (identity in Lt, zeros elsewhere): the leading cap block is the model
    return state._replace(
        X=state.X[:cap],
        y=state.y[:cap],
        Lt=state.Lt[:cap, :cap],
        w=state.w[:cap],
        coef=None if state.coef is None else state.coef[:cap],
    )


def shrink(state: GPISState, multiple: int = 128) -> GPISState:
    """Host-side: the same model in buffers of the next multiple of ``multiple`` above ``n``.

    Returns ``state`` itself when that would save less than 10 % of the capacity. One jitted
    copy of the leading block (a batch evaluation costs ``O(cap^2)`` per point: the headroom
    is worth dropping before evaluating thousands of points).
    """
    n = int(state.n)
    cap = max(int(np.ceil(max(n, 1) / multiple) * multiple), 1)
    if cap >= 0.9 * state.capacity:
        return state
    return _shrink(state, cap)


def cast(state: GPISState, dtype) -> GPISState:
    """The state with every floating leaf (buffers, parameters, prior) as ``dtype`` (jitted)."""
    dtype = np.dtype(dtype)
    if state.dtype == dtype:
        return state
    return _cast(state, dtype)


@functools.partial(jax.jit, static_argnums=1)
def _cast(state: GPISState, dtype) -> GPISState:
    def conv(a):
        if jnp.issubdtype(a.dtype, jnp.floating):
            return a.astype(dtype)
        return a

    return jax.tree.map(conv, state)


@jax.jit
def _kappa_rows(state: GPISState, X: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(kappa(X)^T (m, cap), k(x, x) (m,))``."""
    p = state.params
    kxx = jax.vmap(lambda x: p.kernel_fn(x, x, p.length_scale))(X)
    return kappa_matrix(state, X).T, kxx


def _workers() -> int:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(4, cores))


_POOL: dict[int, ThreadPoolExecutor] = {}


def _pool() -> ThreadPoolExecutor:
    """The block evaluators' thread pool, one per process (a forked child makes its own)."""
    pid = os.getpid()
    if pid not in _POOL:
        _POOL.clear()
        _POOL[pid] = ThreadPoolExecutor(max_workers=_workers(), thread_name_prefix="jaxgpis-blocks")
    return _POOL[pid]


def lower_factor(state: GPISState) -> np.ndarray:
    """The factor ``L`` as a host array in Fortran order (``Lt`` reinterpreted: no copy), the
    layout LAPACK's triangular solve reads in place."""
    return np.asarray(state.Lt).T


def _block_size(cap: int) -> int:
    # the (cap, block) right-hand side stays around 16 MB in float64; the solve's throughput
    # hardly depends on the block size above ~256 columns (29-32 GFlop/s at n = 2048, measured)
    return int(min(1024, max(256, 2**21 // max(cap, 1) // 256 * 256)))


#: apply an explicit inverse (one ``trtri``) instead of solving when there are more than this
#: many right-hand sides per factor column: a triangular multiply runs at 1.7x the solve's rate
#: (float32: 108 against 64 GFlop/s, float64: 47 against 34, n = 2048, one core, measured)
INVERSE_RATIO = 1.5
#: largest explicit inverse kept (bytes)
INVERSE_MAX_BYTES = 2**27


def solve_rows(state: GPISState, points, fn, block: int | None = None) -> list:
    """``fn(v, kxx)`` for blocks of points, ``v = L^{-1} kappa(P)`` ``(cap, b)``, threaded.

    The kernel rows are evaluated by a jitted function, the triangular solve by SciPy's LAPACK
    on the host (it releases the GIL), so blocks are solved on all cores (at most 4) with one
    BLAS thread each. With more than :data:`INVERSE_RATIO` points per factor column, ``L^{-1}``
    is formed once (``trtri``; ``||L^{-1}|| <= 1 / sigma_n``, so this is as accurate as the
    solve) and applied with a triangular multiply. Returns the ``fn`` results, one per block.
    """
    pts = np.asarray(points, dtype=state.dtype)
    cap = state.capacity
    block = _block_size(cap) if block is None else int(block)
    L = lower_factor(state)
    inv = None
    if len(pts) > INVERSE_RATIO * cap and cap * cap * L.itemsize <= INVERSE_MAX_BYTES:
        trtri, trmm = lapack.get_lapack_funcs("trtri", (L,)), blas.get_blas_funcs("trmm", (L,))
        inv, info = trtri(L, lower=1)
        if info != 0 or not np.all(np.isfinite(np.diagonal(inv))):
            inv = None

    def work(s):
        part = pts[s : s + block]
        k = len(part)
        size = block if k == block else min(block, -(-k // 256) * 256)
        if k < size:
            part = np.concatenate([part, np.repeat(part[-1:], size - k, axis=0)])
        Kt, kxx = _kappa_rows(state, jnp.asarray(part))
        B = np.array(Kt).T  # (cap, size), Fortran order and writable: solved in place
        if inv is None:
            v = solve_triangular(L, B, lower=True, overwrite_b=True, check_finite=False)
        else:
            v = trmm(1.0, inv, B, lower=1, overwrite_b=1)
        return fn(v[:, :k], np.asarray(kxx)[:k])

    return _map(work, range(0, len(pts), block), 1)


def variance_exact(state: GPISState, points, block: int | None = None) -> np.ndarray:
    """Exact posterior variance at many points, in the state's dtype. ``(m, d) -> (m,)``.

    One solve ``L^{-1} K`` per block of ``block`` points (default: by capacity, 256-1024),
    blocks on all cores (:func:`solve_rows`).
    """
    pts = np.asarray(points, dtype=state.dtype)
    if len(pts) == 0:
        return np.zeros((0,), state.dtype)
    parts = solve_rows(
        state, pts, lambda v, kxx: np.maximum(kxx - np.einsum("ij,ij->j", v, v), 0.0), block
    )
    return np.concatenate(parts).astype(state.dtype)


# ----------------------------------------------------------------------------------------------
# low rank on the query side


class LowRankInfo(NamedTuple):
    """Diagnostics of :func:`variance_lowrank`.

    Attributes:
        rank: number of landmarks ``r`` (0 when everything was evaluated exactly).
        candidates: query points the landmarks were picked from.
        max_residual: largest residual ``rho`` over the queries, relative to ``k(0)``.
        exact: number of queries evaluated exactly (residual above ``4 tol``, or every query
            when the low-rank path would not have been cheaper).
        method: ``"lowrank"`` or ``"exact"``.
    """

    rank: int
    candidates: int
    max_residual: float
    exact: int
    method: str


def _np_kernel(state: GPISState):
    """A float64 numpy version of the state's kernel as ``k(d2, l)``, or None if unknown."""
    fn = state.params.kernel_fn
    if fn is imq:
        return lambda d2, l: 1.0 / np.sqrt(d2 + l * l)
    if fn is squared_exponential:
        return lambda d2, l: np.exp(-0.5 * d2 / (l * l))
    if fn is matern52:

        def m52(d2, l):
            s = np.sqrt(5.0 * d2) / l
            return (1.0 + s + 5.0 * d2 / (3.0 * l * l)) * np.exp(-s)

        return m52
    return None


def _sqdist(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    d2 = np.zeros((len(A), len(B)))
    for a in range(A.shape[1]):
        d2 += (A[:, a, None] - B[None, :, a]) ** 2
    return d2


def _voxel_subsample(Q: np.ndarray, spacing: float) -> np.ndarray:
    """Indices of one query per voxel of edge ``spacing`` (the first in index order)."""
    key = np.floor((Q - Q.min(0)) / spacing).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return np.sort(first)


def variance_lowrank(
    state: GPISState,
    points,
    tol: float = 2e-7,
    spacing: float | None = None,
    max_rank: int = 2048,
    block: int = 2048,
    fallback: bool = True,
) -> tuple[np.ndarray, LowRankInfo]:
    """Posterior variance at many points with the cross-covariances interpolated from landmarks.

    See the module docstring for the formulas. The data's factor is used exactly; only
    ``kappa(q)`` is approximated, by kernel interpolation from ``r`` landmarks chosen among the
    queries by pivoted Cholesky (LAPACK ``dpstrf``) until the residual variance is below
    ``tol * k(0)``. Queries with a larger residual, and every query when the exact solve would
    cost less (a flop model: ``m n^2`` against ``r n^2 + 4 r^2 m``), are evaluated exactly
    (:func:`variance_exact`).

    The landmark algebra runs in float64 numpy whatever the state's dtype (it is ill-conditioned
    by design); the ``r`` solves with the data's factor run in the state's dtype.

    Args:
        state: the GPIS (a built-in kernel: IMQ, SE or Matérn-5/2; others are evaluated exactly).
        points: ``(m, d)`` query points, e.g. mesh vertices.
        tol: residual tolerance relative to the prior variance ``k(0)``, in ``(0, 1)``; the
            variance error is about ``tol * k(0)`` (measured).
        spacing: edge of the voxels the landmark candidates are subsampled with (default
            ``l / 8``).
        max_rank: at most this many landmarks (then the tolerance may not be reached; such
            queries fall back to exact).
        block: query points per block of the interpolation.
        fallback: evaluate exactly when that is cheaper (by the flop model); False always
            interpolates (for tests and measurements).

    Returns:
        ``(variance (m,) in the state's dtype, LowRankInfo)``.
    """
    if not (np.isfinite(tol) and 0 < tol < 1):
        raise GPISError(f"variance_lowrank: tol must be in (0, 1), got {tol!r}")
    Q = np.asarray(points, np.float64)
    m, n = len(Q), int(state.n)
    kern = _np_kernel(state)
    if m == 0 or kern is None or n == 0:
        var = variance_exact(state, Q)
        return var, LowRankInfo(0, 0, 0.0, m, "exact")
    ell = float(state.params.length_scale)
    k0 = float(kern(np.zeros(1), ell)[0])
    tol_abs = float(tol) * k0
    # 1. landmarks: pivoted Cholesky of k on a voxel subsample of the queries
    spacing = ell / 8.0 if spacing is None else float(spacing)
    cand = _voxel_subsample(Q, spacing)
    while len(cand) > MAX_CANDIDATES:  # bounds the (C, C) kernel matrix (128 MB)
        spacing *= 1.25
        cand = _voxel_subsample(Q, spacing)
    C = Q[cand]
    Lp, piv, rank, _ = lapack.dpstrf(kern(_sqdist(C, C), ell), lower=1, tol=tol_abs)
    r = int(min(rank, max_rank))
    if fallback and _exact_is_cheaper(state, m, r, len(C)):
        var = variance_exact(state, Q)
        return var, LowRankInfo(r, len(C), 0.0, m, "exact")
    LZ = np.tril(Lp[:r, :r])
    Z = C[piv[:r] - 1]
    # 2. the data side, exact: B = L^{-1} K_XZ L_Z^{-T} (r solves), M = B^T B
    A = np.concatenate(
        solve_rows(state, Z, lambda v, kxx: v.T.astype(np.float64)), axis=0
    )  # (r, cap): rows are (L^{-1} kappa(z))^T
    B = solve_triangular(LZ, A, lower=True, check_finite=False)  # (r, cap) = B^T
    M = B @ B.T
    # 3. the query side: phi = L_Z^{-1} k_Z(q), V = k(q, q) - phi^T M phi, rho = k - |phi|^2
    var = np.empty(m)
    rho = np.empty(m)
    for s in range(0, m, block):
        P = Q[s : s + block]
        phi = solve_triangular(LZ, kern(_sqdist(Z, P), ell), lower=True, check_finite=False)
        rho[s : s + len(P)] = k0 - np.einsum("ij,ij->j", phi, phi)
        var[s : s + len(P)] = k0 - np.einsum("ij,ij->j", phi, M @ phi)
    bad = np.flatnonzero(rho > 4.0 * tol_abs)
    if len(bad):
        var[bad] = variance_exact(state, Q[bad])
    var = np.maximum(var, 0.0).astype(state.dtype)
    return var, LowRankInfo(r, len(C), float(rho.max() / k0), len(bad), "lowrank")


def _exact_is_cheaper(state: GPISState, m: int, r: int, c: int) -> bool:
    """Flop model (float64 equivalents, measured rates folded in): ``m`` exact solves against
    ``r`` solves plus the float64 landmark algebra (pivoted Cholesky, interpolation)."""
    solve = state.capacity**2 * (0.5 if state.dtype == np.float32 else 1.0)
    return m * solve <= r * solve + 4.0 * r * r * m + c * r * r
