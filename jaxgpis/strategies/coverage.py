"""Coverage: a global strategy that heads for the part of the estimated surface farthest from
every contact (ours).

The worst-case (Hausdorff) error of a learned surface lives where nothing was touched: a bulge
of the estimate, a hole that was never opened, a face that was never reached. For a surface
model that interpolates between contacts, that error is bounded by the *covering radius* of the
contacts -- the largest distance from a point of the surface to its nearest contact -- so the
sample that lowers the bound most is the farthest one (farthest-point sampling). The variance
(eq. 9) ranks vertices the same way only while it has not saturated: with a short-range kernel
(the residual GP of the prior models, ``l = 0.1``) every vertex more than ~2 l from the data has
the prior variance, and ``argmax V`` is an arbitrary one of them.

:class:`CoveragePolicy` therefore plans on the current mesh (eq. 29's graph) with the distance
to the nearest contact ``D(v)`` in place of the acquisition: the target is ``argmax D``, edges
cost ``int 1 / (D + d0) ds`` (Simpson's rule, as :func:`~jaxgpis.strategies.edge_weights`), so
the path itself prefers untouched ground, and the probe travels the first ``t_star`` of it
before re-planning (receding horizon). ``D`` needs only the contact points of the state and a
KD-tree; it does not depend on the kernel. Failed paths (targets on a part of the estimate the
probe cannot slide to) are remembered like :class:`~jaxgpis.strategies.GlobalPolicy` does.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from jaxgpis import surface
from jaxgpis.gpis import GPISError, GPISState, valid_data
from jaxgpis.strategies.global_path import edge_weights, mesh_edges
from jaxgpis.strategies.policies import GlobalPolicy, Observation

__all__ = ["CoveragePath", "CoveragePolicy", "contact_points", "coverage_path"]


def contact_points(state: GPISState) -> np.ndarray:
    """``(k, d)`` inputs of the state's contact rows: value observations with target 0."""
    X, y = valid_data(state)
    X = X.astype(np.float64)
    is_contact = y == 0
    if state.coef is not None:
        c = np.asarray(state.coef)[: len(y)]
        is_contact &= (c[:, 0] == 1) & np.all(c[:, 1:] == 0, axis=1)
    return X[is_contact]


class CoveragePath(NamedTuple):
    """A planned coverage path on the mesh.

    Attributes:
        points: ``(K, 3)`` vertex positions from the start vertex to the target.
        vertices: ``(K,)`` vertex indices.
        length: Euclidean length of the polyline (m).
        target: index of the target vertex (farthest from the contacts).
        start: index of the vertex nearest the probe.
        radius: ``D(target)``, the covering radius of the contacts on the mesh (m).
    """

    points: np.ndarray
    vertices: np.ndarray
    length: float
    target: int
    start: int
    radius: float


def coverage_path(
    mesh: surface.SurfaceMesh,
    x0,
    contacts: np.ndarray,
    d0: float = 0.02,
    exclude=None,
    exclude_radius: float = 0.0,
) -> CoveragePath:
    """The cheapest path (weights ``1 / (D + d0)``) from the vertex nearest ``x0`` to the
    vertex farthest from every contact (``D`` = distance to the nearest contact).

    Args:
        mesh: the current surface mesh.
        x0: ``(3,)`` probe position.
        contacts: ``(k, 3)`` contact points (:func:`contact_points`); none: every vertex has
            ``D = inf`` and the target is the one of largest variance.
        d0: offset (m) of the edge cost, so touched ground costs ``1 / d0`` per metre.
        exclude: ``(j, 3)`` points whose ``exclude_radius``-balls hold no target (ignored if
            they cover every vertex), e.g. targets that could not be reached.
        exclude_radius: radius (m) of those balls.

    Returns:
        The :class:`CoveragePath` (targets on other connected components than the start are
        replaced by the farthest reachable vertex).

    Raises:
        GPISError: for an empty mesh.
    """
    if mesh.is_empty:
        raise GPISError("coverage_path: the mesh is empty (nothing touched yet)")
    V = np.asarray(mesh.vertices, np.float64)
    edges = mesh_edges(mesh.faces)
    mid = 0.5 * (V[edges[:, 0]] + V[edges[:, 1]])
    C = np.asarray(contacts, np.float64).reshape(-1, 3)
    if len(C):
        tree = cKDTree(C)
        D, Dm = tree.query(V)[0], tree.query(mid)[0]
        score = D.copy()
    else:
        D, Dm = np.ones(len(V)), np.ones(len(mid))
        score = np.asarray(mesh.variance if mesh.variance is not None else D, np.float64)
    w = edge_weights(V, edges, D + d0, Dm + d0)
    if exclude is not None and len(exclude) and exclude_radius > 0:
        ex = np.asarray(exclude, np.float64).reshape(-1, 3)
        near = cKDTree(ex).query(V)[0] <= exclude_radius
        if not near.all():
            score = np.where(near, -np.inf, score)
    nv = len(V)
    graph = coo_matrix((w, (edges[:, 0], edges[:, 1])), shape=(nv, nv)).tocsr()
    start = int(np.argmin(np.linalg.norm(V - np.asarray(x0, np.float64)[None], axis=1)))
    dist, pred = dijkstra(graph, directed=False, indices=start, return_predecessors=True)
    best = np.where(np.isfinite(dist), score, -np.inf)
    if not np.isfinite(best).any():
        best = np.where(np.isfinite(dist), D, -np.inf)
    target = int(np.argmax(best))
    path = [target]
    while path[-1] != start:
        path.append(int(pred[path[-1]]))
    idx = np.array(path[::-1])
    pts = V[idx]
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    return CoveragePath(pts, idx, length, target, start, float(D[target]))


@dataclasses.dataclass(frozen=True)
class CoveragePolicy(GlobalPolicy):
    """Ours: receding-horizon paths to the estimated surface's point farthest from every
    contact (see the module docstring).

    Attributes:
        acquisition: ``a(state, x)`` of the short greedy stretches (before a mesh exists, after
            a failed path).
        t_star: fraction of each path travelled before re-planning.
        min_horizon: shortest stretch travelled per plan (m).
        plan_resolution: grid cells per axis of the planning mesh.
        spacing: a plan shorter than this (m) counts as leading nowhere.
        d0: edge-cost offset (m) of :func:`coverage_path`.
        min_samples, tabu_radius, tabu_travel: failed paths, as in
            :class:`~jaxgpis.strategies.GlobalPolicy`.
    """

    d0: float = 0.02
    name: str = "coverage"

    def planning_mesh(self, obs: Observation) -> surface.SurfaceMesh:
        return surface.extract_mesh(
            obs.state, obs.bounds, self.plan_resolution, with_variance=False
        )

    def find_path(self, obs: Observation, mesh: surface.SurfaceMesh, exclude) -> CoveragePath:
        return coverage_path(
            mesh,
            obs.position,
            contact_points(obs.state),
            self.d0,
            exclude=exclude,
            exclude_radius=self.tabu_radius,
        )
