"""MJX runs in jitted segments with host-side decisions in between.

A run of :mod:`~jaxgpis.sim.physics.mjx_loop` is one ``lax.scan`` over its 5 Hz ticks. Here the
same loop (:func:`~jaxgpis.sim.physics.mjx_loop.build_loop`) runs as jitted segments of
``segment_ticks`` ticks (:func:`segment_functions`, compiled once per scene, capacity and segment
length) and :func:`run_segments` calls a host-side function between them, which may change the
:class:`~jaxgpis.sim.physics.core.PathPlan` the next segment follows, the numeric leaves of the
config (e.g. ``n_desired``: same compiled program) or stop the run.

The host-side function is a :data:`~jaxgpis.sim.physics.planning.Between` (shared with the C
MuJoCo loop, ``rollout_c(..., between=...)``). Two users:

* :func:`policy_rollout`: any policy of :mod:`jaxgpis.strategies.policies` re-plans between
  segments (:class:`~jaxgpis.sim.physics.planning.PlanDriver`; ``rollout(..., policy=...)``);
* :mod:`~jaxgpis.sim.physics.normal_steps`: normal finding with a sequence of desired normals.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp

from jaxgpis.sim.physics.config import RolloutConfig
from jaxgpis.sim.physics.core import PathPlan
from jaxgpis.sim.physics.mjx_loop import SlowCarry, build_loop, compiler_options, finish, prepare
from jaxgpis.sim.physics.planning import (
    Between,
    PlanDriver,
    SegmentState,
    inactive_plan,
    planning_bounds,
    policy_between,
)
from jaxgpis.sim.physics.result import RolloutResult

if TYPE_CHECKING:  # pragma: no cover
    from jaxgpis.sim.physics.scene import Scene

__all__ = [
    "Between",
    "SegmentState",
    "policy_between",
    "policy_rollout",
    "run_segments",
    "segment_functions",
]


def _init_one(m, d0, cfg, key, *, scene: Scene, capacity: int) -> SlowCarry:
    cfg = cfg.as_arrays(d0.qpos.dtype)
    return build_loop(m, cfg, scene, capacity).init(d0, key)


def _segment(
    m, carry: SlowCarry, cfg, plan: PathPlan, j0, *, scene: Scene, capacity: int, n_ticks: int
):
    cfg = cfg.as_arrays(carry.travel.dtype)
    loop = build_loop(m, cfg, scene, capacity)
    js = j0 + jnp.arange(n_ticks)
    return jax.lax.scan(lambda c, j: loop.step(c, j, plan), carry, js)


@functools.lru_cache(maxsize=32)
def segment_functions(scene: Scene, capacity: int, n_ticks: int) -> tuple[Any, Any]:
    """(jitted ``init(m, d0, cfg, key) -> SlowCarry``, jitted ``segment(m, carry, cfg, plan,
    j0) -> (carry, (SlowRecord, IKRecord))`` over ``n_ticks`` 5 Hz ticks from tick ``j0``),
    cached per scene, GPIS capacity and segment length."""
    init = functools.partial(_init_one, scene=scene, capacity=capacity)
    seg = functools.partial(_segment, scene=scene, capacity=capacity, n_ticks=n_ticks)
    opts = compiler_options(scene)
    return jax.jit(init, compiler_options=opts), jax.jit(seg, compiler_options=opts)


def run_segments(
    scene: Scene,
    config: RolloutConfig,
    key: jax.Array,
    between: Between,
    *,
    segment_ticks: int = 5,
    max_waypoints: int = 128,
) -> RolloutResult:
    """One MJX run in segments of ``segment_ticks`` 5 Hz ticks, calling ``between`` after each
    segment of a run that has not diverged. The duration is rounded up to whole segments; a
    ``stop`` ends the run early (the result then covers the segments run).

    Args:
        scene: a probe or arm scene.
        config: :class:`~jaxgpis.sim.physics.config.RolloutConfig` (scalar leaves).
        key: the run's key.
        between: see :data:`Between`; a returned ``cfg`` must keep the dtypes (a changed static
            field, e.g. ``acquisition``, compiles the segment program once more).
        segment_ticks: 5 Hz ticks per segment.
        max_waypoints: rows of the (initially inactive) ``PathPlan``.
    """
    d0, n_slow, cap, dtype, config = prepare(scene, config, segment_ticks)
    cfg = config.as_arrays(dtype)
    init, seg = segment_functions(scene, cap, segment_ticks)
    m = scene.mjx_model
    carry = init(m, d0, cfg, key)
    plan = inactive_plan(max_waypoints, dtype)
    outs, recs = [], []
    for s in range(n_slow // segment_ticks):
        carry, (out, rec) = seg(m, carry, cfg, plan, jnp.asarray(s * segment_ticks, jnp.int32))
        outs.append(out), recs.append(rec)
        if bool(carry.diverged):
            continue
        st = SegmentState(
            s, carry.slow, float(carry.travel), float(carry.physics.data.time), cfg, plan
        )
        new = between(st)
        if new is not None:
            slow, cfg, plan, stop = new
            carry = carry._replace(slow=slow)
            if stop:
                break
    cat = lambda xs: jax.tree.map(lambda *a: jnp.concatenate(a), *xs)
    h = float(scene.mj_model.opt.timestep)
    return finish(carry, cat(outs), cat(recs), cfg, h)


def policy_rollout(
    scene: Scene,
    config: RolloutConfig,
    key: jax.Array,
    policy: Any,
    segment_ticks: int,
    max_waypoints: int,
    bounds_margin: float,
) -> tuple[RolloutResult, PlanDriver]:
    """``rollout(..., policy=policy)``: the policy re-plans between segments
    (:class:`~jaxgpis.sim.physics.planning.PlanDriver`). Returns (result, driver)."""
    dtype = jnp.result_type(float)
    driver = PlanDriver(policy, planning_bounds(scene, bounds_margin), max_waypoints, dtype)
    between = policy_between(driver)

    res = run_segments(
        scene, config, key, between, segment_ticks=segment_ticks, max_waypoints=max_waypoints
    )
    return res, driver
