"""Exploration strategies (paper sec. VI): pure functions of the GPIS state (and a mesh).

* :func:`greedy_direction` -- the projected-gradient step of eq. 28;
* :func:`global_path` -- the receding-horizon geodesic of eq. 29 (Dijkstra on the mesh);
* the touch-probing baselines and our ``greedy_global`` live in :mod:`jaxgpis.sim.kinematic`,
  since they are defined by how the probe moves between touches.
"""

from jaxgpis.strategies.global_path import (
    GlobalPath,
    acquisition_values,
    edge_weights,
    global_path,
    mesh_edges,
    truncate_path,
)
from jaxgpis.strategies.greedy import greedy_direction, projected_gradient, tangent_projector

__all__ = [
    "GlobalPath",
    "acquisition_values",
    "edge_weights",
    "global_path",
    "greedy_direction",
    "mesh_edges",
    "projected_gradient",
    "tangent_projector",
    "truncate_path",
]
