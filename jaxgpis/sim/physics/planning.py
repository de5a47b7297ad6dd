"""Host-side policies in the physics loops: any policy of :mod:`jaxgpis.strategies.policies`
(``GlobalPolicy``, ``GreedyGlobal``, ``Greedy``, ...) drives the MJX loop and the C MuJoCo loop.

The loops run in segments of whole 5 Hz ticks. Between segments :class:`PlanDriver` builds an
:class:`~jaxgpis.strategies.policies.Observation` from the run's state (GPIS, estimated surface
point below the tip, travel) and asks the policy for a new plan when the current one is done (all
waypoints reached), has been travelled for ``replan_after`` metres, or made no progress during
the last segment (``stalled``). Inside a segment the plan is a fixed-size
:class:`~jaxgpis.sim.physics.core.PathPlan` (waypoints padded to ``max_waypoints``, plus a
count), followed at every 5 Hz tick by :func:`~jaxgpis.sim.physics.core.path_step`
(``path_reference``); a ``GREEDY`` plan is the inactive PathPlan, i.e. the jitted greedy step.
``TOUCH`` plans (lift off and touch elsewhere) are not supported by the sliding controller.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxgpis.sim.physics.config import RolloutConfig
from jaxgpis.sim.physics.core import PathPlan, Slow
from jaxgpis.strategies.policies import Observation, Plan, PlanKind

__all__ = [
    "Between",
    "PlanDriver",
    "SegmentState",
    "inactive_plan",
    "path_plan",
    "planning_bounds",
    "policy_between",
]


def planning_bounds(scene: Any, margin: float) -> np.ndarray:
    """(2, 3) workspace box of a scene's policies: the object's bounds plus ``margin``, cut 1 cm
    above the table top where the scene has a table. The planning meshes then stop there, so no
    path runs under the object, where the table is (measured on the box: the global strategy's
    first path went round the bottom face; the probe never reached its waypoints and U did not
    fall in 2 m)."""
    b = np.array(scene.shape.bounds(margin), np.float64)
    if int(getattr(scene, "table_geom", -1)) >= 0:
        b[0, 2] = max(b[0, 2], float(scene.shape.bounds(0.0)[0][2]) + 0.01)
    return b


def inactive_plan(max_waypoints: int, dtype: Any) -> PathPlan:
    """The greedy "plan": no waypoints (the 5 Hz tick takes the greedy step)."""
    return PathPlan(
        jnp.asarray(False),
        jnp.zeros((max_waypoints, 3), dtype),
        jnp.zeros((), jnp.int32),
    )


def path_plan(waypoints: np.ndarray, max_waypoints: int, dtype: Any) -> PathPlan:
    """A PATH plan's (K', 3) waypoints as a :class:`PathPlan` of ``max_waypoints`` rows (a longer
    path is subsampled evenly, keeping its last point; padding repeats the last point)."""
    w = np.asarray(waypoints, np.float64).reshape(-1, 3)
    if len(w) == 0:
        return inactive_plan(max_waypoints, dtype)
    if len(w) > max_waypoints:
        idx = np.unique(np.linspace(0, len(w) - 1, max_waypoints).round().astype(int))
        w = w[idx]
    n = len(w)
    pad = np.concatenate([w, np.repeat(w[-1:], max_waypoints - n, axis=0)])
    return PathPlan(jnp.asarray(True), jnp.asarray(pad, dtype), jnp.asarray(n, jnp.int32))


class PlanDriver:
    """Asks a host-side policy for plans between jitted segments (see the module docstring).

    Args:
        policy: a :class:`~jaxgpis.strategies.policies.Policy`.
        bounds: (2, 3) workspace box for the policy's meshes.
        max_waypoints: K of the :class:`PathPlan` arrays (static for the jitted segment).
        dtype: float dtype of the run.
        seed: passed to ``policy.init``.
        stall_distance: a segment that moved the tip less than this [m] counts as stalled.
        min_contacts: the policy is first asked once the GPIS holds this many contact points
            (until then the greedy step): with one contact the surface estimate, and so a
            planning mesh and its tangent planes, is arbitrary (measured: a global path
            planned on one contact pointed 20 degrees into the box face and the probe stood
            still for the whole segment).
    """

    def __init__(
        self,
        policy: Any,
        bounds: np.ndarray,
        max_waypoints: int,
        dtype: Any,
        seed: int = 0,
        stall_distance: float = 1e-3,
        min_contacts: int = 3,
    ):
        self.policy = policy
        self.bounds = np.asarray(bounds, np.float64)
        self.K = int(max_waypoints)
        self.dtype = dtype
        self.pstate = policy.init(seed)
        self.stall_distance = float(stall_distance)
        self.min_contacts = int(min_contacts)
        self.plan: Plan | None = None
        self.travel_at_plan = 0.0
        self.travel_last = 0.0
        self.count = 0
        self.n_plans = 0
        self.n_overrun = 0  # paths given up after 1.5x their length
        self.path_length = 0.0
        self.kinds: list[str] = []

    def update(self, slow: Any, travel: float) -> PathPlan | None:
        """A new :class:`PathPlan` if the policy is to be asked again (the caller then resets
        ``slow.wp_index`` to 0), else None (keep the current one). ``slow`` is the run's
        :class:`~jaxgpis.sim.physics.core.Slow` after a segment, ``travel`` its travel [m]."""
        travel = float(travel)
        stalled = travel - self.travel_last < self.stall_distance
        self.travel_last = travel
        if not bool(slow.contacted):
            return None  # still approaching: nothing to plan on
        if self.plan is None:
            n = int(slow.gp.n)
            if int(np.sum(np.asarray(slow.gp.y)[:n] == 0)) < self.min_contacts:
                return None  # too few contacts for a surface estimate yet: greedy
        plan = self.plan
        due = plan is None or stalled
        if plan is not None:
            under = travel - self.travel_at_plan
            if under >= plan.replan_after:
                due = True
            if plan.kind == PlanKind.PATH and int(slow.wp_index) >= self.count:
                due = True
            if plan.kind == PlanKind.PATH and under > 1.5 * self.path_length + 0.05:
                # travelled well past its length without reaching its end: a waypoint it
                # cannot get to (the probe slides to and fro); the policy is asked again
                due = True
                self.n_overrun += 1
        if not due:
            return None
        obs = Observation(
            state=slow.gp,
            position=np.asarray(slow.query, np.float64),
            travel=travel,
            stalled=bool(stalled and plan is not None),
            bounds=self.bounds,
        )
        plan, self.pstate = self.policy.plan(self.pstate, obs)
        if plan.kind == PlanKind.TOUCH:
            raise ValueError(
                f"policy {getattr(self.policy, 'name', self.policy)!r} asked for a TOUCH plan; "
                "the physics loops only slide (GREEDY and PATH plans)"
            )
        if plan.replan_after is None or not plan.replan_after > 0:
            plan = plan._replace(replan_after=math.inf)
        self.plan = plan
        self.travel_at_plan = travel
        self.n_plans += 1
        self.kinds.append(plan.kind.name)
        pp = (
            path_plan(plan.waypoints, self.K, self.dtype)
            if plan.kind == PlanKind.PATH
            else inactive_plan(self.K, self.dtype)
        )
        self.count = int(pp.count)
        w = (
            np.asarray(plan.waypoints, np.float64).reshape(-1, 3)
            if plan.waypoints is not None
            else np.zeros((0, 3))
        )
        self.path_length = (
            float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum()) if len(w) > 1 else 0.0
        )
        return pp


class SegmentState(NamedTuple):
    """What the host-side function sees after a segment (of either loop).

    Attributes:
        index: the segment just run (0, 1, ...).
        slow: the run's :class:`~jaxgpis.sim.physics.core.Slow` (GPIS in ``slow.gp``).
        travel: tip travel since the first contact [m].
        time: simulated time [s].
        cfg: the config (array leaves) the segment ran with.
        plan: the :class:`~jaxgpis.sim.physics.core.PathPlan` it followed.
    """

    index: int
    slow: Slow
    travel: float
    time: float
    cfg: RolloutConfig
    plan: PathPlan


#: ``between(state: SegmentState) -> None`` (go on unchanged) or ``(slow, cfg, plan, stop)``
#: (the next segment's GP/bookkeeping state, config leaves and plan; ``stop``: end the run).
Between = Callable[[SegmentState], Any]


def policy_between(driver: PlanDriver) -> Between:
    """The :data:`Between` of a host-side policy: re-plan when
    :meth:`~jaxgpis.sim.physics.planning.PlanDriver.update` says so (then the new plan starts at
    its first waypoint)."""

    def between(st: SegmentState):
        new = driver.update(st.slow, st.travel)
        if new is None:
            return None
        return st.slow._replace(wp_index=jnp.zeros((), jnp.int32)), st.cfg, new, False

    return between
