"""Closed triangle meshes as exact SDFs: trimesh loading, point-triangle distance, winding number.

``Mesh`` takes vertices and faces (or a file or ``trimesh.Trimesh``), checks that the surface is
closed and consistently oriented, and evaluates the exact distance to the nearest triangle with
the sign from the generalised winding number (small meshes), or the grid index of
:mod:`jaxgpis.shapes.mesh_grid` (large meshes: exact within a band of the surface). The
point-triangle kernels are in :mod:`jaxgpis.shapes.triangles`. trimesh is needed only for files
and conversions (the ``[mesh]`` extra).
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

from jaxgpis.numerics import check_number, float_dtype, safe_norm, safe_sqrt
from jaxgpis.shapes.base import Shape, check_positive, frozen_array, nan_at_nan
from jaxgpis.shapes.mesh_grid import (
    GRID_TABLES,
    MAX_CANDIDATES,
    build_distance_grid,
    build_index,
    grid_sdf,
)
from jaxgpis.shapes.triangles import (
    closest_offset,
    closest_point_feature,
    pseudo_normals,
    tri_dist2,
    winding_number,
)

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


@dataclasses.dataclass(frozen=True, eq=False, repr=False)
class Mesh(Shape):
    """A closed (watertight, consistently oriented) triangle mesh.

    Faces are re-oriented outwards on construction if the mesh has negative volume. Two
    evaluation paths give the same values near the surface:

    * exact (``exact=True``; the default for meshes of at most ``EXACT_MAX_FACES`` faces): the
      distance to the nearest of all F triangles (O(F) per query) with the sign from the
      generalised winding number. ``sdf_exact`` / ``sdf_exact_batch`` always take this path.
    * grid (``exact=False``; the default for larger meshes): ``mesh_grid.build_index`` runs once
      at construction (or reads the disk cache, ``mesh_grid.cache_dir``). Every point within
      ``band`` of the surface lies in an *exact leaf* of the octree below its grid cell; a query
      there takes the exact distance over a window of ``n_candidates`` (K <= ``max_candidates``,
      default 256) faces that provably include the nearest one, with the sign from the
      angle-weighted pseudo normal of the closest feature: exact to rounding, like the exact
      path. Elsewhere in the grid it is the trilinear interpolant of the node distances (within
      ``(1 + sqrt 3) cell`` of the true distance by construction, measured within 0.35 cell on
      the YCB objects, with the right sign); outside the grid ``|x - clamp(x)| +
      sdf(clamp(x))``, clamping to the grid box: continuous, and an upper bound on the distance
      within that error. At the edge of the exact region (a distance of at least ``band``) the
      value jumps by at most that interpolation error.

    The gradient is the unit vector from the closest surface point (the outward normal of the
    distance field); within ``100 eps * size`` of the surface, where that direction is
    ill-conditioned, it is the nearest face's normal. Off the band (grid path) it is the
    gradient of the interpolant.

    A ``Mesh`` is a pytree whose leaves are its tables (the face data of the exact path and the
    grid's), so a jitted function that takes the mesh as an argument gets them as inputs, not
    as constants compiled into its program (a function that closes over a mesh does embed them:
    pass it as an argument). The leaves are device arrays made once per x64 mode and shared
    by ``posed`` copies; everything else (pose, sizes) is static, compared by identity of the
    instance, so a program compiles once per mesh instance, as with a static argument.

    Attributes:
        vertices: (V, 3) float64 body-frame vertices.
        faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
        exact: the evaluation path (None: exact iff F <= ``EXACT_MAX_FACES``); becomes a bool.
        band: distance from the surface within which the grid path is exact (default 0.02).
        cell: the grid spacing (default ``band / 2``, at least the longest extent / 160).
        max_candidates: faces listed at most per octree leaf (grid path; default
            ``mesh_grid.MAX_CANDIDATES``): a query's cost follows it, the tables' size and the
            build time follow its inverse.
    """

    vertices: ArrayLike
    faces: ArrayLike
    exact: bool | None = dataclasses.field(default=None, kw_only=True)
    band: float = dataclasses.field(default=0.02, kw_only=True)
    cell: float | None = dataclasses.field(default=None, kw_only=True)
    max_candidates: int | None = dataclasses.field(default=None, kw_only=True)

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
            leaf = MAX_CANDIDATES if self.max_candidates is None else self.max_candidates
            leaf = int(check_number(leaf, "max_candidates", lo=1, integer=True))
            object.__setattr__(self, "max_candidates", leaf)
            object.__setattr__(self, "_grid", build_index(V, F, band, self.cell, leaf))

    def posed(self, **pose: Any) -> Mesh:
        """This mesh at another pose (``position``, ``rotation``), sharing its built geometry.

        Unlike ``dataclasses.replace`` it does not rebuild the acceleration grid (nor copy its
        tables to the device again).
        """
        if set(pose) - {"position", "rotation"}:
            raise TypeError(f"posed takes position and rotation, got {sorted(pose)}")
        new = copy.copy(self)  # through __getstate__: without the per-instance caches
        object.__setattr__(new, "position", pose.get("position", (0.0, 0.0, 0.0)))
        object.__setattr__(new, "rotation", pose.get("rotation"))
        new.__post_init__()
        if self.__dict__.get("_device") is not None and "_leaves" not in self.__dict__:
            object.__setattr__(new, "_device", self._device)  # the same tables, shared
        return new

    def __repr__(self) -> str:
        return (
            f"Mesh(n_vertices={len(self.vertices)}, n_faces={len(self.faces)}, exact={self.exact}, "
            f"position={self.position.tolist()}, rotation={self.rotation.tolist()})"
        )

    # -- the pytree leaves: the exact path's face data, the grid path's tables ------------------
    def _host_leaves(self) -> dict[str, np.ndarray]:
        out = {f"geom_{k}": v for k, v in self._geom.items()}
        if not self.exact:
            out.update({f"grid_{k}": self._grid[k] for k in GRID_TABLES})
        return out

    def _g(self, dt) -> dict[str, jax.Array]:
        leaves = self._device_leaves()
        return {k[5:]: v.astype(dt) for k, v in leaves.items() if k.startswith("geom_")}

    def _tables(self) -> dict[str, jax.Array]:
        leaves = self._device_leaves()
        return {k[5:]: v for k, v in leaves.items() if k.startswith("grid_")}

    @property
    def n_candidates(self) -> int:
        """K, the faces a query of the grid path reads (the longest leaf list), or F (exact)."""
        return len(self.faces) if self.exact else int(self._grid["window"])

    @property
    def grid_stats(self) -> dict[str, Any] | None:
        """The grid path's build: timings (s), cells, octree nodes and depth, list lengths."""
        return None if self.exact else dict(self._grid["stats"])

    @property
    def grid_box(self) -> np.ndarray | None:
        """The body-frame box (2, 3) the grid covers (bounds + ``band + 3 cell``), or None."""
        if self.exact:
            return None
        lo = self._grid["origin"]
        return np.stack([lo, lo + self._grid["shape"] * self._grid["cell"]])

    @functools.cached_property
    def _size(self) -> float:
        return self.characteristic_size

    def _sdf_local(self, q):
        if self.exact:
            return self._exact_local(q)
        return grid_sdf(q, self._tables(), self._grid, self._size)

    def _exact_local(self, q):
        dt = q.dtype
        g = self._g(dt)
        q0 = jax.lax.stop_gradient(q)
        d2 = tri_dist2(q0, g)
        j = jnp.argmin(d2)
        dist = safe_sqrt(d2[j])
        sign = jnp.where(winding_number(q0, g) > 0.5, -1, 1).astype(dt)
        # gradient, written out (autodiff through the O(F) kernel compiles slowly): the unit
        # vector from the closest point, or the nearest face's normal on the surface itself
        away = -closest_offset(q0, {k: v[..., j, None] for k, v in g.items()})
        near = dist <= 100 * jnp.finfo(dt).eps * self._size
        grad = jnp.where(near, g["unit"][:, j], sign * away / jnp.where(near, 1, safe_norm(away)))
        lin = jnp.sum(jax.lax.stop_gradient(grad) * q)
        return jax.lax.stop_gradient(sign * dist - lin) + lin

    def sdf_exact(self, x: ArrayLike) -> jax.Array:
        """The exact (brute-force, O(F)) signed distance at one world point (3,) -> ()."""
        x = jnp.asarray(x)
        if x.shape != (3,):
            raise ValueError(f"expected one point of shape (3,), got {x.shape}")
        return _exact_one(self, x)

    def sdf_exact_batch(self, X: ArrayLike) -> jax.Array:
        """The exact (brute-force) signed distances (N,) at world points (N, 3)."""
        X = jnp.asarray(X)
        if X.ndim != 2 or X.shape[1] != 3:
            raise ValueError(f"expected points of shape (N, 3), got {X.shape}")
        return _exact_many(self, X, _chunk(len(self.faces), max(X.shape[0], 1)))

    def _exact_world(self, x: jax.Array) -> jax.Array:
        x = x.astype(float_dtype(x))
        return nan_at_nan(x, self._exact_local(self.to_body(x)).astype(x.dtype))

    def _batch_size(self, n: int) -> int | None:
        return _chunk(self.n_candidates, n)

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


def _chunk(width: int, n: int) -> int:
    """Points per ``lax.map`` chunk: a power of two bounding the (chunk, 3, width) temporaries
    (it divides the padded batch sizes)."""
    return max(1, min(n, 1 << max(0, (2**16 // width).bit_length() - 1)))


@jax.jit
def _exact_one(mesh: Mesh, x: jax.Array) -> jax.Array:
    return mesh._exact_world(x)


@functools.partial(jax.jit, static_argnums=2)
def _exact_many(mesh: Mesh, X: jax.Array, batch: int) -> jax.Array:
    return jax.lax.map(mesh._with_dtype(float_dtype(X))._exact_world, X, batch_size=batch)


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
