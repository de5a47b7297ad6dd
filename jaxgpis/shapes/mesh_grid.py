"""The acceleration index of a large mesh's SDF: a distance grid over per-cell octrees of faces.

``build_distance_grid`` (host: numpy and jitted float64 kernels of one compiled size) covers the
mesh's bounding box plus ``band + 3 cell`` with cubic cells. Every *band* cell (one that may hold
a point within ``band`` of the surface) is the root of an octree whose *exact* leaves each list
the faces that can hold the closest surface point of some point in the leaf; a leaf listing more
than ``max_candidates`` faces is split into 8 (down to ``max_depth`` levels), and a leaf that
holds no point within ``band`` is *coarse* (no list). The lists are stored back to back (CSR),
and a query reads a fixed window of ``K`` (the longest list) entries from its leaf's start: the
entries past the leaf's own list belong to other leaves, which only adds faces to the minimum,
so the window needs no mask, and every query of a batch does the same work. Elsewhere the SDF
is the trilinear interpolant of signed node distances: exact at the band cells' corners, upper
bounds within ``cell`` at the other nodes; the interpolant is within ``(1 + sqrt 3) cell`` of
the distance (measured: 0.35 cell) and has its sign.

``grid_sdf`` evaluates it for one body-frame point, written for ``jit``/``vmap``/``grad``: the
tables are the arguments it is given (the ``Mesh``'s pytree leaves), never constants. The
distances of the window use ``triangles.frame_dist2`` (per-face frames: about 60 flops and no
division per face).

Candidate culling (a face can be the nearest one for a point of box B only if it comes within
``U(B)`` of B, with ``U(B)`` an upper bound on the distance anywhere in B): the lower bound of a
face is the largest of (its distance from B's centre) - (B's half diagonal), the distance between
B and the face's bounding box, and the distance between B and the face's plane; ``U(B)`` is the
least of the parent's, (the nearest face's distance from the centre) + (the half diagonal) and
the farthest corner's distance from that nearest face (the distance to one face is convex, so its
maximum over B is at a corner). The band cells are found coarse to fine over blocks of 2^L cells
and children are culled from their parent's list, so no pair is tested twice at one level.

``build_index`` adds the face data a query reads and a disk cache (``cache_dir``): one ``.npz``
per mesh and settings, keyed by the sha256 of the vertices, faces, settings and this module's
source, written atomically (temporary file, fsync, rename), checked structurally when read
(a damaged or foreign file is rebuilt, never trusted).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis.io import atomic_write
from jaxgpis.numerics import safe_norm
from jaxgpis.shapes.triangles import (
    PAIR_CHUNK,
    closest_point_feature,
    face_table,
    frame_dist2,
    frame_table,
    padded_chunk,
    pair_chunks,
    pair_dist2,
    pseudo_normals,
    tri_geom,
    winding_number,
)

__all__ = [
    "GRID_TABLES",
    "GRID_VERSION",
    "MAX_CANDIDATES",
    "MAX_DEPTH",
    "build_distance_grid",
    "build_index",
    "cache_dir",
    "grid_sdf",
    "index_key",
]

GRID_VERSION = 2
"""Layout version of the dict ``build_distance_grid`` returns (part of the disk-cache key)."""

MAX_CANDIDATES = 256
"""Default bound on the faces listed per octree leaf (a leaf with more is split): a query reads
about this many faces (the longest list), so the cost of a query follows it."""

MAX_DEPTH = 5
"""Default maximum octree depth below a grid cell (leaves down to ``cell / 32``)."""


@jax.jit
def _bounds_kernel(c, h, table, fi):
    """Lower bounds and centre distances of (box, face) pairs (float64; see the module doc):
    box centres ``c`` (M, 3) and half edges ``h`` (M,), faces ``fi`` (M,) of ``table`` (F, 24),
    rows of the frame (``frame_table``) and the bounding box (lower, upper corner)."""
    f = table[fi]
    d = jnp.sqrt(frame_dist2(c.T, f[:, :18].T))
    sph = d - jnp.sqrt(3.0) * h
    hb = h[:, None]
    gap = jnp.maximum(jnp.maximum(f[:, 18:21] - (c + hb), (c - hb) - f[:, 21:24]), 0)
    n = f[:, 9:12]
    plane = jnp.abs(jnp.sum(n * (c - f[:, 0:3]), 1)) - h * jnp.sum(jnp.abs(n), 1)
    return jnp.maximum(jnp.maximum(sph, jnp.sqrt(jnp.sum(gap * gap, 1))), plane), d


def _pair_bounds(C, H, table, bi, fi) -> tuple[np.ndarray, np.ndarray]:
    lb, d = np.empty(len(bi)), np.empty(len(bi))
    bc, bh, bf = np.zeros((PAIR_CHUNK, 3)), np.zeros(PAIR_CHUNK), np.zeros(PAIR_CHUNK, np.int32)
    with jax.enable_x64(True):
        for s, e in pair_chunks(len(bi)):
            b = bi[s:e]
            bf[: e - s], bf[e - s :] = fi[s:e], 0
            lo, dist = _bounds_kernel(padded_chunk(C, b, bc), padded_chunk(H, b, bh), table, bf)
            lb[s:e], d[s:e] = np.asarray(lo)[: e - s], np.asarray(dist)[: e - s]
    return lb, d


_CORNERS = np.array([[i, j, k] for k in (0, 1) for j in (0, 1) for i in (0, 1)], float)  # octant


def _gather(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Flat indices of the segments ``[starts[b], starts[b] + counts[b])``, back to back."""
    off = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.repeat(starts, counts) + off


def _filter(C, H, Up, starts, counts, flat, faces, tri, tol):
    """Cull the faces ``flat[starts[b] : starts[b] + counts[b]]`` of every box b (centre C,
    half edge H, parent's upper bound Up).

    Returns ``(counts, faces, U, lbmin)``: the culled lists (back to back, in box order), the
    upper bound U per box and the least face lower bound per box.
    """
    B = len(C)
    bi = np.repeat(np.arange(B), counts)
    fi = flat[_gather(starts, counts)]
    lb, d = _pair_bounds(C, H, faces, bi, fi)
    seg = np.cumsum(counts) - counts
    dmin = np.minimum.reduceat(d, seg)
    best = np.empty(B, np.int64)  # a nearest face per box
    at = np.flatnonzero(d == dmin[bi])
    best[bi[at]] = fi[at]
    P = (C[:, None, :] + (2 * _CORNERS[None] - 1) * H[:, None, None]).reshape(-1, 3)
    far = np.sqrt(pair_dist2(P, tri, np.arange(8 * B), np.repeat(best, 8)))
    U = np.minimum(np.minimum(Up, dmin + np.sqrt(3) * H), far.reshape(B, 8).max(axis=1))
    keep = lb <= U[bi] + tol
    return np.bincount(bi[keep], minlength=B), fi[keep], U, np.minimum.reduceat(lb, seg)


def _surface_samples(tri: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on every face, every face point lying within ``spacing`` of one of its own samples.

    Each face is split into ``m**2`` similar sub-triangles of longest edge at most
    ``1.5 spacing`` and sampled at their centroids (a centroid lies within 2/3 of the longest
    edge of every point of its triangle); most faces of a fine mesh get one sample.

    Returns:
        ``(points, face)``: (S, 3) samples and (S,) the index of the face each lies on.
    """
    edge = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    m = np.maximum(1, np.ceil(edge / (1.5 * spacing))).astype(int)
    pts, lab = [], []
    for k in np.unique(m):
        idx = np.flatnonzero(m == k)
        i, j = np.triu_indices(k)  # i <= j < k: (i, j - i) runs over i + j' <= k - 1
        u, v = [i + 1 / 3], [j - i + 1 / 3]  # centroids of the upward sub-triangles
        i2, j2 = np.triu_indices(k - 1)
        u, v = np.concatenate(u + [i2 + 2 / 3]) / k, np.concatenate(v + [j2 - i2 + 2 / 3]) / k
        t = tri[idx]
        P = t[:, None, 0] + u[:, None] * (t[:, None, 1] - t[:, None, 0])
        pts.append((P + v[:, None] * (t[:, None, 2] - t[:, None, 0])).reshape(-1, 3))
        lab.append(np.repeat(idx, len(u)))
    return np.concatenate(pts), np.concatenate(lab)


def build_distance_grid(
    V: np.ndarray,
    F: np.ndarray,
    pn: np.ndarray,
    band: float,
    cell: float,
    max_candidates: int = MAX_CANDIDATES,
    max_depth: int = MAX_DEPTH,
    stats: dict | None = None,
) -> dict[str, np.ndarray]:
    """Host-side acceleration index of a closed mesh: signed node distances, octrees of faces.

    The grid covers the bounding box plus ``band + 3 cell`` with cubic cells of edge ``cell``.
    Band cells (those with a face lower bound <= ``band``, found coarse to fine over blocks of
    2^L cells, each culling its parent's list) are octree roots; an *exact* leaf (face lower
    bound <= ``band``) listing more than ``max_candidates`` faces is split into 8, down to
    ``max_depth`` levels; a leaf with every lower bound > ``band`` is *coarse* (no list, the
    interpolant is used). Node values are exact (pseudo-normal sign) at the band cells' corners;
    elsewhere the distance is an upper bound within ``cell`` (to faces of nearby surface samples)
    and the sign is the one of its 6-connected component of other nodes, which no surface
    crosses (outside if it touches the grid's boundary, otherwise the winding number at one
    node).

    Args:
        V: (V, 3) vertices; F: (F, 3) outward faces; pn: (F, 7, 3) from ``pseudo_normals``.
        band: every point nearer than this to the surface is in an exact leaf.
        cell: the grid spacing.
        max_candidates: exact leaves listing more faces are split (down to ``max_depth``).
        max_depth: the deepest octree level below a cell.
        stats: if given, filled with timings (s) and counts of the build.

    Returns:
        A dict of numpy arrays: ``origin`` (3,), ``cell`` (), ``shape`` (3,) cells per axis,
        ``depth`` () the octree depth used, ``window`` () K, the longest list, ``values``
        (nx+1, ny+1, nz+1) signed node distances, ``slot`` (nx, ny, nz) int32 octree root of each
        band cell or -1, ``child`` (N,) int32 first of the 8 children of each node, -1 for an
        exact leaf, -2 for a coarse one, ``start`` (N + 1,) int32: node n lists
        ``candidates[start[n] : start[n + 1]]`` (sum of the list lengths + K,) int16 (int32
        from 2^15 faces).
    """
    from scipy import ndimage
    from scipy.spatial import cKDTree

    t0 = time.perf_counter()
    st = {} if stats is None else stats
    clock = [t0]

    def lap(name):
        now = time.perf_counter()
        st[name] = now - clock[0]
        clock[0] = now

    V, F = np.asarray(V, np.float64), np.asarray(F, np.int64)
    tri = V[F]
    nF = len(F)
    with jax.enable_x64(True):
        faces = face_table(np.concatenate([frame_table(tri), tri.min(1), tri.max(1)], axis=1))
    tol = 1e-9 * cell
    lo, hi = V.min(axis=0), V.max(axis=0)
    shape = np.ceil((hi - lo) / cell + 2 * (band / cell + 3)).astype(int)
    origin = (lo + hi) / 2 - shape * cell / 2
    levels = []
    # -- coarse to fine over blocks of 2^L cells: the band cells and their lists ----------------
    L = 0
    while np.prod(np.ceil(shape / 2**L)) > 64:
        L += 1
    idx = np.argwhere(np.ones(np.ceil(shape / 2**L).astype(int), bool))
    starts, counts = np.zeros(len(idx), np.int64), np.full(len(idx), nF)
    flat, Up = np.arange(nF), np.full(len(idx), np.inf)
    while True:
        size = cell * 2**L
        C, H = origin + (idx + 0.5) * size, np.full(len(idx), size / 2)
        levels.append((L, len(idx), int(counts.sum())))
        counts, flat, U, lbmin = _filter(C, H, Up, starts, counts, flat, faces, tri, tol)
        starts = np.cumsum(counts) - counts
        ok = lbmin <= band + tol
        idx, starts, counts, U, lbmin = idx[ok], starts[ok], counts[ok], U[ok], lbmin[ok]
        if L == 0:
            break
        L -= 1
        kid = (2 * idx[:, None, :] + _CORNERS[None].astype(int)).reshape(-1, 3)
        inside = np.all(kid * 2**L < shape, axis=1)
        idx = kid[inside]
        starts, counts = np.repeat(starts, 8)[inside], np.repeat(counts, 8)[inside]
        Up = np.repeat(U, 8)[inside]
    cells, n_cells = idx, len(idx)
    top_start, top_count, top_flat = starts, counts, flat
    lap("t_band")
    # -- octrees below the band cells: split heavy exact leaves ---------------------------------
    C, H = origin + (cells + 0.5) * cell, np.full(n_cells, cell / 2)
    # a leaf may be coarse only in a cell the surface does not cross (its corners, which the
    # interpolant reads, then have one sign; always so when band >= sqrt(3) cell)
    clear, root = lbmin > tol, np.arange(n_cells)
    child = [np.full(n_cells, -1, np.int64)]
    lists = [(starts, counts, flat)]
    depth, n_nodes = 0, n_cells
    while depth < max_depth:
        heavy = np.flatnonzero((child[-1] == -1) & (lists[-1][1] > max_candidates))
        if len(heavy) == 0:
            break
        depth += 1
        child[-1][heavy] = n_nodes + 8 * np.arange(len(heavy))
        n_nodes += 8 * len(heavy)
        H = np.repeat(H[heavy] / 2, 8)
        C = (C[heavy][:, None, :] + (2 * _CORNERS[None] - 1) * H.reshape(-1, 8, 1)).reshape(-1, 3)
        s0, c0, f0 = lists[-1]
        s8, c8 = np.repeat(s0[heavy], 8), np.repeat(c0[heavy], 8)
        root = np.repeat(root[heavy], 8)
        levels.append((-depth, len(C), int(c8.sum())))
        cnt, fl, U, lbmin = _filter(C, H, np.repeat(U[heavy], 8), s8, c8, f0, faces, tri, tol)
        coarse = (lbmin > band + tol) & clear[root]
        fl, cnt = fl[np.repeat(~coarse, cnt)], np.where(coarse, 0, cnt)
        child.append(np.where(coarse, -2, -1))
        lists.append((np.cumsum(cnt) - cnt, cnt, fl))
    lap("t_octree")
    # the levels back to back: exact leaves keep their lists, other nodes list nothing
    counts = [np.where(ch == -1, c0, 0) for ch, (_, c0, _) in zip(child, lists, strict=True)]
    pieces = [f0[_gather(s0, c)] for c, (s0, _, f0) in zip(counts, lists, strict=True)]
    child, count = np.concatenate(child), np.concatenate(counts)
    K = int(count.max())
    start = np.cumsum(count) - count
    start = np.append(start, count.sum())  # a sentinel: leaf n lists start[n] : start[n + 1]
    itype = np.int16 if nF < 2**15 else np.int32
    candidates = np.concatenate(pieces + [np.zeros(K, np.int64)]).astype(itype)
    slot = np.full(shape, -1, np.int32)
    slot[tuple(cells.T)] = np.arange(n_cells, dtype=np.int32)
    # -- node values: exact at the band cells' corners, over the list of the leaf holding the
    # corner (or, in a coarse leaf, the band cell's own list before splitting)
    node_cell = np.full(shape + 1, -1, np.int64)
    corner_of = np.zeros(shape + 1, np.int64)
    for o, bits in enumerate(_CORNERS.astype(int)):
        at = tuple((cells + bits).T)
        node_cell[at], corner_of[at] = np.arange(n_cells), o
    bn = np.flatnonzero(node_cell.reshape(-1) >= 0)
    top = node_cell.reshape(-1)[bn]
    leaf, octant = top.copy(), corner_of.reshape(-1)[bn]
    for _ in range(depth):
        leaf = np.where(child[leaf] >= 0, child[leaf] + octant, leaf)
    exact_leaf = child[leaf] == -1
    ls = np.where(exact_leaf, start[leaf], top_start[top])
    lc = np.where(exact_leaf, count[leaf], top_count[top])
    g, ex = _gather(ls, lc), np.repeat(exact_leaf, lc)
    fi = np.empty(len(g), np.int64)
    fi[ex], fi[~ex] = candidates[g[ex]], top_flat[g[~ex]]
    axes = [origin[i] + cell * np.arange(shape[i] + 1) for i in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    P = nodes[bn]
    pi = np.repeat(np.arange(len(bn)), lc)
    d2 = pair_dist2(P, tri, pi, fi.astype(np.int64))
    m = np.minimum.reduceat(d2, np.cumsum(lc) - lc)
    f = np.empty(len(bn), np.int64)
    at = np.flatnonzero(d2 == m[pi])
    f[pi[at]] = fi[at]
    cp, feat = closest_point_feature(P, tri[f, 0], tri[f, 1], tri[f, 2], xp=np)
    off = P - cp
    sign = np.where(np.sum(off * pn[f, feat], axis=1) < 0, -1.0, 1.0)
    values = np.empty(len(nodes))
    values[bn] = sign * np.linalg.norm(off, axis=1)
    lap("t_band_nodes")
    # -- the other nodes: upper bounds within ``cell`` (exact to the faces of the 8 surface
    # samples nearest to the node), signed per 6-connected component
    far = np.flatnonzero(node_cell.reshape(-1) < 0)
    pts, lab = _surface_samples(tri, cell)
    _, near = cKDTree(pts).query(nodes[far], k=8, workers=-1)
    d2 = pair_dist2(nodes[far], tri, np.repeat(np.arange(len(far)), 8), lab[near].reshape(-1))
    values[far] = np.sqrt(d2.reshape(-1, 8).min(axis=1))
    comp, n_comp = ndimage.label(node_cell < 0)
    outside = np.unique(
        np.concatenate([np.ravel(np.moveaxis(comp, a, 0)[[0, -1]]) for a in range(3)])
    )
    geom = tri_geom(*tri.transpose(1, 2, 0), xp=np)
    flat_comp = comp.reshape(-1)
    for c in range(1, n_comp + 1):
        if c not in outside:
            at = np.flatnonzero(flat_comp == c)
            if winding_number(nodes[at[0]], geom, xp=np) > 0.5:
                values[at] = -values[at]
    lap("t_far_nodes")
    exact_count = count[child == -1]
    st.update(
        levels=levels, n_cells=n_cells, n_nodes=len(child), depth=depth, window=K,
        n_pairs=sum(n for _, _, n in levels), n_listed=int(count.sum()),
        n_coarse_leaves=int(np.sum(child == -2)),
        count_pctl=np.percentile(exact_count, [50, 90, 99, 100]).tolist(),
    )  # fmt: skip
    return dict(
        origin=origin, cell=np.float64(cell), shape=shape, values=values.reshape(shape + 1),
        slot=slot, child=child.astype(np.int32), start=start.astype(np.int32),
        candidates=candidates, window=np.int64(K), depth=np.int64(depth),
    )  # fmt: skip


def cache_dir() -> Path | None:
    """Where built indexes are cached: ``$JAXGPIS_CACHE_DIR`` (``""``, ``0`` or ``off``: no
    cache), else ``$XDG_CACHE_HOME/jaxgpis`` or ``~/.cache/jaxgpis``; files under ``mesh_grid/``."""
    env = os.environ.get("JAXGPIS_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "none") else Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "jaxgpis"


def _source_digest() -> bytes:
    """The build's source code (this module and the triangle kernels): a changed algorithm
    never reads an old cached index."""
    from jaxgpis.shapes import triangles

    h = hashlib.sha256()
    for mod in (__file__, triangles.__file__):
        h.update(Path(mod).read_bytes())
    return h.digest()


def index_key(V: np.ndarray, F: np.ndarray, **settings: Any) -> str:
    """The cache key of an index: sha256 of the vertices, faces, settings, layout version and
    the build's source code."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(V, np.float64).tobytes())
    h.update(np.ascontiguousarray(F, np.int64).tobytes())
    h.update(repr((GRID_VERSION, sorted(settings.items()))).encode())
    h.update(_source_digest())
    return h.hexdigest()


_ARRAYS = ("origin", "cell", "shape", "values", "slot", "child", "start", "candidates",
           "window", "depth")  # fmt: skip


def _valid(g: dict[str, np.ndarray], n_faces: int) -> bool:
    """Structural checks of a loaded index (a damaged file is rebuilt, never trusted)."""
    try:
        shape = g["shape"]
        n, K = len(g["child"]), int(g["window"])
        ok = shape.shape == (3,) and g["values"].shape == tuple(shape + 1)
        ok &= (
            g["slot"].shape == tuple(shape)
            and g["start"].shape == (n + 1,)
            and g["origin"].shape == (3,)
            and bool(np.all(np.diff(g["start"]) >= 0))
        )
        ok &= g["candidates"].ndim == 1 and K >= 1 and int(g["depth"]) >= 0
        ok &= bool(np.all(np.isfinite(g["values"]))) and float(g["cell"]) > 0
        top = int(g["child"].max(initial=-1))
        ok &= int(g["slot"].max(initial=-1)) < n and (top < 0 or top + 8 <= n)
        ok &= int(g["child"].min(initial=-1)) >= -2
        ok &= int(g["start"].max(initial=0)) + K <= len(g["candidates"])
        ok &= (
            int(g["candidates"].max(initial=0)) < n_faces
            and int(g["candidates"].min(initial=0)) >= 0
        )
        return bool(ok)
    except (KeyError, ValueError, TypeError, AttributeError):
        return False


def _load(path: Path, key: str, n_faces: int) -> tuple[dict, dict] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            g = {k: np.asarray(z[k]) for k in _ARRAYS}
            stats = json.loads(str(z["stats"]))
    except Exception:  # a damaged file raises anything (zipfile, numpy, json): rebuild it
        return None
    return (g, stats) if _valid(g, n_faces) else None


def _save(path: Path, key: str, g: dict, stats: dict) -> bool:
    """Written atomically (:func:`jaxgpis.io.atomic_write`: a temporary file beside it,
    fsync'd, then renamed); False when the folder is not writable (the cache is optional)."""

    def write(tmp: Path) -> None:  # tmp keeps the .npz suffix, so np.savez adds none
        arrays = {k: g[k] for k in _ARRAYS}
        np.savez(tmp, key=np.array(key), stats=np.array(json.dumps(stats)), **arrays)

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, write)
    except OSError:
        return False
    return True


def build_index(
    V: np.ndarray,
    F: np.ndarray,
    band: float,
    cell: float,
    max_candidates: int = MAX_CANDIDATES,
    max_depth: int = MAX_DEPTH,
    cache: bool = True,
) -> dict[str, Any]:
    """``build_distance_grid`` plus the face data a query reads (``tri``, ``pn``) and the build's
    ``stats``, every array read-only; read from / written to the disk cache (``cache_dir``).

    ``stats["cache"]`` says what happened: ``"hit"`` (loaded, ``stats["t_load"]`` seconds),
    ``"miss"`` (built and written), ``"off"`` (no cache) or ``"unwritable"``.
    """
    t0 = time.perf_counter()
    V, F = np.asarray(V, np.float64), np.asarray(F, np.int64)
    pn = pseudo_normals(V, F)
    settings = dict(band=float(band), cell=float(cell), max_candidates=int(max_candidates),
                    max_depth=int(max_depth))  # fmt: skip
    folder = cache_dir() if cache else None
    key = index_key(V, F, **settings) if folder is not None else ""
    path = folder / "mesh_grid" / f"{key}.npz" if folder is not None else None
    got = _load(path, key, len(F)) if path is not None and path.is_file() else None
    if got is not None:
        grid, stats = got
        stats.update(cache="hit", t_load=time.perf_counter() - t0)
    else:
        stats = {}
        grid = build_distance_grid(V, F, pn, band, cell, max_candidates, max_depth, stats=stats)
        stats["t_total"] = time.perf_counter() - t0
        if path is None:
            stats["cache"] = "off"
        else:
            stats["cache"] = "miss" if _save(path, key, grid, stats) else "unwritable"
    grid.update(frame=frame_table(V[F]), tri=V[F], pn=pn)
    out: dict[str, Any] = {k: _frozen(v) for k, v in grid.items()}
    out["stats"] = stats
    return out


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a


GRID_TABLES = ("values", "slot", "child", "start", "candidates", "frame", "tri", "pn")
"""The arrays of a built index that a query reads (the ``Mesh``'s pytree leaves)."""


def grid_sdf(q: jax.Array, T: dict[str, jax.Array], meta: dict[str, Any], size: float):
    """The SDF of a built index at one body-frame point ``q`` (3,) -> () (jit/vmap/grad-able).

    Args:
        q: the point, float32 or float64 (the tables are read in its dtype).
        T: the tables ``GRID_TABLES`` (arrays or tracers; ``frame`` (F, 18) from
            ``frame_table``, ``tri`` (F, 3, 3), ``pn`` (F, 7, 3)).
        meta: the static numbers of the build: ``origin``, ``cell``, ``shape``, ``depth``,
            ``window``.
        size: the mesh's characteristic size (where the gradient switches to the face normal).

    Returns:
        In a band cell the exact distance over the window of ``meta["window"]`` candidates
        from the leaf's list (a fixed width: the same work for every point of a ``vmap``; a
        loop over the leaf's own list measured no faster for single points), signed by the pseudo
        normal of the closest feature, with the gradient written out (the unit vector from the
        closest point; the face normal within ``100 eps size`` of the surface); elsewhere the
        trilinear interpolant of the node values plus the distance to the grid box.
    """
    dt = q.dtype
    shape = np.asarray(meta["shape"])
    cell, depth, K = float(meta["cell"]), int(meta["depth"]), int(meta["window"])
    origin = jnp.asarray(meta["origin"], dt)
    qc = jnp.clip(q, origin, origin + jnp.asarray(shape * cell, dt))
    u = (qc - origin) / cell
    i = jnp.clip(jnp.floor(jax.lax.stop_gradient(u)).astype(jnp.int32), 0, shape - 1)
    t = u - i
    c = jax.lax.dynamic_slice(T["values"], (i[0], i[1], i[2]), (2, 2, 2)).astype(dt)
    c = c[0] * (1 - t[0]) + c[1] * t[0]
    c = c[0] * (1 - t[1]) + c[1] * t[1]
    coarse = c[0] * (1 - t[2]) + c[1] * t[2] + safe_norm(q - qc)
    slot = T["slot"][i[0], i[1], i[2]]
    # the octree leaf holding q: one child per level, picked by the bits of q's offset in the cell
    node, ts = jnp.maximum(slot, 0), jax.lax.stop_gradient(t)
    weight = jnp.array([1, 2, 4], jnp.int32)
    for level in range(depth):
        n = 2 ** (level + 1)
        bits = jnp.clip(jnp.floor(ts * n).astype(jnp.int32), 0, n - 1) % 2
        child = T["child"][node]
        node = jnp.where(child >= 0, child + jnp.sum(bits * weight), node)
    in_band = (slot >= 0) & (T["child"][node] == -1) & jnp.all(q == qc)
    # exact refinement over the leaf's candidates (value and gradient written out)
    q0 = jax.lax.stop_gradient(q)
    cand = jax.lax.dynamic_slice(T["candidates"], (T["start"][node],), (K,)).astype(jnp.int32)
    j = cand[jnp.argmin(frame_dist2(q0, T["frame"][cand].astype(dt).T))]
    A = T["tri"][j].astype(dt)
    cp, feat = closest_point_feature(q0, A[0], A[1], A[2])
    pn = T["pn"][j].astype(dt)
    away = q0 - cp
    dist = safe_norm(away)
    sign = jnp.where(jnp.sum(away * pn[feat]) < 0, -1, 1).astype(dt)
    near = dist <= 100 * jnp.finfo(dt).eps * size
    grad = jnp.where(near, pn[0], sign * away / jnp.where(near, 1, dist))
    lin = jnp.sum(jax.lax.stop_gradient(grad) * q)
    fine = jax.lax.stop_gradient(sign * dist - lin) + lin
    return jnp.where(in_band, fine, coarse)
