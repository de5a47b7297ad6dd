"""Closed triangle meshes as exact SDFs: trimesh loading, point-triangle distance, winding number.

``Mesh`` takes vertices and faces (or a file or ``trimesh.Trimesh``), checks that the surface is
closed and consistently oriented, and evaluates the exact distance to the nearest triangle with
the sign from the generalised winding number. trimesh is needed only for files and conversions
(the ``[mesh]`` extra).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxgpis.numerics import safe_norm, safe_sqrt
from jaxgpis.shapes.base import Shape, frozen_array

__all__ = ["Mesh"]


def _import_trimesh():
    try:
        import trimesh
    except ImportError as err:  # pragma: no cover - trimesh is in the [mesh] extra
        raise ImportError("Mesh files need trimesh: pip install 'jaxgpis[mesh]'") from err
    return trimesh


def _dot(u: jax.Array, v: jax.Array) -> jax.Array:
    """Row-wise dot product of component-major (3, F) arrays -> (F,)."""
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _tri_dist2(p: jax.Array, g: dict[str, jax.Array]) -> jax.Array:
    """Squared exact distances (F,) from a point (3,) to each triangle (after I. Quilez).

    The triangle data in ``g`` is component-major, (3, F), so that every operation runs on
    contiguous (F,) vectors (about 20x faster on XLA:CPU than (F, 3) with reductions over 3).
    """
    p = p[:, None]
    pa, pb, pc = p - g["a"], p - g["b"], p - g["c"]
    inside = jnp.sign(_dot(g["cba"], pa)) + jnp.sign(_dot(g["ccb"], pb))
    inside = inside + jnp.sign(_dot(g["cac"], pc))

    def seg(e, pe, inv):
        v = e * jnp.clip(_dot(e, pe) * inv, 0, 1) - pe
        return _dot(v, v)

    edge = jnp.minimum(
        jnp.minimum(seg(g["ba"], pa, g["iba"]), seg(g["cb"], pb, g["icb"])),
        seg(g["ac"], pc, g["iac"]),
    )
    plane = _dot(g["nor"], pa) ** 2 * g["inor"]
    return jnp.where(inside < 2, edge, plane)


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


def _winding_number(p: jax.Array, g: dict[str, jax.Array]) -> jax.Array:
    """Generalised winding number at p (3,): solid angles (Van Oosterom-Strackee) over 4 pi."""
    p = p[:, None]
    A, B, C = g["a"] - p, g["b"] - p, g["c"] - p
    la, lb, lc = (jnp.sqrt(_dot(v, v)) for v in (A, B, C))
    BxC = jnp.stack(
        [B[1] * C[2] - B[2] * C[1], B[2] * C[0] - B[0] * C[2], B[0] * C[1] - B[1] * C[0]]
    )
    den = la * lb * lc + _dot(A, B) * lc + _dot(A, C) * lb + _dot(B, C) * la
    return jnp.sum(jnp.arctan2(_dot(A, BxC), den)) / (2 * jnp.pi)


@dataclasses.dataclass(frozen=True, eq=False, repr=False)
class Mesh(Shape):
    """A closed (watertight, consistently oriented) triangle mesh.

    The SDF is the exact distance to the nearest triangle (vectorised over all F faces, O(F) per
    query) with the sign from the generalised winding number; faces are re-oriented outwards on
    construction if the mesh has negative volume. The gradient is the unit vector from the
    closest surface point (the outward normal of the distance field); within ``100 eps * size``
    of the surface, where that direction is ill-conditioned, it is the nearest face's normal.

    Attributes:
        vertices: (V, 3) float64 body-frame vertices.
        faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
    """

    vertices: ArrayLike
    faces: ArrayLike

    def _validate(self) -> None:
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

    def __repr__(self) -> str:
        return (
            f"Mesh(n_vertices={len(self.vertices)}, n_faces={len(self.faces)}, "
            f"position={self.position.tolist()}, rotation={self.rotation.tolist()})"
        )

    def _g(self, dt) -> dict[str, jax.Array]:
        return {k: jnp.asarray(v, dt) for k, v in self._geom.items()}

    def _sdf_local(self, q):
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

    @functools.cached_property
    def _sdf_batch_fn(self):
        run = jax.jit(
            lambda X, bs: jax.lax.map(self._sdf_world, X, batch_size=bs), static_argnums=1
        )
        # a power of two bounding the (chunk, 3, F) temporaries: it divides the padded batch sizes
        per_chunk = 1 << max(0, (2**16 // len(self.faces)).bit_length() - 1)
        return lambda X: run(X, max(1, min(X.shape[0], per_chunk)))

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

    @classmethod
    def from_trimesh(cls, mesh: Any, **pose: Any) -> Mesh:
        """Builds a ``Mesh`` from a ``trimesh.Trimesh`` (its vertices and faces)."""
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces), **pose)

    @classmethod
    def from_file(cls, path: str | Path, **pose: Any) -> Mesh:
        """Loads a mesh file (OBJ, STL, PLY, OFF, GLB, ...) with trimesh.

        Duplicate vertices are merged on load (STL stores each triangle's corners separately),
        and a multi-part file is concatenated into one mesh.

        Args:
            path: the file.
            **pose: ``position`` and ``rotation``.
        """
        trimesh = _import_trimesh()
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"no such mesh file: {path}")
        loaded = trimesh.load(str(path), force="mesh", process=True)
        if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
            raise ValueError(f"{path} holds no triangle mesh")
        return cls.from_trimesh(loaded, **pose)

    def to_trimesh(self, world: bool = True) -> Any:
        """The mesh as a ``trimesh.Trimesh``, in world coordinates unless ``world=False``."""
        V = self.vertices @ self.rotation.T + self.position if world else self.vertices
        return _import_trimesh().Trimesh(V, self.faces, process=False)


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
