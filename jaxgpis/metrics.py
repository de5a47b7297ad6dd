"""Surface-error metrics against ground truth, travel length, and exploration histories.

Point-set distances use ``scipy.spatial.cKDTree``. Either argument of ``hausdorff`` / ``chamfer``
may be

* an (N, 3) array-like of points;
* a :class:`jaxgpis.shapes.Shape`, sampled with ``sample_surface(n_samples, key)``;
* a mesh-like object with ``vertices`` (V, 3) and ``faces`` (F, 3) (e.g. ``trimesh.Trimesh`` or the
  mesh from ``jaxgpis.surface``): its vertices plus ``n_samples`` area-weighted samples of its
  triangles, so that large flat triangles are not under-sampled; with ``vertices`` only, just the
  vertices.

Distances between sampled surfaces carry a sampling error of the order of the sample spacing
(``sqrt(area / n_samples)``); raise ``n_samples`` to tighten it.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np
from scipy.spatial import cKDTree
from skimage import measure

from jaxgpis import surface
from jaxgpis.io import FileFormatError, atomic_write
from jaxgpis.shapes import Shape, numpy_rng

__all__ = [
    "as_points",
    "hausdorff",
    "chamfer",
    "resolution_floor",
    "Floor",
    "travel_length",
    "History",
]


def _check_points(P: np.ndarray, name: str) -> np.ndarray:
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"{name} must be points of shape (N, 3), got shape {P.shape}")
    if len(P) == 0:
        raise ValueError(f"{name} is empty: need at least one point")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"{name} contains non-finite coordinates")
    return P


def _mesh_samples(V: np.ndarray, F: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    F = np.asarray(F)
    if F.size == 0:
        return V
    if F.ndim != 2 or F.shape[1] != 3 or F.min() < 0 or F.max() >= len(V):
        raise ValueError(f"faces must be (F, 3) indices into the {len(V)} vertices")
    tri = V[F.astype(np.int64)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if n == 0 or not area.sum() > 0:
        return V
    idx = rng.choice(len(F), size=n, p=area / area.sum())
    u, v = rng.uniform(size=n), rng.uniform(size=n)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    a, b, c = tri[idx, 0], tri[idx, 1], tri[idx, 2]
    return np.concatenate([V, a + u[:, None] * (b - a) + v[:, None] * (c - a)])


def as_points(obj: Any, n_samples: int = 20000, key: Any = None, name: str = "input") -> np.ndarray:
    """Turns a point set, a ``Shape`` or a mesh-like object into a (N, 3) float64 point array.

    Args:
        obj: (N, 3) array-like, a ``Shape``, or an object with ``vertices`` (and ``faces``).
        n_samples: surface samples drawn from a ``Shape`` or from a mesh's triangles.
        key: ``jax.random`` key (or int seed, or None for seed 0) for the sampling.
        name: used in error messages.

    Returns:
        (N, 3) float64 points.

    Raises:
        ValueError: empty, non-finite or wrongly shaped input.
    """
    if isinstance(obj, Shape):
        if n_samples < 1:
            raise ValueError(f"n_samples must be positive to sample {name}, got {n_samples}")
        return _check_points(obj.sample_surface(n_samples, key), name)
    if hasattr(obj, "vertices"):
        V = _check_points(np.asarray(obj.vertices, dtype=np.float64).reshape(-1, 3), name)
        faces = getattr(obj, "faces", None)
        if faces is None:
            return V
        return _mesh_samples(V, faces, int(n_samples), numpy_rng(key))
    P = np.asarray(obj, dtype=np.float64)
    if P.size == 0:
        raise ValueError(f"{name} is empty: need at least one point")
    return _check_points(P, name)


def _both(a: Any, b: Any, n_samples: int, key: Any) -> tuple[np.ndarray, np.ndarray]:
    if key is None:
        key = jax.random.PRNGKey(0)
    elif isinstance(key, (int, np.integer)):
        key = jax.random.PRNGKey(int(key))
    ka, kb = jax.random.split(key)
    return as_points(a, n_samples, ka, "a"), as_points(b, n_samples, kb, "b")


def _directed(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Distances (len(P),) from each point of P to its nearest neighbour in Q."""
    return cKDTree(Q).query(P, k=1)[0]


def hausdorff(a: Any, b: Any, n_samples: int = 20000, key: Any = None) -> float:
    """Symmetric Hausdorff distance ``max(max_p d(p, B), max_q d(q, A))``.

    Args:
        a, b: point sets (N, 3), ``Shape`` objects or mesh-like objects (see the module docstring).
        n_samples: samples per ``Shape`` / mesh surface.
        key: ``jax.random`` key for the sampling (split between ``a`` and ``b``); None = seed 0.

    Returns:
        The distance, a Python float.
    """
    A, B = _both(a, b, n_samples, key)
    return float(max(_directed(A, B).max(), _directed(B, A).max()))


def chamfer(a: Any, b: Any, n_samples: int = 20000, key: Any = None) -> float:
    """Symmetric Chamfer distance: the average of the two directed mean nearest-neighbour distances.

    ``0.5 * (mean_{p in A} d(p, B) + mean_{q in B} d(q, A))`` with unsquared Euclidean distances,
    so it has units of length and equals ``d`` for two concentric spheres whose radii differ by d.

    Args:
        a, b: point sets (N, 3), ``Shape`` objects or mesh-like objects (see the module docstring).
        n_samples: samples per ``Shape`` / mesh surface.
        key: ``jax.random`` key for the sampling (split between ``a`` and ``b``); None = seed 0.

    Returns:
        The distance, a Python float.
    """
    A, B = _both(a, b, n_samples, key)
    return float(0.5 * (_directed(A, B).mean() + _directed(B, A).mean()))


class Floor(NamedTuple):
    """What meshing the *true* surface on a metric grid costs (see :func:`resolution_floor`)."""

    hausdorff: float
    chamfer: float
    cell: float  # the grid's largest cell edge (m)


#: points per SDF call of :func:`resolution_floor` (bounds the memory of the mesh shapes)
_FLOOR_CHUNK = 1 << 16


def resolution_floor(
    shape: Shape, bounds: Any, resolution: int, n_samples: int = 20000, key: Any = None, truth=None
) -> Floor:
    """What a metric mesh of this grid does to the truth itself: the Hausdorff and Chamfer
    distances between the true surface and *its own* marching-cubes mesh on the grid that
    :func:`jaxgpis.surface.extract_mesh` uses for ``(bounds, resolution)``.

    A learned surface meshed at this resolution is measured against the truth through the same
    discretisation: a thin wall (a 6 mm bowl on 1.75 cm cells) or a sharp edge costs up to a
    cell. It is not a strict lower bound: a learned surface smoother or thicker than the truth
    (a thin wall learned as a shell) meshes more completely and can measure below it
    (measured: the bowl's floor at 40 cells is 9.1 % of the diagonal, the ``sensed`` model
    reached 5.5 % there after 8 m). With ``truth`` the
    fixed samples a run is measured against, the floor also holds their sampling error (the
    largest gaps between 4000 random points on a 1 m^2 surface are about 3 cm). Compare a
    target with the floor before reading a MISS as the model's.

    Args:
        shape: the true shape (its ``sdf_batch``, positive outside, is meshed at level 0).
        bounds: ``(2, 3)`` box of the metric mesh (e.g. ``shape.bounds(margin=cfg.margin)``).
        resolution: grid cells per axis.
        n_samples: samples per surface, as in :func:`hausdorff`.
        key: sampling key of the mesh triangles (as in :func:`hausdorff`).
        truth: the reference to measure against (points, a mesh or a ``Shape``; default
            ``shape`` itself), e.g. the fixed truth samples of an exploration run.

    Returns:
        :class:`Floor` ``(hausdorff, chamfer, cell)`` in metres.

    Raises:
        ValueError: the true surface does not cross the grid (no sign change), or bad
            ``bounds`` / ``resolution`` (named).
    """
    b = np.asarray(bounds, dtype=float)
    if b.shape != (2, 3) or not np.all(np.isfinite(b)) or not np.all(b[1] > b[0]):
        raise ValueError(f"bounds must be a finite (2, 3) array with upper > lower, got {bounds!r}")
    surface.check_grid_resolution(resolution, "resolution_floor")
    axes = surface.grid_axes(b, resolution)
    G = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    d = np.concatenate(
        [
            np.asarray(shape.sdf_batch(G[i : i + _FLOOR_CHUNK]), dtype=np.float64)
            for i in range(0, len(G), _FLOOR_CHUNK)
        ]
    ).reshape([len(a) for a in axes])
    if not (d.min() < 0.0 < d.max()):
        raise ValueError(
            f"the true surface of {type(shape).__name__} does not cross the grid of bounds "
            f"{b.tolist()} at resolution {resolution}"
        )
    spacing = tuple(float(a[1] - a[0]) for a in axes)
    V, F, _, _ = measure.marching_cubes(d, level=0.0, spacing=spacing)
    mesh = _Mesh(V + b[0], F)
    ref = shape if truth is None else truth
    return Floor(
        hausdorff(mesh, ref, n_samples=n_samples, key=key),
        chamfer(mesh, ref, n_samples=n_samples, key=key),
        max(spacing),
    )


class _Mesh(NamedTuple):
    vertices: np.ndarray
    faces: np.ndarray


def normal_error(state: Any, points: Any, true_normals: Any) -> float:
    """Mean angle (degrees) between the GP normal (eq. 5) and the true normal at given points.

    Args:
        state: a :class:`jaxgpis.GPISState`.
        points: ``(N, 3)`` points, usually samples of the true surface.
        true_normals: ``(N, 3)`` unit normals of the true surface there.

    Returns:
        The mean angle in degrees (0 = perfect; 90 = no information, e.g. a zero GP gradient).
    """
    P = _check_points(np.asarray(points, np.float64), "points")
    N = _check_points(np.asarray(true_normals, np.float64), "true_normals")
    if len(P) != len(N):
        raise ValueError(f"normal_error: {len(P)} points but {len(N)} normals")
    est = np.asarray(surface.evaluate_normals(state, P.astype(state.dtype)), np.float64)
    cos = np.sum(est * N, axis=1) / np.maximum(np.linalg.norm(N, axis=1), 1e-300)
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean())


def travel_length(path: Any) -> float:
    """Length of a polyline: the sum of its segment lengths.

    Args:
        path: (T, D) array-like or sequence of D-dimensional points (usually D = 3).

    Returns:
        The length (0.0 for fewer than two points), a Python float.
    """
    P = np.asarray(path, dtype=np.float64)
    if P.size == 0:
        return 0.0
    if P.ndim != 2:
        raise ValueError(f"path must have shape (T, D), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("path contains non-finite coordinates")
    return float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))


_FIELDS = ("travel", "n_points", "uncertainty", "hausdorff")


@dataclasses.dataclass(frozen=True, eq=False)
class History:
    """Exploration progress, one entry per recorded step (Fig. 3e/3f of the paper).

    Attributes:
        travel: (T,) cumulative travel length (m).
        n_points: (T,) number of data points in the model (int64).
        uncertainty: (T,) uncertainty measure U(D) (eq. 8).
        hausdorff: (T,) Hausdorff error against the ground truth (NaN where unknown).
    """

    travel: Any = ()
    n_points: Any = ()
    uncertainty: Any = ()
    hausdorff: Any = ()

    def __post_init__(self) -> None:
        for name in _FIELDS:
            raw = getattr(self, name)
            arr = np.asarray(raw, dtype=np.float64)
            if arr.ndim != 1:
                raise ValueError(f"History.{name} must be 1-D, got shape {arr.shape}")
            if name == "n_points":
                if not np.all(arr == np.round(arr)):
                    raise ValueError("History.n_points must hold integers")
                arr = arr.astype(np.int64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        lengths = {name: len(getattr(self, name)) for name in _FIELDS}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"History arrays must have equal lengths, got {lengths}")

    def __len__(self) -> int:
        return len(self.travel)

    def append(
        self, travel: float, n_points: int, uncertainty: float, hausdorff: float = math.nan
    ) -> History:
        """A new ``History`` with one more entry (the arrays are immutable)."""
        new = (travel, n_points, uncertainty, hausdorff)
        return History(*(np.append(getattr(self, f), v) for f, v in zip(_FIELDS, new, strict=True)))

    def to_dict(self) -> dict[str, list]:
        """Plain lists keyed by field name (NaN kept as float NaN)."""
        return {name: getattr(self, name).tolist() for name in _FIELDS}

    def to_csv(self, path: str | Path) -> None:
        """Writes a CSV file with a header row ``travel,n_points,uncertainty,hausdorff``
        (atomically: a temporary file renamed over ``path``)."""
        buf = io.StringIO(newline="")
        writer = csv.writer(buf)
        writer.writerow(_FIELDS)
        for row in zip(*(getattr(self, name) for name in _FIELDS), strict=True):
            writer.writerow([repr(float(v)) if isinstance(v, float) else int(v) for v in row])
        atomic_write(path, buf.getvalue())

    def to_json(self, path: str | Path) -> None:
        """Writes strict JSON: an object of lists, with NaN written as ``null`` (atomically)."""
        data = {
            k: [None if isinstance(v, float) and math.isnan(v) else v for v in vals]
            for k, vals in self.to_dict().items()
        }
        atomic_write(path, json.dumps(data, indent=1, allow_nan=False))

    @classmethod
    def from_dict(cls, data: dict[str, Sequence]) -> History:
        """Inverse of ``to_dict`` (``None`` entries become NaN)."""
        if not isinstance(data, dict):
            raise ValueError(f"History data must be a dict of lists, got {type(data).__name__}")
        missing = [k for k in _FIELDS if k not in data]
        if missing:
            raise ValueError(f"History data lacks fields {missing}")
        return cls(*([math.nan if v is None else v for v in data[k]] for k in _FIELDS))

    @classmethod
    def from_json(cls, path: str | Path) -> History:
        """Reads a file written by ``to_json``.

        Raises:
            FileFormatError: a missing file, or one that is not such a history (naming it).
        """
        try:
            return cls.from_dict(json.loads(Path(path).read_text(encoding="utf-8")))
        except FileNotFoundError:
            raise FileFormatError(f"{path}: no such file") from None
        except (ValueError, TypeError, UnicodeDecodeError) as e:  # JSONDecodeError included
            raise FileFormatError(f"{path}: not a History JSON file ({e})") from None

    @classmethod
    def from_csv(cls, path: str | Path) -> History:
        """Reads a file written by ``to_csv``.

        Raises:
            FileFormatError: a missing file, or one that is not such a history (naming it).
        """
        try:
            with open(path, newline="", encoding="utf-8") as fh:
                rows = list(csv.DictReader(fh))
            return cls(*([float(r[k]) for r in rows] for k in _FIELDS))
        except FileNotFoundError:
            raise FileFormatError(f"{path}: no such file") from None
        except (KeyError, ValueError, TypeError, UnicodeDecodeError, csv.Error) as e:
            why = f"{type(e).__name__}: {e}"
            raise FileFormatError(f"{path}: not a History CSV file ({why})") from None
