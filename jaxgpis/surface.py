"""The estimated surface: zero level set of the GP mean (eq. 1), its mesh, and eq. 8.

Extraction is coarse to fine: the mean is evaluated on a coarse grid first, and the fine grid only
inside coarse cells where the mean changes sign or comes close to zero (plus a one-cell margin);
all other fine samples take the sign of their coarse cell. Marching cubes (scikit-image) runs on
the fine grid, the normals are the GP's own (eq. 5, outwards), and the variance is evaluated only
at the vertices, as one triangular solve with many right-hand sides per block
(:mod:`jaxgpis.gpis.blocks`). For planning, :func:`extract_mesh` can evaluate in float32
(``dtype``) and interpolate the cross-covariances from landmarks (``variance_tol``): see there.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from skimage import measure

from jaxgpis.gpis import (
    GPISError,
    GPISState,
    blocks,
    kappa_matrix,
    prior_rows,
    valid_mask,
    weights,
)
from jaxgpis.io import atomic_write
from jaxgpis.kernels import pairwise_sqdist
from jaxgpis.limits import check_memory
from jaxgpis.numerics import check_number
from jaxgpis.priors import prior_mean

# Bytes per grid sample at the peak of a mesh extraction: the fine values, the parent level's
# 8 corner copies, the refinement masks and marching cubes' own copy (measured arrays, rounded up).
GRID_BYTES_PER_SAMPLE = 24

# Query points per compiled evaluation. Measured for the mean on a 128^3 grid at n = 1000
# (float64, 2 cores): 1.4 s with chunks of ~1k points, 3.6-4 s with 4k-64k (out of cache).
# The (cap, chunk) intermediates are what must stay small: at cap 5120 chunks of 256 are 2x
# faster than 1024 (mean and normals), at cap 2048 512-1024 are equal (see _chunk).
_CHUNK = 1024


def _chunk(chunk: int | None, cap: int) -> int:
    if chunk is not None:
        return int(chunk)
    c = 2 ** int(np.floor(np.log2(max(2**21 // max(cap, 1), 1))))
    return int(min(_CHUNK, max(256, c)))


class SurfaceMesh(NamedTuple):
    """A triangle mesh of the estimated surface (numpy arrays, host side).

    Attributes:
        vertices: ``(V, 3)`` positions.
        faces: ``(F, 3)`` vertex indices, counter-clockwise seen from outside.
        normals: ``(V, 3)`` unit GP normals (eq. 5) at the vertices.
        variance: ``(V,)`` GP variance at the vertices, or None if not computed.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    variance: np.ndarray | None

    @property
    def is_empty(self) -> bool:
        return len(self.faces) == 0

    @property
    def area(self) -> float:
        return float(face_areas(self.vertices, self.faces).sum())


def _empty_mesh(dtype) -> SurfaceMesh:
    return SurfaceMesh(
        np.zeros((0, 3), dtype),
        np.zeros((0, 3), np.int64),
        np.zeros((0, 3), dtype),
        np.zeros((0,), dtype),
    )


@jax.jit
def _mean_chunk(state: GPISState, b: jax.Array, X: jax.Array) -> jax.Array:
    if state.prior is None:
        return state.params.prior_mean + b @ kappa_matrix(state, X)
    # the prior mean function m(x) plus the GP of the residual
    return prior_rows(state.params, state.prior, X) + b @ kappa_matrix(state, X)


@jax.jit
def _normal_chunk(state: GPISState, b: jax.Array, X: jax.Array) -> jax.Array:
    p = state.params
    radial = getattr(p.kernel_fn, "radial", None)
    if radial is not None and state.coef is None:
        # grad mu(x) = sum_i b_i k'(|x - x_i|^2) 2 (x - x_i), with k' by autodiff of the radial
        # profile: two matrix-vector products instead of a reverse pass over the batch
        d2 = pairwise_sqdist(state.X, X)
        dk = jax.vmap(jax.vmap(jax.grad(radial), in_axes=(0, None)), in_axes=(0, None))(
            d2, p.length_scale
        )
        c = jnp.where(valid_mask(state)[:, None], b[:, None] * dk, 0.0)
        g = 2.0 * (X * jnp.sum(c, axis=0)[:, None] - c.T @ state.X)
        if state.prior is not None:
            g = g + jax.vmap(jax.grad(prior_mean, argnums=1), (None, 0))(state.prior, X)
    else:
        # each mean depends on its own point only: the gradient of the sum is the batch of grads
        g = jax.grad(lambda P: jnp.sum(_mean_chunk(state, b, P)))(X)
    return g / jnp.maximum(jnp.linalg.norm(g, axis=-1, keepdims=True), jnp.finfo(g.dtype).tiny)


_weights_jit = jax.jit(weights)  # eager, Lt.T would be materialised before the solve


def compact(state: GPISState, multiple: int = 128) -> GPISState:
    """Host-side: the same model in buffers just large enough for its data.

    Batch evaluation costs ``O(cap^2)`` per point for the variance and ``O(cap)`` for the mean,
    so for a mesh it pays to drop the headroom once (one ``O(cap^2)`` copy) before evaluating
    thousands of points. Returns ``state`` itself when the saving would be small.
    """
    return blocks.shrink(state, multiple)


def evaluate_mean(state: GPISState, points, chunk: int | None = None, b=None) -> np.ndarray:
    """Mean at many points in bounded memory (``chunk`` points per call). ``(m, d) -> (m,)``.

    ``chunk``: None chooses it by capacity (256-1024).

    ``b``: precomputed :func:`~jaxgpis.gpis.weights` (computed here when None).
    """
    pts = np.asarray(points, dtype=state.dtype)
    if len(pts) == 0:
        return np.zeros((0,), state.dtype)
    b = _weights_jit(state) if b is None else b
    return blocks.block_map(lambda P: _mean_chunk(state, b, P), pts, _chunk(chunk, state.capacity))


def evaluate_variance(
    state: GPISState, points, chunk: int | None = 2048, *, dtype=None, tol: float | None = None
) -> np.ndarray:
    """Variance at many points: one multi-right-hand-side solve per chunk. ``(m, d) -> (m,)``.

    Args:
        state: the GPIS (compact it first, see :func:`compact`: the cost is ``O(cap^2)`` per
            point).
        points: ``(m, d)`` query points.
        chunk: points per solve (None: chosen by capacity).
        dtype: evaluation dtype (None: the state's). ``np.float32`` halves the cost where the
            values only rank (measured error about 1e-5 at n = 2000); the result is returned in
            the state's dtype.
        tol: None for the exact variance; a positive number interpolates the cross-covariances
            from landmarks among the points (:func:`jaxgpis.gpis.blocks.variance_lowrank`,
            error about ``tol * k(0)``), far cheaper for many points at large ``n``.
    """
    pts = np.asarray(points, dtype=state.dtype)
    if len(pts) == 0:
        return np.zeros((0,), state.dtype)
    if tol is not None:
        return blocks.variance_lowrank(state, pts, tol)[0]
    ev = state if dtype is None else blocks.cast(state, dtype)
    return blocks.variance_exact(ev, pts.astype(ev.dtype), chunk).astype(state.dtype)


def evaluate_normals(state: GPISState, points, chunk: int | None = None, b=None) -> np.ndarray:
    """Unit GP normals (eq. 5) at many points. ``(m, d) -> (m, d)`` (``chunk`` as for the mean)."""
    pts = np.asarray(points, dtype=state.dtype)
    if len(pts) == 0:
        return np.zeros((0, state.dim), state.dtype)
    b = _weights_jit(state) if b is None else b
    return blocks.block_map(
        lambda P: _normal_chunk(state, b, P), pts, _chunk(chunk, state.capacity)
    )


def grid_axes(bounds, resolution: int, dtype=np.float64) -> list[np.ndarray]:
    """The sample coordinates of the grid :func:`extract_mesh` meshes on: ``resolution`` cells
    (``resolution + 1`` samples) per axis of ``bounds``, ends included."""
    b = np.asarray(bounds)
    return [np.linspace(b[0, a], b[1, a], resolution + 1, dtype=dtype) for a in range(3)]


def _lattice_points(axes, step: int, idx: tuple[np.ndarray, ...]) -> np.ndarray:
    return np.stack([axes[a][idx[a] * step] for a in range(3)], -1)


def evaluate_grid(state: GPISState, bounds, resolution: int, coarse: int = 4, b=None) -> tuple:
    """The mean on a grid of ``resolution`` cells per axis, refined only near the zero level set.

    Starts on the lattice of every ``coarse``-th sample and halves the step until it reaches the
    fine grid; at each coarser level only cells whose corners change sign, or come within half
    their own value range of zero (a local Lipschitz-style margin), are refined; at the last
    level the cells whose corners change sign, and then, until none is left, every fine cell
    with a sign change that still has a corner not evaluated (closure: marching cubes reads
    only exact values). Samples outside refined cells keep the value of their parent lattice
    point, which has the right sign. On the box at n = 2000, resolution 64, this evaluates 35 %
    fewer samples than margins at every level, with the same signs as the dense grid.

    Args:
        state: the GPIS.
        bounds: ``(2, 3)`` lower and upper corner.
        resolution: cells per axis (``resolution + 1`` samples).
        coarse: initial step, a power of two dividing ``resolution`` (reduced until it does);
            1 evaluates every sample.

    Returns:
        ``(values, axes)``: ``(r+1, r+1, r+1)`` array (exact near the surface, a same-signed
        stand-in elsewhere) and the three axis coordinate arrays.
    """
    res = check_grid_resolution(resolution, "evaluate_grid")
    bounds = _check_bounds(bounds)
    axes = grid_axes(bounds, res, state.dtype)
    step = max(int(coarse), 1)
    while step > 1 and res % step:
        step //= 2
    m = res // step + 1
    b = _weights_jit(state) if b is None else b
    idx = np.nonzero(np.ones((m, m, m), bool))
    vals = evaluate_mean(state, _lattice_points(axes, step, idx), b=b).reshape(m, m, m)
    exact = np.ones((m, m, m), bool)
    while step > 1:
        lo, hi = _cell_range(vals)
        slack = 0.5 * (hi - lo) if step > 2 else 0.0
        active = (lo - slack <= 0.0) & (hi + slack >= 0.0)
        step //= 2
        m2 = 2 * (m - 1) + 1
        up = np.arange(m2) // 2
        fine = vals[np.ix_(up, up, up)]  # parent values (same sign outside active cells)
        done = np.zeros((m2, m2, m2), bool)
        done[::2, ::2, ::2] = exact
        want = np.zeros((m2, m2, m2), bool)
        ci, cj, ck = np.nonzero(active)
        for oi in range(3):
            for oj in range(3):
                for ok in range(3):
                    want[2 * ci + oi, 2 * cj + oj, 2 * ck + ok] = True
        new = np.nonzero(want & ~done)
        if len(new[0]):
            fine[new] = evaluate_mean(state, _lattice_points(axes, step, new), b=b)
            done[new] = True
        vals, m, exact = fine, m2, done
    # closure on the fine grid: every corner of a cell with a sign change is evaluated
    while True:
        lo, hi = _cell_range(vals)
        crossing = (lo <= 0.0) & (hi > 0.0)
        need = np.zeros_like(exact)
        for i in (0, 1):
            for j in (0, 1):
                for k in (0, 1):
                    need[i : m - 1 + i, j : m - 1 + j, k : m - 1 + k] |= crossing
        new = np.nonzero(need & ~exact)
        if not len(new[0]):
            break
        vals[new] = evaluate_mean(state, _lattice_points(axes, 1, new), b=b)
        exact[new] = True
    return vals, axes


def check_grid_resolution(resolution, where: str) -> int:
    """``resolution`` as an int ``>= 2``, refused (before anything is allocated) when the grid of
    ``(resolution + 1)^3`` samples would need more than the memory budget
    (:mod:`jaxgpis.limits`, ``GRID_BYTES_PER_SAMPLE`` bytes per sample)."""
    res = check_number(resolution, f"{where}: resolution", lo=2, integer=True, error=GPISError)
    check_memory(
        float(res + 1) ** 3 * GRID_BYTES_PER_SAMPLE,
        f"{where}: resolution {res} ({res + 1}^3 grid samples)",
        "lower resolution",
        error=GPISError,
    )
    return res


def _cell_range(vals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest corner value of every cell of a cubic lattice of samples."""
    m = vals.shape[0]
    lo = hi = vals[: m - 1, : m - 1, : m - 1]
    for i in (0, 1):
        for j in (0, 1):
            for k in (0, 1):
                c = vals[i : m - 1 + i, j : m - 1 + j, k : m - 1 + k]
                lo, hi = np.minimum(lo, c), np.maximum(hi, c)
    return lo, hi


def _check_bounds(bounds) -> np.ndarray:
    b = np.asarray(bounds, dtype=float)
    if b.shape != (2, 3) or not np.all(np.isfinite(b)) or not np.all(b[1] > b[0]):
        raise GPISError(f"bounds must be a finite (2, 3) array with upper > lower, got {bounds!r}")
    return b


def extract_mesh(
    state: GPISState,
    bounds,
    resolution: int = 64,
    with_variance: bool = True,
    coarse: int = 4,
    *,
    dtype=None,
    variance_tol: float | None = None,
) -> SurfaceMesh:
    """Mesh of the estimated surface ``mu_F = 0`` inside ``bounds`` (marching cubes).

    Args:
        state: the GPIS (host-side function; not jittable).
        bounds: ``(2, 3)`` box to mesh.
        resolution: grid cells per axis.
        with_variance: evaluate the vertex variance (the expensive part: ``V n^2`` flops).
        coarse: coarse-grid step (see :func:`evaluate_grid`).
        dtype: evaluation dtype of the mean, the normals and the variance (None: the state's).
            ``np.float32`` for a float64 state halves the cost where the mesh only steers
            (planning); the weights are computed in the state's dtype and the arrays are
            returned in it.
        variance_tol: None for the exact vertex variance; a positive number interpolates the
            cross-covariances from landmarks among the vertices
            (:func:`jaxgpis.gpis.blocks.variance_lowrank`; error about ``variance_tol * k(0)``,
            e.g. ``2e-7`` gives about 1e-6 for the paper's kernel), which costs ``r`` solves
            (a few hundred) instead of one per vertex.

    Returns:
        A :class:`SurfaceMesh`; empty (``mesh.is_empty``) when the mean has no zero crossing in
        the box, e.g. before the first contact.

    Raises:
        GPISError: bad ``bounds`` or ``resolution``, or a grid beyond the memory budget
            (:mod:`jaxgpis.limits`; also a ``MemoryBudgetError``), before anything is allocated.
    """
    if state.dim != 3:
        raise GPISError(f"extract_mesh needs a 3-D GPIS, got dim={state.dim}")
    check_grid_resolution(resolution, "extract_mesh")
    _check_bounds(bounds)
    state = compact(state)
    ev = state if dtype is None else blocks.cast(state, dtype)
    b = _weights_jit(state).astype(ev.dtype)
    values, axes = evaluate_grid(ev, bounds, resolution, coarse, b=b)
    if not (values.min() < 0.0 < values.max()):
        return _empty_mesh(state.dtype)
    spacing = tuple(float(a[1] - a[0]) for a in axes)
    verts, faces, _, _ = measure.marching_cubes(values, level=0.0, spacing=spacing)
    verts = (verts + np.array([a[0] for a in axes])).astype(state.dtype)
    # skimage orients faces by the gradient: with mu growing outwards they are CCW from outside
    faces = faces.astype(np.int64)
    normals = evaluate_normals(ev, verts, b=b).astype(state.dtype)
    var = None
    if with_variance and variance_tol is not None:
        var = blocks.variance_lowrank(ev, verts, variance_tol)[0].astype(state.dtype)
    elif with_variance:
        var = blocks.variance_exact(ev, verts.astype(ev.dtype)).astype(state.dtype)
    return SurfaceMesh(verts, faces, normals, var)


#: evaluation settings of :func:`planning_mesh` (measured in ``benchmarks/planning.py``)
PLAN_DTYPE = np.float32
#: landmark interpolation of the vertex variance from this many observations on: below it the
#: landmarks (about 600-900 for the paper's kernel on a 0.75 m object) save too little
PLAN_LOWRANK_MIN_N = 3000
PLAN_VARIANCE_TOL = 1e-6


def planning_mesh(state: GPISState, bounds, resolution: int = 32) -> SurfaceMesh:
    """The mesh a host-side planner steers by (global re-plans, re-targets, active probing).

    :func:`extract_mesh` with the mean, normals and vertex variance evaluated in float32 (the
    planner only ranks and integrates ``1/a``: measured variance error about 1e-5, 0.3 % of the
    smallest vertex variance at n = 2000) and, from :data:`PLAN_LOWRANK_MIN_N` observations on,
    the vertex variance interpolated from landmarks (``variance_tol`` :data:`PLAN_VARIANCE_TOL`).
    Returns arrays in the state's dtype. Metrics use :func:`extract_mesh` and
    :func:`uncertainty_measure` (exact) instead.
    """
    tol = PLAN_VARIANCE_TOL if int(state.n) >= PLAN_LOWRANK_MIN_N else None
    return extract_mesh(state, bounds, resolution, dtype=PLAN_DTYPE, variance_tol=tol)


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas ``(F,)``."""
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces)
    if len(f) == 0:
        return np.zeros(0)
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)


def check_mesh(mesh: SurfaceMesh, where: str, normals: bool = False) -> None:
    """Refuse a mesh whose vertices (or variance, or with ``normals`` its normals) are not all
    finite, or whose faces index outside its vertices: such a mesh would turn into a NaN
    measure or a file of NaNs.

    Raises:
        GPISError: naming the array and how many entries are bad.
    """
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if V.ndim != 2 or V.shape[1:] != (3,):
        raise GPISError(f"{where}: mesh.vertices must have shape (V, 3), got {V.shape}")
    arrays = [("vertices", V, (3,), True), ("normals", np.asarray(mesh.normals), (3,), normals)]
    if mesh.variance is not None:
        arrays.append(("variance", np.asarray(mesh.variance), (), True))
    for name, a, tail, finite in arrays:
        if a.shape != (len(V), *tail):
            raise GPISError(f"{where}: mesh.{name} has shape {a.shape}, expected {(len(V), *tail)}")
        if finite and not np.all(np.isfinite(a)):
            bad = int(np.sum(~np.isfinite(a).reshape(len(a), -1).all(axis=1)))
            raise GPISError(f"{where}: mesh.{name} must be finite, {bad} of {len(a)} are NaN/inf")
    if F.ndim != 2 or F.shape[1:] != (3,):
        raise GPISError(f"{where}: mesh.faces must have shape (F, 3), got {F.shape}")
    if len(F) and (F.min() < 0 or F.max() >= len(V)):
        raise GPISError(f"{where}: mesh.faces index outside the {len(V)} vertices")


def surface_average(vertices, faces, values) -> float:
    """Area-weighted average of per-vertex ``values`` over a triangle mesh (linear elements).

    Raises:
        GPISError: an empty mesh, or non-finite vertices or values (a NaN is never returned
            as a number).
    """
    V = np.asarray(vertices, dtype=float)
    vals = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(V)):
        raise GPISError("surface_average: the mesh vertices must be finite (NaN/inf found)")
    areas = face_areas(V, faces)
    total = areas.sum()
    if len(areas) == 0 or total <= 0:
        raise GPISError("the mesh is empty: nothing has been touched yet, no surface to integrate")
    if vals.shape != (len(V),) or not np.all(np.isfinite(vals)):
        raise GPISError(f"surface_average: values must be {len(V)} finite numbers, one per vertex")
    vals = vals[np.asarray(faces)].mean(axis=1)
    return float((areas * vals).sum() / total)


def uncertainty_measure(state: GPISState, mesh: SurfaceMesh) -> float:
    """The uncertainty measure U(D) of eq. 8: surface integral of the variance over the area.

    The variance is evaluated from ``state`` at the mesh vertices (reusing ``mesh.variance`` is
    left to :func:`surface_average` if the mesh came from this same state).

    Raises:
        GPISError: for an empty mesh (nothing touched yet), or a mesh with non-finite vertices
            or face indices outside its vertices (checked before any evaluation), or a variance
            that is not finite at some vertex (a corrupted state).
    """
    if mesh.is_empty:
        raise GPISError("uncertainty_measure: the mesh is empty (nothing touched yet)")
    geometry = mesh._replace(variance=None, normals=np.zeros_like(mesh.vertices))
    check_mesh(geometry, "uncertainty_measure")
    var = evaluate_variance(compact(state), mesh.vertices)
    return surface_average(mesh.vertices, mesh.faces, var)


# ----------------------------------------------------------------------------------------------
# files


def _colors(values: np.ndarray | None, n: int) -> np.ndarray:
    """Blue (low) to red (high) vertex colours, uint8 ``(n, 3)``."""
    if values is None or len(values) == 0:
        return np.full((n, 3), 200, np.uint8)
    v = np.asarray(values, float)
    t = (v - v.min()) / max(v.max() - v.min(), 1e-300)
    rgb = np.stack([t, 0.2 * np.ones_like(t), 1.0 - t], -1)
    return (255 * rgb).round().astype(np.uint8)


def _finite_normals(normals: np.ndarray) -> np.ndarray:
    """Normals with the undefined ones (non-finite) written as the zero vector."""
    n = np.asarray(normals, dtype=float)
    return np.where(np.isfinite(n).all(axis=1, keepdims=True), n, 0.0)


def write_ply(path, mesh: SurfaceMesh) -> Path:
    """Write an ASCII PLY with vertex normals, the variance as a float property and as colour.

    The file is written atomically (a temporary file renamed over ``path``,
    :func:`jaxgpis.io.atomic_write`): a failed write leaves ``path`` as it was. Undefined
    (non-finite) normals are written as ``0 0 0``.

    Raises:
        GPISError: an empty mesh, or non-finite vertices or variance, or faces outside the
            vertices (nothing is written).
    """
    if mesh.is_empty:
        raise GPISError("write_ply: the mesh is empty")
    check_mesh(mesh, "write_ply")
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    N = _finite_normals(mesh.normals)
    var = mesh.variance if mesh.variance is not None else np.zeros(len(V))
    col = _colors(mesh.variance, len(V))
    head = [
        "ply",
        "format ascii 1.0",
        "comment jaxgpis GPIS surface; quality = GP variance",
        f"element vertex {len(V)}",
        "property float x",
        "property float y",
        "property float z",
        "property float nx",
        "property float ny",
        "property float nz",
        "property float quality",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        f"element face {len(F)}",
        "property list uchar int vertex_indices",
        "end_header",
    ]

    def write(tmp: Path) -> None:
        with tmp.open("w") as fh:
            fh.write("\n".join(head) + "\n")
            for p, nrm, q, c in zip(V, N, var, col, strict=True):
                fh.write(
                    f"{p[0]:.6g} {p[1]:.6g} {p[2]:.6g} {nrm[0]:.5g} {nrm[1]:.5g} {nrm[2]:.5g} "
                    f"{q:.6g} {c[0]} {c[1]} {c[2]}\n"
                )
            for f in F:
                fh.write(f"3 {f[0]} {f[1]} {f[2]}\n")

    return atomic_write(path, write)


def write_obj(path, mesh: SurfaceMesh) -> Path:
    """Write an OBJ with per-vertex colour (the common ``v x y z r g b`` extension) and normals.

    Atomic and checked like :func:`write_ply` (undefined normals written as ``0 0 0``).

    Raises:
        GPISError: an empty mesh, or non-finite vertices or variance, or faces outside the
            vertices (nothing is written).
    """
    if mesh.is_empty:
        raise GPISError("write_obj: the mesh is empty")
    check_mesh(mesh, "write_obj")
    col = _colors(mesh.variance, len(mesh.vertices)) / 255.0
    N = _finite_normals(mesh.normals)

    def write(tmp: Path) -> None:
        with tmp.open("w") as fh:
            fh.write("# jaxgpis GPIS surface; vertex colour = GP variance (blue low, red high)\n")
            for p, c in zip(mesh.vertices, col, strict=True):
                fh.write(f"v {p[0]:.6g} {p[1]:.6g} {p[2]:.6g} {c[0]:.4f} {c[1]:.4f} {c[2]:.4f}\n")
            for nrm in N:
                fh.write(f"vn {nrm[0]:.5g} {nrm[1]:.5g} {nrm[2]:.5g}\n")
            for f in np.asarray(mesh.faces) + 1:
                fh.write(f"f {f[0]}//{f[0]} {f[1]}//{f[1]} {f[2]}//{f[2]}\n")

    return atomic_write(path, write)
