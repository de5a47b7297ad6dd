"""Dense tactile streams with bounded memory: a grid of local GPIS cells as one batched pytree.

Sensors like GelSight report hundreds of contact points per frame; one exact GPIS over all of
them grows without bound (``O(n^2)`` memory, ``O(n^2)`` per update). Here space is partitioned
into a fixed grid of cells over a box ``[lo, hi]``; each cell is a fixed-capacity
:class:`~jaxgpis.gpis.GPISState` and all cells are stacked into ONE pytree (leading axis =
cells), so memory is ``cells * capacity^2`` whatever the number of samples.

* **Cells.** Cell ``(i, j, k)`` owns the box ``lo + [i, i+1] h`` (``h = (hi - lo) / cells``)
  grown by ``overlap * h`` on every side (its *overlapped box*; ``overlap`` in ``(0, 0.5]``). A
  sample is added to every cell whose overlapped box contains it, so neighbours share the data
  near their border and a sample touches at most ``2^d`` cells.
* **Bounded memory, information-based forgetting.** A sample closer than ``spacing`` to a datum
  the cell already holds is skipped (``O(capacity)`` distance test; a point that close carries
  little information: the posterior variance there is already near its floor). When a cell is
  full, ``when_full="oldest"`` removes its oldest observation (``remove(0)``, one ``O(cap^2)``
  downdate) before the new one is added, a sliding window; ``when_full="drop"`` drops the sample.
  Every sample costs at most ``2^d`` cell updates of ``O(cap^2)`` each: the per-sample latency is
  bounded, independent of how many samples came before.
* **Blended prediction.** The mean and variance are ``sum_c w_c(x) f_c(x)`` with a partition of
  unity: ``w_c`` is the product over axes of 1-D weights that are 1 inside the cell, ramp with a
  quintic smoothstep (C2) across the ``2 * overlap * h`` wide band around each border and are
  0 outside the overlapped box (so a cell's weight vanishes before its data end). The weights
  sum to exactly 1, and mean and variance are continuous (C2) across borders. Outside the box the
  boundary cells extrapolate.

Everything is pure and jittable. :func:`stream_add` is one jitted call per frame with the
stream donated: a ``lax.scan`` over the samples; per sample, one ``vmap`` of
:func:`~jaxgpis.gpis.add` (and, for full cells, of :func:`~jaxgpis.gpis.remove`) over all cells,
where the cells that do not take the sample see ``n = 0`` and a rejected argument, so only the
taking cells' solves run and every factor is updated in place (no copy of a cell); the whole
update is skipped (``lax.cond``) when no cell takes the sample. Per-sample cost:
``O(sum of n_c^2 over the <= 2^d taking cells + n_cells * capacity)``.
:func:`stream_mean` evaluates, per chunk of queries, only the cells with a nonzero weight
there; :func:`stream_predict` adds the variance (one masked multi-right-hand-side solve per cell,
``O(n_cells cap^2 m)``: use it for a few thousand points, the mean alone for grids).

Samples that cannot be used are counted, never silently lost: ``n_outside`` (outside the
box), ``n_nonfinite`` (NaN/inf), ``n_skipped`` (spacing), ``n_dropped_full``
(``when_full="drop"``), ``n_evicted`` (oldest observations removed), ``n_rejected`` (cell
updates the GP refused, e.g. a bad pivot).

Value observations with the constant prior mean only (no gradient rows, no prior function).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxgpis.gpis.factor import init, valid_mask, weights
from jaxgpis.gpis.predict import predict
from jaxgpis.gpis.types import GPISError, GPISParams, GPISState, Status
from jaxgpis.gpis.update import add, remove
from jaxgpis.kernels import kernel_vector
from jaxgpis.numerics import check_number, check_vector, is_concrete

__all__ = [
    "Stream",
    "StreamParams",
    "cell_boxes",
    "cell_of",
    "init_stream",
    "partition_weights",
    "stream_add",
    "stream_bytes",
    "stream_mean",
    "stream_predict",
]

WHEN_FULL = ("oldest", "drop")


@dataclasses.dataclass(frozen=True)
class StreamParams:
    """Static layout of a :class:`Stream` (hashable; part of the pytree structure, no leaves).

    Attributes:
        cells_per_axis: number of cells along each axis (``d`` ints >= 1).
        capacity: observations per cell (fixed).
        overlap: how far each cell's box extends past its border, as a fraction of the cell
            width, in ``(0, 0.5]``.

    The forgetting rules (``spacing``, ``when_full``) are data of the :class:`Stream`, not part
    of its structure: changing them does not recompile :func:`stream_add`.
    """

    cells_per_axis: tuple[int, ...]
    capacity: int
    overlap: float = 0.5

    @property
    def dim(self) -> int:
        return len(self.cells_per_axis)

    @property
    def n_cells(self) -> int:
        return math.prod(self.cells_per_axis)


jax.tree_util.register_static(StreamParams)


class Stream(NamedTuple):
    """The streaming model (a pytree): the stacked cells, the box and the sample counters.

    Attributes:
        cells: :class:`~jaxgpis.gpis.GPISState` with a leading axis of ``n_cells`` on every
            leaf (cell ``(i, j, k)`` at ``np.ravel_multi_index((i, j, k), cells_per_axis)``).
        lo, hi: ``(d,)`` corners of the box.
        n_seen: int32, samples offered so far.
        n_outside: int32, samples dropped because they lie outside ``[lo, hi]``.
        n_nonfinite: int32, samples dropped for a NaN/inf coordinate or target.
        n_skipped: int32, cell insertions skipped by the ``spacing`` rule.
        n_dropped_full: int32, cell insertions dropped by a full cell (``when_full="drop"``).
        n_evicted: int32, oldest observations removed from full cells (``"oldest"``).
        n_rejected: int32, cell insertions refused by the GP (``add``'s status, e.g. BAD_PIVOT).
        spacing: scalar, skip a sample closer than this (units of ``X``) to a datum of a cell it
            would go to; 0 keeps every sample.
        slide: bool scalar, True for ``when_full="oldest"`` (a full cell removes its oldest
            observation first: a sliding window), False for ``"drop"`` (a full cell takes no
            more samples; counted in ``n_dropped_full``).
        config: the static :class:`StreamParams`.
    """

    cells: GPISState
    lo: jax.Array
    hi: jax.Array
    n_seen: jax.Array
    n_outside: jax.Array
    n_nonfinite: jax.Array
    n_skipped: jax.Array
    n_dropped_full: jax.Array
    n_evicted: jax.Array
    n_rejected: jax.Array
    spacing: jax.Array
    slide: jax.Array
    config: StreamParams


_COUNTERS = (
    "n_seen",
    "n_outside",
    "n_nonfinite",
    "n_skipped",
    "n_dropped_full",
    "n_evicted",
    "n_rejected",
)


def init_stream(
    params: GPISParams,
    lo,
    hi,
    cells_per_axis,
    capacity: int,
    overlap: float = 0.5,
    spacing: float = 0.0,
    when_full: str = "oldest",
    dtype=None,
) -> Stream:
    """An empty stream of ``prod(cells_per_axis)`` cells, each an empty GPIS of ``capacity``.

    Args:
        params: GP hyperparameters shared by all cells.
        lo, hi: ``(d,)`` corners of the box (finite, ``hi > lo``).
        cells_per_axis: an int (same on every axis) or ``d`` ints >= 1.
        capacity: observations per cell, >= 1.
        overlap: see :class:`StreamParams`, in ``(0, 0.5]``. The default 0.5 lets every cell
            see a full cell width of context past its borders: with 0.25 on a YCB box
            (``benchmarks/streaming.py``) cells that saw only part of the surface reverted to
            the prior (free space) inside the object and the blend grew a spurious surface
            there (Hausdorff 82 mm against 50 mm).
        spacing: see :class:`Stream`, >= 0.
        when_full: ``"oldest"`` or ``"drop"`` (see :class:`Stream`).
        dtype: float dtype (default: JAX's default float).

    Raises:
        ValueError: a bad argument (the message names it and its allowed range).
    """
    dtype = jnp.dtype(dtype) if dtype is not None else jnp.result_type(float)
    d = int(np.size(lo)) if np.ndim(lo) == 1 and np.size(lo) >= 1 else 3
    lo_np = check_vector(lo, "init_stream: lo", size=d)
    hi_np = check_vector(hi, "init_stream: hi", size=d)
    if not np.all(hi_np > lo_np):
        raise ValueError(f"init_stream: hi must exceed lo on every axis, got {lo_np}, {hi_np}")
    if np.ndim(cells_per_axis) == 0:
        cells_per_axis = (cells_per_axis,) * d
    if len(cells_per_axis) != d:
        raise ValueError(f"init_stream: cells_per_axis must have {d} entries, got {cells_per_axis}")
    cpa = tuple(
        int(check_number(c, "init_stream: cells_per_axis", lo=1, integer=True))
        for c in cells_per_axis
    )
    capacity = int(check_number(capacity, "init_stream: capacity", lo=1, integer=True))
    overlap = float(check_number(overlap, "init_stream: overlap", lo=0, lo_open=True, hi=0.5))
    spacing = float(check_number(spacing, "init_stream: spacing", lo=0))
    if when_full not in WHEN_FULL:
        raise ValueError(f"init_stream: when_full must be one of {WHEN_FULL}, got {when_full!r}")
    config = StreamParams(cpa, capacity, overlap)
    one = init(params, capacity, d, dtype)
    cells = jax.tree.map(lambda a: jnp.repeat(a[None], config.n_cells, axis=0), one)
    counters = {f: jnp.zeros((), jnp.int32) for f in _COUNTERS}  # distinct buffers (donation)
    return Stream(
        cells=cells,
        lo=jnp.asarray(lo_np, dtype),
        hi=jnp.asarray(hi_np, dtype),
        spacing=jnp.asarray(spacing, dtype),
        slide=jnp.asarray(when_full == "oldest"),
        config=config,
        **counters,
    )


# ----------------------------------------------------------------------------------------------
# geometry


def _smoothstep(s):
    s = jnp.clip(s, 0.0, 1.0)
    return jnp.clip(s * s * s * (s * (6.0 * s - 15.0) + 10.0), 0.0, 1.0)


def _axis_weight(t, j, nc: int, ov: float):
    """1-D partition-of-unity weight of cell ``j`` (of ``nc``) at ``t = (x - lo) / h``."""
    left = jnp.where(j == 0, 1.0, _smoothstep((t - j + ov) / (2 * ov)))
    right = jnp.where(j == nc - 1, 1.0, 1.0 - _smoothstep((t - j - 1 + ov) / (2 * ov)))
    inside = (j >= 0) & (j < nc)
    return jnp.where(inside, left * right, 0.0)


def _corners(stream: Stream, x):
    """The ``2^d`` candidate cells of a point and, per cell, its weight and box membership.

    Returns ``(idx, weight, member)``, each ``(2^d,)``: linear cell index (clipped into range),
    partition-of-unity weight, and whether ``x`` lies in the cell's overlapped box.
    """
    cfg = stream.config
    nc = jnp.asarray(cfg.cells_per_axis)
    h = (stream.hi - stream.lo) / nc
    t = (x - stream.lo) / h
    base = jnp.clip(jnp.floor(t), 0, nc - 1).astype(jnp.int32)
    u = t - base
    nb = jnp.where(u < 0.5, base - 1, base + 1)
    ov = cfg.overlap
    cand = jnp.stack([base, nb])  # (2, d)
    sizes = list(enumerate(cfg.cells_per_axis))
    w_axis = jnp.stack(
        [jnp.stack([_axis_weight(t[a], cand[s, a], n, ov) for a, n in sizes]) for s in (0, 1)]
    )  # (2, d)
    in_axis = jnp.stack(
        [
            (cand[s] >= 0) & (cand[s] < nc) & (t > cand[s] - ov) & (t < cand[s] + 1 + ov)
            for s in (0, 1)
        ]
    )  # (2, d)
    d = cfg.dim
    bits = np.array([[(k >> a) & 1 for a in range(d)] for k in range(2**d)])  # (2^d, d)
    ax = np.arange(d)
    ijk = cand[bits, ax]  # (2^d, d)
    weight = jnp.prod(w_axis[bits, ax], axis=1)
    member = jnp.all(in_axis[bits, ax], axis=1)
    idx = jnp.ravel_multi_index(tuple(jnp.clip(ijk, 0, nc - 1).T), cfg.cells_per_axis, mode="clip")
    return idx, weight, member


def partition_weights(stream: Stream, Xq) -> jax.Array:
    """The partition-of-unity weights of every cell at ``(m, d)`` points: ``(m, n_cells)``.

    Rows sum to 1; a cell's weight is 0 outside its overlapped box. (Dense: for inspection and
    tests; the predictions use only the ``2^d`` nonzero entries of each row.)
    """
    return _weights_jit(stream, _queries(stream, Xq, "partition_weights"))


def _weights_impl(stream: Stream, Xq) -> jax.Array:
    def one(x):
        idx, w, _ = _corners(stream, x)
        return jnp.zeros(stream.config.n_cells, w.dtype).at[idx].add(w)

    return jax.vmap(one)(Xq)


_weights_jit = jax.jit(_weights_impl)


def cell_boxes(stream: Stream) -> tuple[np.ndarray, np.ndarray]:
    """The overlapped box of every cell as ``(lo, hi)`` arrays of shape ``(n_cells, d)``."""
    cfg = stream.config
    nc = np.asarray(cfg.cells_per_axis)
    lo, hi = np.asarray(stream.lo, float), np.asarray(stream.hi, float)
    h = (hi - lo) / nc
    ijk = np.stack(np.unravel_index(np.arange(cfg.n_cells), cfg.cells_per_axis), -1)
    return lo + (ijk - cfg.overlap) * h, lo + (ijk + 1 + cfg.overlap) * h


def stream_bytes(stream: Stream) -> int:
    """Total bytes of the stream's arrays (constant: it never grows with the samples)."""
    return int(sum(np.dtype(a.dtype).itemsize * a.size for a in jax.tree.leaves(stream)))


# ----------------------------------------------------------------------------------------------
# ingestion


def _cell(cells: GPISState, c) -> GPISState:
    return jax.tree.map(lambda a: a[c], cells)


def _masked(update, cells: GPISState, mask, *args) -> GPISState:
    """``update`` (``add`` or ``remove``) of the cells where ``mask``, in place, under ``vmap``.

    The other cells see a view with ``n = 0`` and an argument the update rejects (a NaN point,
    or index 0 of an empty cell), so their solves read nothing and their buffers are written
    back unchanged; their ``n``, ``status`` and ``n_rejected`` are then restored. The cost is
    that of the masked cells' updates plus ``O(n_cells * capacity)``.
    """
    view = cells._replace(n=jnp.where(mask, cells.n, 0))
    new = jax.vmap(update)(view, *args)
    keep = {f: jnp.where(mask, getattr(new, f), getattr(cells, f)) for f in _CELL_COUNTS}
    return new._replace(**keep)


_CELL_COUNTS = ("n", "status", "n_rejected")


def _insert(stream: Stream, x, y) -> Stream:
    cfg = stream.config
    cells = stream.cells
    C, cap = cfg.n_cells, cfg.capacity
    finite = jnp.isfinite(x).all() & jnp.isfinite(y)
    inside = finite & jnp.all((x >= stream.lo) & (x <= stream.hi))
    idx, _, member_k = _corners(stream, jnp.where(finite, x, stream.lo))
    member = jnp.zeros(C, bool).at[idx].max(member_k & inside)  # (C,)
    # per coordinate: XLA:CPU vectorises this ~13x better than a sum over a last axis of 3
    d2 = sum((cells.X[..., a] - x[a]) ** 2 for a in range(cfg.dim))  # (C, cap)
    held = jnp.arange(cap) < cells.n[:, None]
    near = jnp.any(held & (d2 < stream.spacing**2), axis=1)
    go = member & ~near
    full = cells.n >= cap
    do = go & (~full | stream.slide)
    dropped = jnp.sum(go & full & ~stream.slide, dtype=jnp.int32)
    evict = do & full
    evicted = jnp.sum(evict, dtype=jnp.int32)
    first = jnp.zeros(C, jnp.int32)
    cells = lax.cond(evict.any(), lambda c: _masked(remove, c, evict, first), lambda c: c, cells)
    xs = jnp.where(do[:, None], x, jnp.nan)
    ys = jnp.broadcast_to(y, (C,))
    cells = lax.cond(do.any(), lambda c: _masked(add, c, do, xs, ys), lambda c: c, cells)
    rejected = jnp.sum(do & (cells.status != Status.OK), dtype=jnp.int32)
    return stream._replace(
        cells=cells,
        n_seen=stream.n_seen + 1,
        n_outside=stream.n_outside + (finite & ~inside),
        n_nonfinite=stream.n_nonfinite + ~finite,
        n_skipped=stream.n_skipped + jnp.sum(member & near, dtype=jnp.int32),
        n_dropped_full=stream.n_dropped_full + dropped,
        n_evicted=stream.n_evicted + evicted,
        n_rejected=stream.n_rejected + rejected,
    )


def _add_frame(stream: Stream, X, y) -> Stream:
    X = X.astype(stream.lo.dtype)
    y = y.astype(stream.lo.dtype)

    def step(s, xy):
        return _insert(s, *xy), None

    return lax.scan(step, stream, (X, y))[0]


_add_frame_jit = jax.jit(_add_frame, donate_argnums=0)


def _frame(stream: Stream, X, y, where: str):
    d = stream.config.dim
    X = jnp.asarray(X)
    y = jnp.asarray(y)
    if X.ndim != 2 or X.shape[1] != d:
        raise ValueError(f"{where}: X_batch must have shape (k, {d}), got {X.shape}")
    if y.shape != (X.shape[0],):
        raise ValueError(f"{where}: y_batch must have shape ({X.shape[0]},), got {y.shape}")
    return X, y


def stream_add(stream: Stream, X_batch, y_batch) -> Stream:
    """Add one frame of ``k`` samples (``(k, d)`` points, ``(k,)`` targets) to the stream.

    Eagerly this is one jitted call with the stream DONATED (its buffers are updated in place;
    do not use the old ``stream`` afterwards); under ``jit`` it traces inline. Each distinct
    frame size compiles once: keep frames the same size. Each sample goes
    to every cell whose overlapped box contains it (at most ``2^d``), subject to the ``spacing``
    and ``when_full`` rules; samples that go nowhere are counted (see :class:`Stream`), never
    raised on inside ``jit``.

    Raises:
        ValueError: ``X_batch`` / ``y_batch`` of the wrong shape (also inside ``jit``).
    """
    X, y = _frame(stream, X_batch, y_batch, "stream_add")
    if X.shape[0] == 0:
        return stream
    if is_concrete(stream, X, y):
        return _add_frame_jit(stream, X, y)
    return _add_frame(stream, X, y)


# ----------------------------------------------------------------------------------------------
# prediction


def _queries(stream: Stream, Xq, where: str) -> jax.Array:
    Xq = jnp.asarray(Xq)
    d = stream.config.dim
    if Xq.ndim != 2 or Xq.shape[1] != d:
        raise ValueError(f"{where}: Xq must have shape (m, {d}), got {Xq.shape}")
    return Xq.astype(stream.lo.dtype)


def _mean_impl(stream: Stream, Xq, chunk: int) -> jax.Array:
    cells = stream.cells
    B = jax.vmap(weights)(cells)  # (C, cap)
    B = jnp.where(jax.vmap(valid_mask)(cells), B, 0.0)
    p = jax.tree.map(lambda a: a[0], cells.params)

    def block(Xc):  # (k, d) -> (k,)
        W = _weights_impl(stream, Xc)  # (k, C)

        def per_cell(acc, c):
            def contrib(acc):
                Xcell = cells.X[c]
                K = jax.vmap(lambda x: kernel_vector(p.kernel_fn, x, Xcell, p.length_scale))(Xc)
                return acc + W[:, c] * (p.prior_mean + K @ B[c])

            return lax.cond(jnp.any(W[:, c] > 0), contrib, lambda acc: acc, acc), None

        mu = lax.scan(per_cell, jnp.zeros(Xc.shape[0], Xc.dtype), jnp.arange(W.shape[1]))[0]
        return mu + jnp.where(jnp.isfinite(Xc).all(axis=1), 0.0, jnp.nan)

    return _chunked(block, Xq, chunk)


def _chunked(f, Xq, chunk: int):
    m = Xq.shape[0]
    if m <= chunk:
        return f(Xq)
    pad = (-m) % chunk
    Xp = jnp.concatenate([Xq, jnp.broadcast_to(Xq[:1], (pad, Xq.shape[1]))])
    out = lax.map(f, Xp.reshape(-1, chunk, Xq.shape[1]))
    return out.reshape(-1)[:m]


_mean_jit = jax.jit(_mean_impl, static_argnums=2)


def stream_mean(stream: Stream, Xq, chunk: int = 512) -> jax.Array:
    """Blended posterior mean at ``(m, d)`` points, ``(m,)`` (NaN where a coordinate is NaN).

    The points are taken ``chunk`` at a time; each cell with a nonzero weight somewhere in the
    chunk evaluates its mean there (``K @ G^{-1}(y - m)``, the weights computed once per call)
    and the others are skipped, so spatially coherent queries (grids, lines) cost about
    ``O(2^d cap)`` per point, like an exact model of ``2^d cap`` observations; scattered ones
    up to ``O(n_cells cap)``.

    Raises:
        ValueError: ``Xq`` is not ``(m, d)`` or ``chunk`` < 1.
    """
    Xq = _queries(stream, Xq, "stream_mean")
    chunk = int(check_number(chunk, "stream_mean: chunk", lo=1, integer=True))
    if is_concrete(stream, Xq):
        return _mean_jit(stream, Xq, chunk)
    return _mean_impl(stream, Xq, chunk)


def _predict_impl(stream: Stream, Xq):
    W = _weights_impl(stream, Xq)  # (m, C)

    def per_cell(args):
        cell, w = args
        mu, var = predict(cell, Xq)
        return jnp.where(w > 0, w * mu, 0.0), jnp.where(w > 0, w * var, 0.0)

    mu, var = lax.map(per_cell, (stream.cells, W.T))
    bad = jnp.where(jnp.isfinite(Xq).all(axis=1), 0.0, jnp.nan)
    return mu.sum(0) + bad, var.sum(0) + bad


_predict_jit = jax.jit(_predict_impl)


def stream_predict(stream: Stream, Xq) -> tuple[jax.Array, jax.Array]:
    """Blended posterior mean and variance at ``(m, d)`` points, each ``(m,)``.

    Each cell predicts all ``m`` points with one multi-right-hand-side solve and its weights mask
    the result (``lax.map`` over cells): cost ``O(n_cells cap^2 m)``, memory ``O(cap m)`` per
    cell. For large grids use :func:`stream_mean` (no variance, ``O(2^d cap)`` per point).

    Raises:
        ValueError: ``Xq`` is not ``(m, d)``.
    """
    Xq = _queries(stream, Xq, "stream_predict")
    if is_concrete(stream, Xq):
        return _predict_jit(stream, Xq)
    return _predict_impl(stream, Xq)


def cell_of(stream: Stream, i) -> GPISState:
    """Cell ``i`` (linear index) as an ordinary :class:`~jaxgpis.gpis.GPISState` (a copy)."""
    n = stream.config.n_cells
    if not 0 <= int(i) < n:
        raise GPISError(f"cell_of: i must be in [0, {n}), got {i}")
    return _cell(stream.cells, int(i))
