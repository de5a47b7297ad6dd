"""Global exploration: geodesics in uncertainty-warped space on the surface mesh (eq. 29).

The mesh of ``mu_F = 0`` is a graph over its vertices and edges; each edge costs the line integral
of ``1 / a`` along it, the target is the vertex of largest acquisition, and SciPy's Dijkstra
finds the cheapest path from the vertex nearest the probe. The robot travels a fraction ``t*``
of it and re-plans (receding horizon): see :func:`truncate_path`.

The line integral takes ``a`` linear along each edge between its two vertex values (exact for
that interpolant: ``|e| log(a_j / a_i) / (a_j - a_i)``), so a plan needs the acquisition at the
vertices only. The paper's Simpson rule with a midpoint evaluation per edge (``midpoints=True``)
costs three times as many evaluations (a mesh has about 3 edges per vertex) for the same plan:
on the box at n = 2000 (planning meshes of 32 and 64 cells) both plans reach the same target and
their warped lengths ``int 1/V ds`` (exact variance along the polylines) agree within 0.01 %;
a 1 m closed-loop global run has the same U and Hausdorff (``benchmarks/planning.py``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from jaxgpis import surface
from jaxgpis.acquisition import Acquisition, variance
from jaxgpis.gpis import GPISError, GPISState


class GlobalPath(NamedTuple):
    """A planned path on the mesh.

    Attributes:
        points: ``(K, 3)`` vertex positions from the start vertex to the target.
        vertices: ``(K,)`` vertex indices.
        cost: total warped length ``sum int 1/a ds``.
        length: Euclidean length of the polyline.
        target: index of the argmax vertex.
        start: index of the vertex nearest the probe.
    """

    points: np.ndarray
    vertices: np.ndarray
    cost: float
    length: float
    target: int
    start: int


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges ``(E, 2)`` (``i < j``) of a triangle mesh."""
    f = np.asarray(faces, np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.sort(e, axis=1)
    if len(e) == 0:
        return e.reshape(0, 2)
    # one int64 key per edge: a 1-D unique is ~10x faster than np.unique(axis=0)
    base = int(e.max()) + 1
    key = np.unique(e[:, 0] * base + e[:, 1])
    return np.stack([key // base, key % base], axis=1)


def acquisition_values(
    state: GPISState, points: np.ndarray, acquisition: Acquisition, chunk: int = 1024
) -> np.ndarray:
    """``a`` at many points (the variance uses one multi-RHS solve per block)."""
    if acquisition is variance:
        return surface.evaluate_variance(surface.compact(state), points)
    fn = functools.partial(_batched(acquisition), state)
    pts = np.asarray(points, state.dtype)
    out = np.empty(len(pts), state.dtype)
    for s in range(0, len(pts), chunk):
        part = pts[s : s + chunk]
        k = len(part)
        if k < chunk:
            part = np.concatenate([part, np.repeat(part[-1:], chunk - k, 0)])
        out[s : s + k] = np.asarray(fn(jnp.asarray(part)))[:k]
    return out


@functools.lru_cache(maxsize=64)
def _batched(acquisition: Acquisition):
    """One compiled batch evaluator per acquisition function (the state is an argument)."""
    return jax.jit(jax.vmap(acquisition, in_axes=(None, 0)))


def edge_weights(
    vertices: np.ndarray,
    edges: np.ndarray,
    a_vertices: np.ndarray,
    a_midpoints: np.ndarray | None = None,
) -> np.ndarray:
    """``int_E 1/a ds`` per edge; ``a > 0`` (shifted to be positive, see :func:`global_path`).

    With ``a_midpoints`` (``(E,)``): Simpson's rule. Without: the exact integral of ``1/a`` for
    ``a`` linear between the two vertex values, ``|e| (log a_j - log a_i) / (a_j - a_i)``
    (``|e| / a`` where they are equal).
    """
    length = np.linalg.norm(vertices[edges[:, 1]] - vertices[edges[:, 0]], axis=1)
    a0, a1 = a_vertices[edges[:, 0]], a_vertices[edges[:, 1]]
    if a_midpoints is not None:
        return length * (1.0 / a0 + 4.0 / a_midpoints + 1.0 / a1) / 6.0
    # log(a1/a0)/(a1-a0) = log1p(t)/t / a0 with t = a1/a0 - 1; the series for |t| small
    t = a1 / a0 - 1.0
    small = np.abs(t) < 1e-4
    ts = np.where(small, 1.0, t)
    ratio = np.where(small, 1.0 - t / 2.0 + t * t / 3.0, np.log1p(ts) / ts)
    return length * ratio / a0


def global_path(
    state: GPISState,
    x0,
    mesh: surface.SurfaceMesh,
    acquisition: Acquisition = variance,
    a_floor: float = 1e-3,
    exclude=None,
    exclude_radius: float = 0.0,
    *,
    midpoints: bool = False,
) -> GlobalPath:
    """Solve eq. 29 on the mesh: the cheapest path (weights ``1/a``) to ``argmax_V a``.

    Args:
        state: the GPIS (for the acquisition where the mesh does not carry it).
        x0: ``(3,)`` probe position; the path starts at the nearest vertex.
        mesh: the current surface mesh (``extract_mesh``).
        acquisition: ``a(state, x)``; the variance by default (its vertex values are reused from
            ``mesh.variance`` when present).
        a_floor: acquisitions that can be zero or negative (normal finding, penalties) are
            shifted so that the smallest value on the mesh becomes ``a_floor`` times the range.
        exclude: optional ``(k, 3)`` points (e.g. targets a policy failed to reach): vertices
            within ``exclude_radius`` of any of them are not chosen as the target (they stay in
            the graph). If that excludes every vertex, the exclusion is ignored.
        exclude_radius: radius (m) of the excluded balls.
        midpoints: evaluate ``a`` at every edge midpoint too and integrate by Simpson's rule
            (the paper's quadrature; three times the evaluations). By default the edge weights
            come from the vertex values alone (:func:`edge_weights`).

    Returns:
        The :class:`GlobalPath`.

    Raises:
        GPISError: for an empty mesh.
    """
    if mesh.is_empty:
        raise GPISError("global_path: the mesh is empty (nothing touched yet)")
    V = np.asarray(mesh.vertices, np.float64)
    edges = mesh_edges(mesh.faces)
    if acquisition is variance and mesh.variance is not None:
        a_v = np.asarray(mesh.variance, np.float64)
    else:
        a_v = acquisition_values(state, V, acquisition).astype(np.float64)
    if midpoints:
        mid = 0.5 * (V[edges[:, 0]] + V[edges[:, 1]])
        a_m = acquisition_values(state, mid, acquisition).astype(np.float64)
        lo, hi = min(a_v.min(), a_m.min()), max(a_v.max(), a_m.max())
    else:
        a_m, lo, hi = None, a_v.min(), a_v.max()
    floor = a_floor * max(hi - lo, 1e-12)
    if lo <= floor:
        a_v = a_v - lo + floor
        a_m = None if a_m is None else a_m - lo + floor
    w = edge_weights(V, edges, a_v, a_m)
    nv = len(V)
    graph = coo_matrix((w, (edges[:, 0], edges[:, 1])), shape=(nv, nv)).tocsr()
    start = int(np.argmin(np.linalg.norm(V - np.asarray(x0, np.float64)[None], axis=1)))
    score = a_v
    if exclude is not None and len(exclude) and exclude_radius > 0:
        ex = np.asarray(exclude, np.float64).reshape(-1, 3)
        d2 = ((V[:, None, :] - ex[None]) ** 2).sum(-1).min(1)
        allowed = d2 > exclude_radius**2
        if allowed.any():
            score = np.where(allowed, a_v, -np.inf)
    target = int(np.argmax(score))
    dist, pred = dijkstra(graph, directed=False, indices=start, return_predecessors=True)
    if not np.isfinite(dist[target]):
        # the target lies on another connected component: head for the best reachable vertex
        reachable = np.isfinite(dist)
        best = np.where(reachable, score, -np.inf)
        if not np.isfinite(best).any():
            best = np.where(reachable, a_v, -np.inf)
        target = int(np.argmax(best))
    path = [target]
    while path[-1] != start:
        path.append(int(pred[path[-1]]))
    idx = np.array(path[::-1])
    pts = V[idx]
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    return GlobalPath(pts, idx, float(dist[target]), length, target, start)


def truncate_path(points: np.ndarray, fraction: float, min_length: float = 0.0) -> np.ndarray:
    """The first ``fraction`` of a polyline by arc length (at least ``min_length``), ``(K', 3)``."""
    pts = np.asarray(points)
    if len(pts) < 2:
        return pts
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.r_[0.0, np.cumsum(seg)]
    goal = min(max(fraction * cum[-1], min_length), cum[-1])
    k = int(np.searchsorted(cum, goal))
    if k >= len(pts):
        return pts
    t = (goal - cum[k - 1]) / max(seg[k - 1], 1e-12)
    end = pts[k - 1] + t * (pts[k] - pts[k - 1])
    return np.vstack([pts[:k], end[None]])
