"""Strategies as policies: what the probe does next, given the model and where the probe is.

A policy is a small object with two methods, in the style of optax's init/update pairs::

    pstate = policy.init(seed)
    plan, pstate = policy.plan(pstate, obs)          # obs: Observation

The :class:`Observation` is what a robot knows: the GPIS state, the probe position, the travel so
far, whether the last plan moved the probe at all, and the workspace bounds (for host-side
planners that mesh the current estimate). The :class:`Plan` says what to do next:

* ``GREEDY`` -- slide along the eq.-28 direction of ``acquisition`` (a pure jittable function,
  :func:`greedy_reference`, evaluated by the simulator at every sample);
* ``PATH`` -- slide along ``waypoints`` (each projected into the estimated tangent plane,
  :func:`path_reference`);
* ``TOUCH`` -- lift off, move, and touch down at ``target`` along ``-normal`` (touch probing);
  ``target=None`` asks the world for a uniformly random point of the object's surface (the
  random-probing baseline is defined by that oracle, as in the paper's comparison).

Each plan runs until it is done (all waypoints reached, the touch made) or until the probe has
travelled ``replan_after`` metres under it; then the simulator asks the policy again. The
simulators own only the world (true shape, contact, travel, sensing): any simulator that can
execute these three kinds of plan drives any policy. Metrics never enter here, so where a run
is observed cannot change where it goes.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis import gpis, surface
from jaxgpis.acquisition import Acquisition, variance
from jaxgpis.gpis import GPISState
from jaxgpis.numerics import safe_norm, tangent_projector
from jaxgpis.strategies.global_path import global_path, truncate_path
from jaxgpis.strategies.greedy import greedy_direction

__all__ = [
    "ActiveProbe",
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
]


class PlanKind(enum.IntEnum):
    """What a :class:`Plan` asks the simulator to do."""

    GREEDY = 0
    PATH = 1
    TOUCH = 2


class Plan(NamedTuple):
    """The next reference of a policy (host-side; numpy arrays).

    Attributes:
        kind: a :class:`PlanKind`.
        acquisition: ``a(state, x)`` for ``GREEDY`` (eq. 28); None otherwise.
        waypoints: ``(K, 3)`` path points for ``PATH``; None otherwise.
        target: ``(3,)`` touch point for ``TOUCH`` (None: a random surface point).
        normal: ``(3,)`` outward normal of the touch approach (None: the true normal there).
        replan_after: ask the policy again after this much travel (m) under the plan (``inf``:
            only when the plan is done).
    """

    kind: PlanKind
    acquisition: Acquisition | None = None
    waypoints: np.ndarray | None = None
    target: np.ndarray | None = None
    normal: np.ndarray | None = None
    replan_after: float = math.inf

    @classmethod
    def greedy(cls, acquisition: Acquisition, replan_after: float = math.inf) -> Plan:
        return cls(PlanKind.GREEDY, acquisition=acquisition, replan_after=replan_after)

    @classmethod
    def path(cls, waypoints, replan_after: float = math.inf) -> Plan:
        pts = np.asarray(waypoints, np.float64).reshape(-1, 3)
        return cls(PlanKind.PATH, waypoints=pts, replan_after=replan_after)

    @classmethod
    def touch(cls, target=None, normal=None) -> Plan:
        t = None if target is None else np.asarray(target, np.float64).reshape(3)
        n = None if normal is None else np.asarray(normal, np.float64).reshape(3)
        return cls(PlanKind.TOUCH, target=t, normal=n)


class Observation(NamedTuple):
    """What the policy may look at.

    Attributes:
        state: the GPIS state.
        position: ``(3,)`` probe position.
        travel: travel so far (m).
        stalled: True when the previous plan did not move the probe.
        bounds: ``(2, 3)`` workspace box (for meshing the estimate).
        skipped: waypoints of the previous plan (a ``PATH``) that were skipped because the
            probe could not move towards them (0 for other plans, or a simulator that does not
            tell).
    """

    state: GPISState
    position: np.ndarray
    travel: float
    stalled: bool
    bounds: np.ndarray
    skipped: int = 0


class Policy(Protocol):
    """The policy interface (see the module docstring)."""

    name: str

    def init(self, seed: int) -> Any: ...

    def plan(self, pstate: Any, obs: Observation) -> tuple[Plan, Any]: ...


# ---------------------------------------------------------------------------------------------
# jittable references: the per-sample direction of a plan (shared by every simulator)


def greedy_reference(
    state: GPISState, p: jax.Array, prev: jax.Array, acquisition: Acquisition, alpha
) -> jax.Array:
    """Unit tangent direction of the greedy step (eq. 28) at ``p``.

    Where the projected gradient vanishes the previous direction ``prev`` is followed, and where
    that vanishes too (the first contact) any tangent of the estimated surface: the axis least
    aligned with the normal, projected (eq. 15). Pure and jittable.
    """
    d = greedy_direction(state, p, acquisition, alpha, fallback=prev)
    n = gpis.normal_or_zero(state, p)
    axis = jnp.eye(3, dtype=p.dtype)[jnp.argmin(jnp.abs(n))]
    d = jnp.where(safe_norm(d) > 0, d, tangent_projector(n) @ axis)
    return d / jnp.maximum(jnp.linalg.norm(d), 1e-12)


def path_reference(
    state: GPISState, p: jax.Array, waypoint: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """``(d, dist)``: unit direction towards ``waypoint`` in the estimated tangent plane at ``p``
    (eq. 15) and the tangential distance to it. Pure and jittable."""
    n = gpis.normal_or_zero(state, p)
    delta = tangent_projector(n) @ (waypoint - p)
    dist = jnp.linalg.norm(delta)
    return delta / jnp.maximum(dist, 1e-12), dist


# ---------------------------------------------------------------------------------------------
# the policies


def _mesh(obs: Observation, resolution: int) -> surface.SurfaceMesh:
    return surface.planning_mesh(obs.state, obs.bounds, resolution)


@dataclasses.dataclass(frozen=True)
class Greedy:
    """The paper's greedy strategy (eq. 28): slide along the projected acquisition gradient.

    When a plan stalls (a local maximum where the gradient vanishes), the policy re-targets once
    along the global path (eq. 29) to the vertex of largest acquisition, then slides greedily
    again.

    Attributes:
        acquisition: ``a(state, x)`` (the variance, eq. 9, by default).
        plan_resolution: grid cells per axis of the mesh for the stall re-target.
    """

    acquisition: Acquisition = variance
    plan_resolution: int = 32
    name: str = "greedy"

    def init(self, seed: int) -> None:
        return None

    def plan(self, pstate, obs: Observation) -> tuple[Plan, None]:
        if obs.stalled:
            mesh = _mesh(obs, self.plan_resolution)
            if not mesh.is_empty:
                path = global_path(obs.state, obs.position, mesh, self.acquisition)
                return Plan.path(path.points), None
        return Plan.greedy(self.acquisition), None


class GlobalMemory(NamedTuple):
    """The state of :class:`GlobalPolicy`: what it remembers between plans.

    Attributes:
        n: data rows of the model when the last path was planned (-1: none planned yet).
        target: ``(3,)`` target of the last path, or None.
        tabu: targets that a path failed to reach, each ``(x, y, z, travel)`` (travel when it
            failed); they are not chosen again for ``tabu_travel`` metres.
        end: ``(3,)`` last waypoint of the last path (where it should have left the probe), or
            None.
        normal: ``(3,)`` estimated normal at ``target`` (the approach of a re-touch), or None.
        touched: targets touched after a path missed them, each ``(x, y, z, travel)``; a
            target within ``tabu_radius`` of one that is missed again is not touched again but
            becomes tabu (for ``tabu_travel`` metres, as the touched ones are remembered).
    """

    n: int = -1
    target: np.ndarray | None = None
    tabu: tuple = ()
    end: np.ndarray | None = None
    normal: np.ndarray | None = None
    touched: tuple = ()

    def update(self, obs: Observation, min_samples: int, tabu_travel: float):
        """``(failed, tabu)`` at a new plan: whether the last path failed (it added fewer
        than ``min_samples`` rows) and the tabu targets still in force (the failed one
        added)."""
        n = int(obs.state.n)
        tabu = GlobalMemory.recent(self.tabu, obs.travel, tabu_travel)
        failed = self.target is not None and n - self.n < min_samples
        if failed:
            tabu = (*tabu, (*np.asarray(self.target, float), obs.travel))
        return failed, tabu

    @staticmethod
    def recent(entries: tuple, travel: float, horizon: float) -> tuple:
        """The ``(x, y, z, travel)`` entries made less than ``horizon`` metres before
        ``travel``."""
        return tuple(t for t in entries if travel - t[3] < horizon)

    @staticmethod
    def points(tabu: tuple) -> np.ndarray:
        """``(k, 3)`` positions of tabu (or touched) targets."""
        return np.array([t[:3] for t in tabu], np.float64).reshape(-1, 3)


@dataclasses.dataclass(frozen=True)
class GlobalPolicy:
    """The paper's global strategy (eq. 29): Dijkstra on the current mesh, receding horizon.

    Each plan is the first ``t_star`` of the geodesic (at least ``min_horizon`` m); the policy
    re-plans when it has been travelled. Before a mesh exists (nothing on the planning grid yet),
    or when a plan led nowhere, it slides greedily for ``min_horizon``.

    A path whose execution added fewer than ``min_samples`` data rows failed: its target lies on
    a part of the estimated surface the probe cannot slide to (typically a bulge of the estimate
    over an edge, in free space: every step towards it leaves the object and is projected back).
    Re-planning on an unchanged model would give the same path again, for ever, so the target is
    remembered (:class:`GlobalMemory`) and vertices within ``tabu_radius`` of it are not targets
    again for ``tabu_travel`` metres; the policy slides greedily once before re-planning.

    With ``touch_missed > 0`` (strategy ``"global_touch"``), a path that ended more than
    ``touch_missed`` from its last waypoint after skipping waypoints it could not move towards
    -- each step towards a waypoint over a part of the estimate that bulges above the object
    lifted off, fell back onto the object beside it and skipped the waypoint (the lid inside a
    can's raised rim) -- is followed by a touch, once the model has a fitted prior mean: the
    probe lifts off and touches down at the path's target along its estimated normal, where
    the world's touch costs its lift-off (the simulator's ``lift_cost``) plus the straight
    move. A target missed again after its touch becomes tabu. The paper's strategy never
    touches.

    Attributes:
        acquisition: ``a(state, x)``.
        t_star: fraction of each path travelled before re-planning.
        min_horizon: shortest stretch travelled per plan (m).
        plan_resolution: grid cells per axis of the planning mesh.
        spacing: a plan shorter than this (m) counts as leading nowhere.
        min_samples: a path that added fewer rows than this failed.
        tabu_radius: radius (m) around a failed target excluded from targets.
        tabu_travel: travel (m) after which a failed target may be chosen again.
        touch_missed: touch a path's target when the path ended farther than this (m) from
            its last waypoint; 0: never (the paper's strategy).
        touch_min_skipped: ... and at least this many of its waypoints were skipped because
            the probe could not move towards them (``Observation.skipped``).
        touch_after_prior: ... and only once the model has a fitted prior mean
            (``state.prior`` with a non-zero shape weight): before it, the estimate bulges
            beyond the object everywhere and a missed path says little about its target
            (measured on the box: touches then cost the coverage of the first metres).
    """

    acquisition: Acquisition = variance
    t_star: float = 0.5
    min_horizon: float = 0.05
    plan_resolution: int = 32
    spacing: float = 0.01
    min_samples: int = 2
    tabu_radius: float = 0.1
    tabu_travel: float = 1.0
    touch_missed: float = 0.0
    touch_min_skipped: int = 1
    touch_after_prior: bool = True
    name: str = "global"

    def init(self, seed: int) -> GlobalMemory:
        return GlobalMemory()

    def planning_mesh(self, obs: Observation) -> surface.SurfaceMesh:
        """The mesh a plan is found on (:func:`jaxgpis.surface.planning_mesh`)."""
        return _mesh(obs, self.plan_resolution)

    def find_path(self, obs: Observation, mesh: surface.SurfaceMesh, exclude):
        """The path to the next target on ``mesh`` (eq. 29), avoiding the ``exclude`` points
        (failed targets) within ``tabu_radius``; subclasses change the target rule here."""
        return global_path(
            obs.state,
            obs.position,
            mesh,
            self.acquisition,
            exclude=exclude,
            exclude_radius=self.tabu_radius,
        )

    def plan(self, pstate: GlobalMemory | None, obs: Observation) -> tuple[Plan, GlobalMemory]:
        mem = GlobalMemory() if pstate is None else pstate
        n = int(obs.state.n)
        failed, tabu = mem.update(obs, self.min_samples, self.tabu_travel)
        touched = GlobalMemory.recent(mem.touched, obs.travel, self.tabu_travel)
        greedy = Plan.greedy(self.acquisition, replan_after=self.min_horizon)
        no_path = GlobalMemory(n, None, tabu, touched=touched)  # after a plan that is not one
        if obs.stalled or failed:
            return greedy, no_path
        if self._missed(mem, obs):
            target = np.asarray(mem.target, float)
            near = GlobalMemory.points(touched) - target
            if len(near) and float(np.min(np.linalg.norm(near, axis=1))) < self.tabu_radius:
                # touched there already, and still no path leads there (the estimate bulges
                # beyond the object, where a touch lands beside it): give it up for
                # tabu_travel, as a failed path's target
                return greedy, no_path._replace(tabu=(*tabu, (*target, obs.travel)))
            touched = (*touched, (*target, obs.travel))
            return Plan.touch(target, mem.normal), no_path._replace(touched=touched)
        mesh = self.planning_mesh(obs)
        if mesh.is_empty:
            return greedy, no_path
        path = self.find_path(obs, mesh, GlobalMemory.points(tabu))
        pts = truncate_path(path.points, self.t_star, self.min_horizon)
        if len(pts) < 2 and path.length < self.spacing:
            pts = path.points
        k = path.target
        end = np.asarray(pts[-1], float)
        memory = GlobalMemory(n, mesh.vertices[k], tabu, end, mesh.normals[k], touched)
        return Plan.path(pts), memory

    def _missed(self, mem: GlobalMemory, obs: Observation) -> bool:
        """Whether the last path is one to follow with a touch at its target (``touch_missed``,
        ``touch_min_skipped``, ``touch_after_prior``)."""
        if self.touch_missed <= 0 or mem.target is None or mem.end is None:
            return False
        if obs.skipped < self.touch_min_skipped:
            return False
        prior = obs.state.prior
        shaped = prior is not None and float(getattr(prior, "weight", 1.0)) != 0.0
        if self.touch_after_prior and not shaped:
            return False
        missed = float(np.linalg.norm(np.asarray(obs.position, float) - mem.end))
        return missed > self.touch_missed


@dataclasses.dataclass(frozen=True)
class GreedyGlobal:
    """Ours: greedy sliding that re-targets the global variance maximum along a Dijkstra path
    whenever the local variance has dropped well below it (``V(p) < retarget_ratio * max V``),
    checked every ``retarget_distance`` metres, so local detail is not bought at the price of
    coverage.

    Attributes:
        acquisition: ``a(state, x)``.
        retarget_ratio: re-target when ``V(probe) < ratio * max vertex variance``.
        retarget_distance: greedy travel (m) between two re-target checks.
        plan_resolution: grid cells per axis of the planning mesh.
    """

    acquisition: Acquisition = variance
    retarget_ratio: float = 0.5
    retarget_distance: float = 0.25
    plan_resolution: int = 32
    name: str = "greedy_global"

    def init(self, seed: int) -> bool:
        return False  # whether the last plan was a greedy stretch

    def plan(self, after_greedy: bool, obs: Observation) -> tuple[Plan, bool]:
        greedy = Plan.greedy(self.acquisition, replan_after=self.retarget_distance)
        if not (after_greedy or obs.stalled):
            return greedy, True
        mesh = _mesh(obs, self.plan_resolution)
        if mesh.is_empty:
            return greedy, True
        x = jnp.asarray(obs.position, obs.state.dtype)
        v_here = float(gpis.variance(obs.state, x))
        if obs.stalled or v_here < self.retarget_ratio * float(mesh.variance.max()):
            path = global_path(obs.state, obs.position, mesh, self.acquisition)
            return Plan.path(path.points), False
        return greedy, True


@dataclasses.dataclass(frozen=True)
class RandomProbe:
    """Touch-probing baseline: touch a uniformly random point of the object's surface each time
    (the world draws it), approaching along the true normal."""

    name: str = "random_probe"

    def init(self, seed: int) -> None:
        return None

    def plan(self, pstate, obs: Observation) -> tuple[Plan, None]:
        return Plan.touch(), None


@dataclasses.dataclass(frozen=True)
class ActiveProbe:
    """Touch-probing baseline: touch the mesh vertex of largest variance, approaching along its
    estimated normal (a random surface point while there is no mesh yet).

    Attributes:
        plan_resolution: grid cells per axis of the planning mesh.
    """

    plan_resolution: int = 32
    name: str = "active_probe"

    def init(self, seed: int) -> None:
        return None

    def plan(self, pstate, obs: Observation) -> tuple[Plan, None]:
        mesh = _mesh(obs, self.plan_resolution)
        if mesh.is_empty:
            return Plan.touch(), None
        k = int(np.argmax(mesh.variance))
        return Plan.touch(mesh.vertices[k], mesh.normals[k]), None
