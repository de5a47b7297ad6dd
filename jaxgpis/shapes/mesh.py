"""Closed triangle meshes as exact SDFs: trimesh loading, point-triangle distance, winding number.

``Mesh`` takes vertices and faces (or a file or ``trimesh.Trimesh``), checks that the surface is
closed and consistently oriented, and evaluates the exact distance to the nearest triangle with
the sign from the generalised winding number. trimesh is needed only for files and conversions
(the ``[mesh]`` extra).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxgpis.numerics import float_dtype, safe_norm, safe_sqrt
from jaxgpis.shapes.base import Shape, check_positive, frozen_array, nan_at_nan

__all__ = [
    "EXACT_MAX_FACES",
    "Mesh",
    "build_distance_grid",
    "VOLUME_RTOL",
    "closest_point_feature",
    "pseudo_normals",
    "repair_mesh",
    "signed_volume",
]

EXACT_MAX_FACES = 2048
"""Meshes with at most this many faces take the exact path by default (``Mesh(exact=None)``)."""


def _import_trimesh():
    try:
        import trimesh
    except ImportError as err:  # pragma: no cover - trimesh is in the [mesh] extra
        raise ImportError("Mesh files need trimesh: pip install 'jaxgpis[mesh]'") from err
    return trimesh


def _dot(u: jax.Array, v: jax.Array) -> jax.Array:
    """Row-wise dot product of component-major (3, F) arrays -> (F,)."""
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _cross(u, v, xp=jnp):
    """Cross product of component-major (3, ...) arrays."""
    return xp.stack(
        [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]
    )


def _tri_geom(a, b, c, xp=jnp) -> dict:
    """The per-triangle constants of ``_tri_dist2`` from component-major corners (3, F)."""
    ba, cb, ac = b - a, c - b, a - c
    nor = _cross(ba, ac, xp)
    return dict(
        a=a, b=b, c=c, ba=ba, cb=cb, ac=ac, nor=nor,
        cba=_cross(ba, nor, xp), ccb=_cross(cb, nor, xp), cac=_cross(ac, nor, xp),
        iba=1 / _dot(ba, ba), icb=1 / _dot(cb, cb), iac=1 / _dot(ac, ac), inor=1 / _dot(nor, nor),
    )  # fmt: skip


def _tri_dist2(p: jax.Array, g: dict[str, jax.Array], xp=jnp) -> jax.Array:
    """Squared exact distances (F,) from a point (3,) to each triangle (after I. Quilez).

    The triangle data in ``g`` is component-major, (3, F), so that every operation runs on
    contiguous (F,) vectors (about 20x faster on XLA:CPU than (F, 3) with reductions over 3).
    ``p`` may also be (3, F), one point per triangle; ``xp`` is ``jax.numpy`` or ``numpy``.
    """
    p = p[:, None] if p.ndim == 1 else p
    pa, pb, pc = p - g["a"], p - g["b"], p - g["c"]
    inside = xp.sign(_dot(g["cba"], pa)) + xp.sign(_dot(g["ccb"], pb))
    inside = inside + xp.sign(_dot(g["cac"], pc))

    def seg(e, pe, inv):
        v = e * xp.clip(_dot(e, pe) * inv, 0, 1) - pe
        return _dot(v, v)

    edge = xp.minimum(
        xp.minimum(seg(g["ba"], pa, g["iba"]), seg(g["cb"], pb, g["icb"])),
        seg(g["ac"], pc, g["iac"]),
    )
    plane = _dot(g["nor"], pa) ** 2 * g["inor"]
    return xp.where(inside < 2, edge, plane)


def closest_point_feature(p, a, b, c, xp=jnp):
    """Closest point on triangles (a, b, c) to p and the feature it lies on (Ericson, 5.1.5).

    Args:
        p, a, b, c: (..., 3) points and triangle corners (broadcast together).
        xp: ``jax.numpy`` or ``numpy``.

    Returns:
        ``(closest, feature)``: (..., 3) closest points and (...,) feature codes, 0 the face's
        interior, 1/2/3 the edges ab/bc/ca, 4/5/6 the vertices a/b/c (the index into the pseudo
        normals of ``pseudo_normals``).
    """

    def dot(u, v):
        return xp.sum(u * v, axis=-1)

    def ratio(num, den):
        return num / xp.where(den == 0, 1, den)

    ab, ac = b - a, c - a
    d1, d2 = dot(ab, p - a), dot(ac, p - a)
    d3, d4 = dot(ab, p - b), dot(ac, p - b)
    d5, d6 = dot(ab, p - c), dot(ac, p - c)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    den = va + vb + vc
    v, w, feat = ratio(vb, den), ratio(vc, den), xp.zeros(d1.shape, np.int32)
    zero, one = xp.zeros_like(d1), xp.ones_like(d1)
    t_bc = ratio(d4 - d3, (d4 - d3) + (d5 - d6))
    t_ac, t_ab = ratio(d2, d2 - d6), ratio(d1, d1 - d3)
    regions = [  # lowest priority first; Ericson tests them in the reverse order
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), 1 - t_bc, t_bc, 2),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), zero, t_ac, 3),
        ((d6 >= 0) & (d5 <= d6), zero, one, 6),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), t_ab, zero, 1),
        ((d3 >= 0) & (d4 <= d3), one, zero, 5),
        ((d1 <= 0) & (d2 <= 0), zero, zero, 4),
    ]
    for cond, rv, rw, code in regions:
        v, w, feat = xp.where(cond, rv, v), xp.where(cond, rw, w), xp.where(cond, code, feat)
    return a + v[..., None] * ab + w[..., None] * ac, feat


def pseudo_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Angle-weighted pseudo normals (Baerentzen & Aanaes 2005) of every face's 7 features.

    The sign of ``(p - closest) . n`` with ``n`` the pseudo normal of the feature holding the
    closest point is the sign of the SDF at ``p`` (exact for closed, outward-oriented meshes).

    Args:
        V: (V, 3) vertices.
        F: (F, 3) outward (counter-clockwise) faces of a closed mesh.

    Returns:
        (F, 7, 3) normals of the face, its edges ab, bc, ca and its vertices a, b, c (unit face
        normals; edge and vertex normals unnormalised).
    """
    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    vn = np.zeros_like(V)
    for k in range(3):
        u, w = tri[:, (k + 1) % 3] - tri[:, k], tri[:, (k + 2) % 3] - tri[:, k]
        cos = np.sum(u * w, 1) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1))
        np.add.at(vn, F[:, k], np.arccos(np.clip(cos, -1, 1))[:, None] * n)
    i, j = F.reshape(-1), np.roll(F, -1, axis=1).reshape(-1)  # edge 3 f + k runs F[f,k]->F[f,k+1]
    order = np.argsort(np.minimum(i, j) * len(V) + np.maximum(i, j), kind="stable")
    twin = np.empty_like(order)
    twin[order[0::2]], twin[order[1::2]] = order[1::2], order[0::2]
    en = (n.repeat(3, axis=0) + n[twin // 3]).reshape(-1, 3, 3)
    return np.concatenate([n[:, None], en, vn[F]], axis=1)


def _closest_offset(p: jax.Array, g: dict[str, jax.Array]) -> jax.Array:
    """Vector (3,) from p (3,) to the closest point of the one triangle in ``g`` ((3, 1) arrays)."""
    p = p[:, None]
    pa, pb, pc = p - g["a"], p - g["b"], p - g["c"]
    inside = jnp.sign(_dot(g["cba"], pa)) + jnp.sign(_dot(g["ccb"], pb))
    inside = inside + jnp.sign(_dot(g["cac"], pc))

    def seg(e, pe, inv):
        return e * jnp.clip(_dot(e, pe) * inv, 0, 1) - pe

    va, vb, vc = seg(g["ba"], pa, g["iba"]), seg(g["cb"], pb, g["icb"]), seg(g["ac"], pc, g["iac"])
    da, db, dc = _dot(va, va), _dot(vb, vb), _dot(vc, vc)
    edge = jnp.where((da <= db) & (da <= dc), va, jnp.where(db <= dc, vb, vc))
    plane = -(_dot(g["nor"], pa) * g["inor"]) * g["nor"]
    return jnp.where(inside < 2, edge, plane)[:, 0]


def _winding_number(p: jax.Array, g: dict[str, jax.Array], xp=jnp) -> jax.Array:
    """Generalised winding number at p (3,): solid angles (Van Oosterom-Strackee) over 4 pi."""
    p = p[:, None]
    A, B, C = g["a"] - p, g["b"] - p, g["c"] - p
    la, lb, lc = (xp.sqrt(_dot(v, v)) for v in (A, B, C))
    den = la * lb * lc + _dot(A, B) * lc + _dot(A, C) * lb + _dot(B, C) * la
    return xp.sum(xp.arctan2(_dot(A, _cross(B, C, xp)), den)) / (2 * np.pi)


@jax.jit
def _pair_kernel(P: jax.Array, tri: jax.Array, pi: jax.Array, fi: jax.Array) -> jax.Array:
    return _tri_dist2(P[pi].T, _tri_geom(*tri[fi].transpose(1, 2, 0)))


def _pair_dist2(
    P: np.ndarray, tri: np.ndarray, pi: np.ndarray, fi: np.ndarray, chunk: int = 1 << 18
) -> np.ndarray:
    """Squared distances (M,) from points ``P[pi]`` to triangles ``tri[fi]`` (float64, host).

    Runs a jitted kernel in float64 on padded chunks (one compiled size per array shape).
    """
    out = np.empty(len(pi))
    with jax.enable_x64(True):
        Pj, Tj = jnp.asarray(P, jnp.float64), jnp.asarray(tri, jnp.float64)
        for s in range(0, len(pi), chunk):
            n = min(chunk, len(pi) - s)
            ii = np.zeros((2, chunk), np.int64)
            ii[0, :n], ii[1, :n] = pi[s : s + n], fi[s : s + n]
            out[s : s + n] = np.asarray(_pair_kernel(Pj, Tj, ii[0], ii[1]))[:n]
    return out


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


def _nearest_upper(tree, lab, tri, P: np.ndarray, k: int = 8) -> np.ndarray:
    """Upper bounds (M,) on the distance from P (M, 3): exact to the faces of k nearest samples."""
    _, s = tree.query(P, k=k, workers=-1)
    pi = np.repeat(np.arange(len(P)), k)
    return np.sqrt(_pair_dist2(P, tri, pi, lab[s].reshape(-1)).reshape(-1, k).min(axis=1))


def build_distance_grid(
    V: np.ndarray, F: np.ndarray, pn: np.ndarray, band: float, cell: float
) -> dict[str, np.ndarray]:
    """Host-side acceleration grid of a closed mesh: signed node distances and candidate faces.

    The grid covers the bounding box plus ``band + 3 cell`` with cubic cells of edge ``cell``.
    Every cell with a corner nearer than ``band + (sqrt 3 / 2 + 1) cell`` to the surface (the
    *band* cells: they contain every point nearer than ``band``) lists every face that can hold
    the closest point of some point in the cell: the faces within ``d(centre) + 2 r`` of its
    centre, ``r = sqrt(3) cell / 2`` (a face farther away is more than ``d(centre) + r >= d(p)``
    from every point p of the cell). The lists are padded to the longest (K) by repeating their
    first face. Node values are exact (pseudo-normal sign) at band-cell corners; elsewhere the
    distance is an upper bound within ``cell`` (to faces of nearby surface samples) and the
    sign is the one of its 6-connected component of non-band nodes, which no surface crosses
    (outside if it touches the grid's boundary, otherwise the winding number at one node).

    Args:
        V: (V, 3) vertices; F: (F, 3) outward faces; pn: (F, 7, 3) from ``pseudo_normals``.
        band: the distance within which points are refined exactly (length units of V).
        cell: the grid spacing.

    Returns:
        A dict of numpy arrays: ``origin`` (3,), ``cell`` (), ``shape`` (3,) cells per axis,
        ``values`` (nx+1, ny+1, nz+1) signed node distances, ``slot`` (nx, ny, nz) int32 row of
        each cell in ``candidates`` or -1, ``candidates`` (B, K) int32 face indices.
    """
    from scipy import ndimage
    from scipy.spatial import cKDTree

    tri = V[F]
    r, spacing = np.sqrt(3) * cell / 2, cell
    lo, hi = V.min(axis=0), V.max(axis=0)
    shape = np.ceil((hi - lo) / cell + 2 * (band / cell + 3)).astype(int)
    origin = (lo + hi) / 2 - shape * cell / 2
    pts, lab = _surface_samples(tri, spacing)
    tree = cKDTree(pts)
    axes = [origin[i] + cell * np.arange(shape[i] + 1) for i in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    est = _nearest_upper(tree, lab, tri, nodes).reshape(shape + 1)
    corner = [(i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    nx, ny, nz = shape
    cmin = np.min([est[i : i + nx, j : j + ny, k : k + nz] for i, j, k in corner], axis=0)
    cells = np.argwhere(cmin <= band + r + spacing)
    centres = origin + (cells + 0.5) * cell
    radius = _nearest_upper(tree, lab, tri, centres) + 2 * r + spacing
    lists, count = [], np.zeros(len(cells), int)
    step = 2048
    for s in range(0, len(cells), step):
        hits = tree.query_ball_point(centres[s : s + step], radius[s : s + step], workers=-1)
        row = np.repeat(np.arange(len(hits)), [len(h) for h in hits])
        key = np.unique(row * len(F) + lab[np.concatenate(hits).astype(int)])
        row, face = key // len(F), key % len(F)
        d = np.sqrt(_pair_dist2(centres, tri, s + row, face))
        dmin = np.full(len(hits), np.inf)
        np.minimum.at(dmin, row, d)
        keep = d <= dmin[row] + 2 * r * (1 + 1e-9) + 1e-12 * cell
        row, face, d = row[keep], face[keep], d[keep]
        order = np.lexsort((d, row))
        lists.append((s + row[order], face[order]))
        count[s : s + step] = np.bincount(row, minlength=len(hits))
    K = int(count.max())
    row = np.concatenate([r_ for r_, _ in lists])
    face = np.concatenate([f for _, f in lists])
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    cand = np.repeat(face[start][:, None], K, axis=1).astype(
        np.int16 if len(F) < 2**15 else np.int32
    )
    cand[row, np.arange(len(row)) - start[row]] = face
    slot = np.full(shape, -1, np.int32)
    slot[tuple(cells.T)] = np.arange(len(cells), dtype=np.int32)
    # exact signed values at the band cells' corners, from their cells' candidates
    node_slot = np.full(shape + 1, -1, np.int64)
    for i, j, k in corner:
        node_slot[tuple((cells + (i, j, k)).T)] = np.arange(len(cells))
    bn = np.flatnonzero(node_slot.reshape(-1) >= 0)
    P = nodes[bn]
    fc = cand[node_slot.reshape(-1)[bn]]
    d2 = _pair_dist2(P, tri, np.repeat(np.arange(len(bn)), K), fc.reshape(-1)).reshape(-1, K)
    f = fc[np.arange(len(bn)), np.argmin(d2, axis=1)]
    cp, feat = closest_point_feature(P, tri[f, 0], tri[f, 1], tri[f, 2], xp=np)
    off = P - cp
    sign = np.where(np.sum(off * pn[f, feat], axis=1) < 0, -1.0, 1.0)
    values = est.copy().reshape(-1)
    values[bn] = sign * np.linalg.norm(off, axis=1)
    # signs of the other nodes, one per connected component
    comp, n_comp = ndimage.label((node_slot < 0).reshape(shape + 1))
    outside = np.unique(
        np.concatenate([np.ravel(np.moveaxis(comp, a, 0)[[0, -1]]) for a in range(3)])
    )
    geom = _tri_geom(*tri.transpose(1, 2, 0), xp=np)
    flat = comp.reshape(-1)
    for c in range(1, n_comp + 1):
        if c not in outside:
            at = np.flatnonzero(flat == c)
            if _winding_number(nodes[at[0]], geom, xp=np) > 0.5:
                values[at] = -values[at]
    return dict(
        origin=origin, cell=np.float64(cell), shape=shape, values=values.reshape(shape + 1),
        slot=slot, candidates=cand,
    )  # fmt: skip


@dataclasses.dataclass(frozen=True, eq=False, repr=False)
class Mesh(Shape):
    """A closed (watertight, consistently oriented) triangle mesh.

    Faces are re-oriented outwards on construction if the mesh has negative volume. Two
    evaluation paths give the same values near the surface:

    * exact (``exact=True``; the default for meshes of at most ``EXACT_MAX_FACES`` faces): the
      distance to the nearest of all F triangles (O(F) per query) with the sign from the
      generalised winding number. ``sdf_exact`` / ``sdf_exact_batch`` always take this path.
    * grid (``exact=False``; the default for larger meshes): ``build_distance_grid`` runs once at
      construction. A query in a *band* cell (every point within ``band`` of the surface lies in
      one) takes the exact distance over the cell's K candidate faces, which provably include
      the nearest one, with the sign from the angle-weighted pseudo normal of the closest
      feature: exact to rounding, like the exact path. Elsewhere in the grid it is the trilinear
      interpolant of the node distances (within about ``cell`` of the true distance, right sign);
      outside the grid ``|x - clamp(x)| + sdf(clamp(x))``, clamping to the grid box: continuous,
      and an upper bound on the distance within about ``cell``. At the band's outer edge (a
      distance of at least ``band``) the value jumps by at most that interpolation error.

    The gradient is the unit vector from the closest surface point (the outward normal of the
    distance field); within ``100 eps * size`` of the surface, where that direction is
    ill-conditioned, it is the nearest face's normal. Off the band (grid path) it is the
    gradient of the interpolant.

    Attributes:
        vertices: (V, 3) float64 body-frame vertices.
        faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
        exact: the evaluation path (None: exact iff F <= ``EXACT_MAX_FACES``); becomes a bool.
        band: distance from the surface within which the grid path is exact (default 0.02).
        cell: the grid spacing (default ``band / 2``, at least the longest extent / 160).
    """

    vertices: ArrayLike
    faces: ArrayLike
    exact: bool | None = dataclasses.field(default=None, kw_only=True)
    band: float = dataclasses.field(default=0.02, kw_only=True)
    cell: float | None = dataclasses.field(default=None, kw_only=True)

    def _validate(self) -> None:
        if "_geom" in self.__dict__:  # a copy made by ``posed``: the geometry is already built
            return
        V = np.asarray(self.vertices, dtype=np.float64)
        if V.ndim != 2 or V.shape[1] != 3 or len(V) < 4:
            raise ValueError(f"vertices must have shape (V >= 4, 3), got {V.shape}")
        if not np.all(np.isfinite(V)):
            raise ValueError("vertices must be finite")
        F = np.asarray(self.faces)
        if F.ndim != 2 or F.shape[1] != 3 or len(F) < 4:
            raise ValueError(f"faces must have shape (F >= 4, 3), got {F.shape}")
        if not np.issubdtype(F.dtype, np.integer):
            if not np.issubdtype(F.dtype, np.floating) or np.any(F != np.round(F)):
                raise ValueError(f"faces must hold integer vertex indices, got dtype {F.dtype}")
        F = F.astype(np.int64)
        if F.min() < 0 or F.max() >= len(V):
            raise ValueError(f"face indices must lie in [0, {len(V)}), got [{F.min()}, {F.max()}]")
        tri = V[F]
        area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        scale = float(np.ptp(V, axis=0).max())
        if np.any(area2 <= 1e-14 * scale**2):
            raise ValueError(f"mesh has {int(np.sum(area2 <= 1e-14 * scale**2))} degenerate faces")
        _check_closed(F, len(V))
        _check_volume(tri, scale)
        if np.sum(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))) < 0:
            F = F[:, ::-1].copy()  # inward-facing: flip to outward
            tri = V[F]
        object.__setattr__(self, "vertices", frozen_array(V))
        object.__setattr__(self, "faces", frozen_array(F))
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        ba, cb, ac = b - a, c - b, a - c
        nor = np.cross(ba, ac)
        geom = dict(
            a=a, b=b, c=c, ba=ba, cb=cb, ac=ac, nor=nor,
            cba=np.cross(ba, nor), ccb=np.cross(cb, nor), cac=np.cross(ac, nor),
            iba=1 / np.sum(ba * ba, 1), icb=1 / np.sum(cb * cb, 1), iac=1 / np.sum(ac * ac, 1),
            inor=1 / np.sum(nor * nor, 1),
            unit=-nor / np.linalg.norm(nor, axis=1, keepdims=True),
        )  # fmt: skip
        # component-major (3, F) copies for the jnp kernels
        geom = {k: np.ascontiguousarray(v.T) if v.ndim == 2 else v for k, v in geom.items()}
        object.__setattr__(self, "_geom", {k: frozen_array(v) for k, v in geom.items()})
        object.__setattr__(self, "_area", frozen_array(0.5 * area2))
        exact = len(F) <= EXACT_MAX_FACES if self.exact is None else bool(self.exact)
        object.__setattr__(self, "exact", exact)
        band = float(check_positive(self.band, "band"))
        extent = float(np.ptp(V, axis=0).max())
        cell = max(band / 2, extent / 160) if self.cell is None else self.cell
        object.__setattr__(self, "band", band)
        object.__setattr__(self, "cell", float(check_positive(cell, "cell")))
        if not exact:
            pn = pseudo_normals(V, F)
            grid = build_distance_grid(V, F, pn, band, self.cell)
            grid.update(tri=tri, pn=pn)
            object.__setattr__(self, "_grid", {k: frozen_array(v) for k, v in grid.items()})

    def posed(self, **pose: Any) -> Mesh:
        """This mesh at another pose (``position``, ``rotation``), sharing its built geometry.

        Unlike ``dataclasses.replace`` it does not rebuild the acceleration grid.
        """
        if set(pose) - {"position", "rotation"}:
            raise TypeError(f"posed takes position and rotation, got {sorted(pose)}")
        new = copy.copy(self)  # through __getstate__: without the compiled functions
        object.__setattr__(new, "position", pose.get("position", (0.0, 0.0, 0.0)))
        object.__setattr__(new, "rotation", pose.get("rotation"))
        new.__post_init__()
        return new

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        return {k: v for k, v in state.items() if k not in ("_exact_jit", "_exact_batch_fn")}

    def __repr__(self) -> str:
        return (
            f"Mesh(n_vertices={len(self.vertices)}, n_faces={len(self.faces)}, exact={self.exact}, "
            f"position={self.position.tolist()}, rotation={self.rotation.tolist()})"
        )

    def _g(self, dt) -> dict[str, jax.Array]:
        return {k: jnp.asarray(v, dt) for k, v in self._geom.items()}

    @property
    def n_candidates(self) -> int:
        """K, the candidate faces per band cell (grid path), or F (exact path)."""
        return len(self.faces) if self.exact else self._grid["candidates"].shape[1]

    @property
    def grid_box(self) -> np.ndarray | None:
        """The body-frame box (2, 3) the grid covers (bounds + ``band + 3 cell``), or None."""
        if self.exact:
            return None
        lo = self._grid["origin"]
        return np.stack([lo, lo + self._grid["shape"] * self._grid["cell"]])

    def _sdf_local(self, q):
        return self._exact_local(q) if self.exact else self._grid_local(q)

    def _exact_local(self, q):
        dt = q.dtype
        g = self._g(dt)
        q0 = jax.lax.stop_gradient(q)
        d2 = _tri_dist2(q0, g)
        j = jnp.argmin(d2)
        dist = safe_sqrt(d2[j])
        sign = jnp.where(_winding_number(q0, g) > 0.5, -1, 1).astype(dt)
        # gradient, written out (autodiff through the O(F) kernel compiles slowly): the unit
        # vector from the closest point, or the nearest face's normal on the surface itself
        away = -_closest_offset(q0, {k: v[..., j, None] for k, v in g.items()})
        near = dist <= 100 * jnp.finfo(dt).eps * self.characteristic_size
        grad = jnp.where(near, g["unit"][:, j], sign * away / jnp.where(near, 1, safe_norm(away)))
        lin = jnp.dot(jax.lax.stop_gradient(grad), q)
        return jax.lax.stop_gradient(sign * dist - lin) + lin

    def _grid_local(self, q):
        dt, G = q.dtype, self._grid
        shape = G["shape"]
        origin, cell = jnp.asarray(G["origin"], dt), float(G["cell"])
        qc = jnp.clip(q, origin, origin + jnp.asarray(shape * cell, dt))
        u = (qc - origin) / cell
        i = jnp.clip(jnp.floor(jax.lax.stop_gradient(u)).astype(jnp.int32), 0, shape - 1)
        t = u - i
        vals = jnp.asarray(G["values"], dt)
        c = jax.lax.dynamic_slice(vals, (i[0], i[1], i[2]), (2, 2, 2))
        c = c[0] * (1 - t[0]) + c[1] * t[0]
        c = c[0] * (1 - t[1]) + c[1] * t[1]
        coarse = c[0] * (1 - t[2]) + c[1] * t[2] + safe_norm(q - qc)
        slot = jnp.asarray(G["slot"])[i[0], i[1], i[2]]
        in_band = (slot >= 0) & jnp.all(q == qc)
        # exact refinement over the cell's candidates (value and gradient written out)
        q0 = jax.lax.stop_gradient(q)
        cand = jnp.asarray(G["candidates"])[jnp.maximum(slot, 0)].astype(jnp.int32)
        tri = jnp.asarray(G["tri"], dt)[cand].transpose(1, 2, 0)  # (corner, xyz, K)
        j = cand[jnp.argmin(_tri_dist2(q0, _tri_geom(*tri)))]
        T = jnp.asarray(G["tri"], dt)[j]
        cp, feat = closest_point_feature(q0, T[0], T[1], T[2])
        pn = jnp.asarray(G["pn"], dt)[j]
        away = q0 - cp
        dist = safe_norm(away)
        sign = jnp.where(jnp.dot(away, pn[feat]) < 0, -1, 1).astype(dt)
        near = dist <= 100 * jnp.finfo(dt).eps * self.characteristic_size
        grad = jnp.where(near, pn[0], sign * away / jnp.where(near, 1, dist))
        lin = jnp.dot(jax.lax.stop_gradient(grad), q)
        fine = jax.lax.stop_gradient(sign * dist - lin) + lin
        return jnp.where(in_band, fine, coarse)

    def sdf_exact(self, x: ArrayLike) -> jax.Array:
        """The exact (brute-force, O(F)) signed distance at one world point (3,) -> ()."""
        x = jnp.asarray(x)
        if x.shape != (3,):
            raise ValueError(f"expected one point of shape (3,), got {x.shape}")
        return self._exact_jit(x)

    def sdf_exact_batch(self, X: ArrayLike) -> jax.Array:
        """The exact (brute-force) signed distances (N,) at world points (N, 3)."""
        X = jnp.asarray(X)
        if X.ndim != 2 or X.shape[1] != 3:
            raise ValueError(f"expected points of shape (N, 3), got {X.shape}")
        return self._exact_batch_fn(X)

    def _exact_world(self, x: jax.Array) -> jax.Array:
        x = x.astype(float_dtype(x))
        return nan_at_nan(x, self._exact_local(self.to_body(x)).astype(x.dtype))

    @functools.cached_property
    def _exact_jit(self):
        return jax.jit(self._exact_world)

    @functools.cached_property
    def _exact_batch_fn(self):
        return self._chunked(self._exact_world, len(self.faces))

    @staticmethod
    def _chunked(fn, width: int):
        run = jax.jit(lambda X, bs: jax.lax.map(fn, X, batch_size=bs), static_argnums=1)
        # a power of two bounding the (chunk, 3, width) temporaries: it divides the padded sizes
        per_chunk = 1 << max(0, (2**16 // width).bit_length() - 1)
        return lambda X: run(X, max(1, min(X.shape[0], per_chunk)))

    @functools.cached_property
    def _sdf_batch_fn(self):
        return self._chunked(self._sdf_world, self.n_candidates)

    @functools.cached_property
    def _normal_batch_fn(self):
        return self._chunked(self._normal_world, self.n_candidates)

    def _support_local(self, d):
        return float(np.max(self.vertices @ d))

    def _sample_local(self, n, rng):
        idx = rng.choice(len(self._area), size=n, p=self._area / self._area.sum())
        u, v = rng.uniform(size=n), rng.uniform(size=n)
        flip = u + v > 1
        u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
        a, b, c = (self.vertices[self.faces[idx, k]] for k in range(3))
        return a + u[:, None] * (b - a) + v[:, None] * (c - a)

    @functools.cached_property
    def is_convex(self) -> bool:
        """True if every vertex lies on the inner side of every face plane (to 1e-9 * size)."""
        V, a, unit = self.vertices, self._geom["a"].T, self._geom["unit"].T
        tol = 1e-9 * self.characteristic_size
        step = max(1, 2**22 // len(V))
        for s in range(0, len(a), step):
            u = unit[s : s + step]
            off = u @ V.T - np.sum(u * a[s : s + step], 1, keepdims=True)
            if np.any(off > tol):
                return False
        return True

    @property
    def area(self) -> float:
        """Total surface area."""
        return float(np.sum(self._area))

    @property
    def volume(self) -> float:
        """Enclosed volume (positive: the faces are stored outward)."""
        return signed_volume(self.vertices, self.faces)

    @classmethod
    def repaired(cls, vertices: ArrayLike, faces: ArrayLike, **pose: Any) -> Mesh:
        """A ``Mesh`` of an almost-valid surface after :func:`repair_mesh` (duplicate vertices
        merged, degenerate and duplicate faces dropped, small holes filled, winding made
        consistent and outward).

        Raises:
            ValueError: what the repair could not fix, as :class:`Mesh` reports it.
        """
        V, F = repair_mesh(vertices, faces)
        try:
            return cls(V, F, **pose)
        except ValueError as err:
            raise ValueError(f"the mesh is invalid even after repair_mesh: {err}") from None

    @classmethod
    def from_trimesh(cls, mesh: Any, **pose: Any) -> Mesh:
        """Builds a ``Mesh`` from a ``trimesh.Trimesh`` (its vertices and faces).

        ``**pose`` takes ``position``, ``rotation`` and the keywords ``exact``, ``band``, ``cell``.
        """
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces), **pose)

    @classmethod
    def from_file(cls, path: str | Path, repair: bool = False, **pose: Any) -> Mesh:
        """Loads a mesh file (OBJ, STL, PLY, OFF, GLB, ...) with trimesh.

        Duplicate vertices are merged on load (STL stores each triangle's corners separately),
        and a multi-part file is concatenated into one mesh.

        Args:
            path: the file.
            repair: apply :func:`repair_mesh` before the checks (merge vertices, drop
                degenerate faces, fill small holes, fix the winding).
            **pose: ``position`` and ``rotation`` (and ``exact``, ``band``, ``cell``).

        Raises:
            ValueError: if the file is missing, holds no triangles, trimesh fails to read it,
                or the mesh is not a valid closed solid (the message names the file and the
                reason).
        """
        trimesh = _import_trimesh()
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"no such mesh file: {path}")
        try:
            loaded = trimesh.load(str(path), force="mesh", process=True)
        except Exception as err:  # trimesh's loaders raise anything on a malformed file
            raise ValueError(f"cannot load mesh file {path}: {type(err).__name__}: {err}") from err
        if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
            raise ValueError(f"{path} holds no triangle mesh")
        return _checked_file_mesh(cls, path, loaded, repair, pose)

    def to_trimesh(self, world: bool = True) -> Any:
        """The mesh as a ``trimesh.Trimesh``, in world coordinates unless ``world=False``."""
        V = self.vertices @ self.rotation.T + self.position if world else self.vertices
        return _import_trimesh().Trimesh(V, self.faces, process=False)


# ----------------------------------------------------------------------------------------------
# validity beyond the topology, and the documented repair (trimesh)

VOLUME_RTOL = 1e-9
"""A closed mesh must enclose a volume above ``VOLUME_RTOL * extent**3`` (extent: the longest
side of its bounding box); a flat "closed" mesh (coplanar vertices) is refused."""


def signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    """The signed volume of a closed triangle mesh (positive for outward faces)."""
    tri = np.asarray(V, np.float64)[np.asarray(F)]
    return float(np.sum(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))) / 6)


def _check_volume(tri: np.ndarray, extent: float) -> None:
    """Raises ValueError for a closed mesh that encloses (almost) no volume."""
    vol = abs(float(np.sum(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])))) / 6)
    if not vol > VOLUME_RTOL * extent**3:
        raise ValueError(
            f"mesh encloses no volume ({vol:.3g}, extent {extent:.3g}): a closed mesh must "
            f"bound a solid of volume > {VOLUME_RTOL:g} * extent^3 (flat or collapsed mesh)"
        )


def repair_mesh(vertices: ArrayLike, faces: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The documented repair of an almost-valid mesh, with trimesh (the ``[mesh]`` extra).

    In this order: merge duplicate vertices (exactly equal positions), drop degenerate
    (zero-area) and duplicate faces and unreferenced vertices, fill holes that one planar
    patch closes (``trimesh.repair.fill_holes``), make the winding consistent and outward
    (``trimesh.repair.fix_normals``). What it cannot fix (large holes, non-manifold edges,
    self-intersections) is left for :class:`Mesh` to refuse.

    Returns:
        ``(vertices, faces)`` as float64 / int64 arrays.
    """
    trimesh = _import_trimesh()
    tm = trimesh.Trimesh(
        np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False
    )
    tm.merge_vertices(merge_tex=True, merge_norm=True)
    tm.update_faces(tm.nondegenerate_faces())
    tm.update_faces(tm.unique_faces())
    tm.remove_unreferenced_vertices()
    trimesh.repair.fill_holes(tm)
    trimesh.repair.fix_normals(tm, multibody=True)
    return np.asarray(tm.vertices, np.float64), np.asarray(tm.faces, np.int64)


def _checked_file_mesh(cls, path: Path, loaded: Any, repair: bool, pose: dict) -> Mesh:
    """``Mesh`` of a loaded file; a validity error names the file and suggests the repair."""
    V, F = np.asarray(loaded.vertices), np.asarray(loaded.faces)
    if repair:
        V, F = repair_mesh(V, F)
    try:
        return cls(V, F, **pose)
    except ValueError as err:
        hint = "" if repair else " (Mesh.from_file(..., repair=True) may fix it)"
        raise ValueError(f"mesh file {path}: {err}{hint}") from None


def _check_closed(F: np.ndarray, n_vertices: int) -> None:
    """Raises ValueError unless every edge is shared by exactly two consistently oriented faces."""
    i, j = F.reshape(-1), np.roll(F, -1, axis=1).reshape(-1)
    undirected = np.minimum(i, j) * n_vertices + np.maximum(i, j)
    _, counts = np.unique(undirected, return_counts=True)
    if np.any(counts == 1):
        raise ValueError(
            f"mesh is open: {int(np.sum(counts == 1))} boundary edges (Mesh needs a closed surface;"
            " unmerged duplicate vertices also leave it open)"
        )
    if np.any(counts > 2):
        raise ValueError(f"mesh is non-manifold: {int(np.sum(counts > 2))} edges with > 2 faces")
    directed = i * n_vertices + j
    if len(np.unique(directed)) != len(directed):
        raise ValueError("mesh faces are not consistently oriented (winding order)")
