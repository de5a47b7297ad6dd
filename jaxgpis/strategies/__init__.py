"""Exploration strategies (paper sec. VI): pure functions of the GPIS state (and a mesh).

* :func:`greedy_direction` -- the projected-gradient step of eq. 28 (:func:`add_and_greedy`: an
  update and the step from the new contact in one pass over the factor);
* :func:`global_path` -- the receding-horizon geodesic of eq. 29 (Dijkstra on the mesh);
* :mod:`jaxgpis.strategies.policies` -- every strategy as a policy (Observation -> Plan):
  ``Greedy``, ``GlobalPolicy``, ``GreedyGlobal`` (ours), and the touch-probing baselines
  ``RandomProbe`` and ``ActiveProbe``; any simulator that executes GREEDY / PATH / TOUCH plans
  drives any of them.
"""

from jaxgpis.strategies.coverage import CoveragePolicy, contact_points, coverage_path
from jaxgpis.strategies.global_path import (
    GlobalPath,
    acquisition_values,
    edge_weights,
    global_path,
    mesh_edges,
    truncate_path,
)
from jaxgpis.strategies.greedy import (
    add_and_greedy,
    greedy_direction,
    projected_gradient,
    tangent_projector,
)
from jaxgpis.strategies.policies import (
    ActiveProbe,
    GlobalMemory,
    GlobalPolicy,
    Greedy,
    GreedyGlobal,
    Observation,
    Plan,
    PlanKind,
    Policy,
    RandomProbe,
    greedy_reference,
    path_reference,
)

__all__ = [
    "ActiveProbe",
    "CoveragePolicy",
    "GlobalMemory",
    "GlobalPolicy",
    "Greedy",
    "GreedyGlobal",
    "Observation",
    "Plan",
    "PlanKind",
    "Policy",
    "RandomProbe",
    "greedy_reference",
    "path_reference",
    "GlobalPath",
    "acquisition_values",
    "add_and_greedy",
    "contact_points",
    "coverage_path",
    "edge_weights",
    "global_path",
    "greedy_direction",
    "mesh_edges",
    "projected_gradient",
    "tangent_projector",
    "truncate_path",
]
