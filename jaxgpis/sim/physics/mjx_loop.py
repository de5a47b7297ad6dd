"""Physics exploration runs in MJX: the paper's sliding controller, GPIS and greedy strategy in one
jitted ``lax.scan``, batched over configurations with ``vmap`` (paper sec. V, VII).

One run is three nested scans: a 5 Hz scan (sensing, ``jaxgpis.add``, greedy direction, eq. 28)
over a 100 Hz scan (``control.sliding_ik``) over 10 physics steps (``control.sliding_pd`` at the
scene timestep, then ``mjx.step``). Sensing follows the paper's robot: contact when the tip force
exceeds ``contact_threshold`` (1 N); the contact point is the tip centre minus the tip radius
along the contact normal (``c = 0``); out of contact the tip centre is free space (``c = 1``) if it
is farther than ``free_margin`` from the last contact. Before the first contact the normal-velocity
task drives the probe along ``start_direction`` at ``v_approach``; exploration takes over from the
first recorded contact. A run whose state becomes non-finite is frozen and flagged ``diverged``;
one that never touches anything reports ``no_contact``.

Robots: the probe (``make_scene(shape)``) and the 7-joint arm (``make_scene(shape, "arm")``, the
paper's robot experiment: joint-limit and tool-down tasks, see :mod:`jaxgpis.sim.physics.arm`;
configure it with :func:`jaxgpis.sim.physics.config.arm_config`). On CPU the arm's program is
compiled with :data:`ARM_CPU_COMPILER_OPTIONS` (XLA:CPU's legacy fusion emitters): with the
default (new MLIR) emitters, ``mjx.step`` of the 8-deep kinematic tree inside a loop nested in
another loop runs ~100x slower (21 env-steps/s instead of ~6,600 for one run; turning fusion off
altogether, the earlier workaround, gives ~270).

Example::

    scene = make_scene(Box(size=(0.2, 0.2, 0.2)), probe_start=(0.16, 0, 0))
    cfg = RolloutConfig(duration=2.0)
    res = rollout(scene, cfg, jax.random.key(0))
    batch = batch_rollout(scene, stack_configs([cfg, cfg2]), jax.random.split(key, 2))

The loop's pieces are :mod:`~jaxgpis.sim.physics.core` (controller, sensing, GP update), its
carries the NamedTuples :class:`PhysicsCarry`, :class:`IKCarry`, :class:`SlowCarry` and its
per-tick records :class:`IKRecord`, :class:`SlowRecord`. The C MuJoCo loop with the same
controller is :func:`jaxgpis.sim.physics.c_loop.rollout_c`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis.control import LimitForceState, limit_force_init
from jaxgpis.sim.physics.config import IK_EVERY, SLOW_EVERY, RolloutConfig
from jaxgpis.sim.physics.core import (
    PathPlan,
    Slow,
    check_scene,
    filter_force,
    ik_refs,
    pd,
    robot_of,
    slow_init,
    slow_tick,
)
from jaxgpis.sim.physics.result import (
    DIVERGED,
    DIVERGED_FORCE,
    DIVERGED_PENETRATION,
    OK,
    ContactStats,
    RolloutResult,
    add_metrics,
    final_status,
    stats_init,
    stats_update,
)
from jaxgpis.sim.physics.scene import DEEP_CHAIN_COMPILER_OPTIONS
from jaxgpis.sim.physics.sensing import tip_contact_mjx

if TYPE_CHECKING:  # pragma: no cover
    from mujoco import mjx

    from jaxgpis.sim.physics.scene import Scene

__all__ = [
    "ARM_CPU_COMPILER_OPTIONS",
    "ContactStats",
    "IKCarry",
    "IKRecord",
    "Loop",
    "PhysicsCarry",
    "SlowCarry",
    "SlowRecord",
    "batch_rollout",
    "bounds_reason",
    "build_loop",
    "chunked_vmap",
    "compiler_options",
    "finish",
    "prepare",
    "rollout",
    "rollout_fn",
    "stats_init",
    "stats_update",
]


class PhysicsCarry(NamedTuple):
    """State of the 1 kHz loop (physics + PD + force sensor)."""

    data: mjx.Data
    limit_force: LimitForceState  # eq. 23's integrator
    force: jax.Array  # (3,) filtered tip force
    stats: ContactStats
    normal: jax.Array  # (3,) last sensed contact normal (zeros before the first contact)


class IKCarry(NamedTuple):
    """State of the 100 Hz loop."""

    physics: PhysicsCarry
    travel: jax.Array  # () tip path length since the first recorded contact [m]


class SlowCarry(NamedTuple):
    """State of the 5 Hz loop."""

    physics: PhysicsCarry
    travel: jax.Array  # () as in IKCarry
    slow: Slow  # GP and exploration bookkeeping
    diverged: jax.Array  # () bool: the state left physical bounds (the run is frozen since)
    reason: jax.Array  # () int32: OK, or the DIVERGED* status saying why


class IKRecord(NamedTuple):
    """What a 100 Hz tick records (at its end)."""

    tip: jax.Array  # (3,) tip centre
    force: jax.Array  # () filtered force norm [N]
    in_contact: jax.Array  # () bool, force > threshold
    q: jax.Array  # (n,) joint positions


class SlowRecord(NamedTuple):
    """What a 5 Hz tick records (after its sensing)."""

    t: jax.Array  # () time [s]
    travel: jax.Array  # () path length so far [m]
    n_points: jax.Array  # () GPIS data points
    sensed: jax.Array  # () bool, contact sensed
    query: jax.Array  # (3,) point the strategy's step was computed at
    target: jax.Array  # (3,) query + step (eq. 28)


class Loop(NamedTuple):
    """The closures of one run's loop (built inside a jitted function, :func:`build_loop`)."""

    init: Any  # (d0, key) -> SlowCarry
    step: Any  # (SlowCarry, j, plan) -> (SlowCarry, (SlowRecord, IKRecord))


def build_loop(m: mjx.Model, cfg: RolloutConfig, scene: Scene, capacity: int) -> Loop:
    """The loop of one run: ``init(d0, key) -> SlowCarry`` and ``step(carry, j, plan) ->
    (carry, (SlowRecord, IKRecord records))``, one 5 Hz tick (``plan``: None for greedy, or a
    :class:`~jaxgpis.sim.physics.core.PathPlan`). Call inside a jitted function with ``cfg``
    of array leaves (``RolloutConfig.as_arrays``)."""
    from mujoco import mjx

    if cfg.approach_box is None:  # not resolved (a raw rollout_fn call): the scene's default
        box = jnp.asarray(scene.shape.bounds(0.0), cfg.alpha.dtype)
        cfg = dataclasses.replace(cfg, approach_box=box)
    qa, da = np.asarray(scene.qpos_adr), np.asarray(scene.dof_adr)
    act = np.asarray(scene.actuator_ids)
    h = float(scene.mj_model.opt.timestep)
    robot = robot_of(scene)
    thr = cfg.contact_threshold

    def init(d0: mjx.Data, key: jax.Array) -> SlowCarry:
        dtype = d0.qpos.dtype
        slow, offset = slow_init(cfg, key, capacity, dtype)
        # a non-finite start (e.g. a NaN jitter) freezes the run at the home pose, flagged
        ok0 = jnp.all(jnp.isfinite(offset))
        offset = jnp.where(ok0, offset, 0.0)
        d = d0.replace(qpos=d0.qpos.at[qa].add(robot.task_to_joint(d0.qpos[qa], offset)))
        slow = slow._replace(origin=robot.pos(d.qpos[qa]))
        z3 = jnp.zeros(3, dtype)
        c0 = PhysicsCarry(d, limit_force_init(dtype), z3, stats_init(dtype), z3)
        reason = jnp.where(ok0, OK, DIVERGED).astype(jnp.int32)
        return SlowCarry(c0, jnp.zeros((), dtype), slow, ~ok0, reason)

    def physics(c: PhysicsCarry, qs, qds, n) -> PhysicsCarry:
        d = c.data
        u, lf = pd(d.qpos[qa], d.qvel[da], qs, qds, n, c.limit_force, c.force, cfg, h, robot)
        d = mjx.step(m, d.replace(ctrl=d.ctrl.at[act].set(u)))
        raw, cn, pen = tip_contact_mjx(scene, m, d)
        force = filter_force(c.force, raw, cfg, h)
        st = stats_update(c.stats, jnp.linalg.norm(force), pen, thr, d.time, cfg.impact_window)
        normal = jnp.where(jnp.linalg.norm(cn) > 0.5, cn, c.normal)
        return PhysicsCarry(d, lf, force, st, normal)

    def ik_tick(carry: IKCarry, k: jax.Array, slow: Slow) -> tuple[IKCarry, IKRecord]:
        d = carry.physics.data
        kick = jnp.where(k == cfg.kick_tick, 1.0, 0.0) * cfg.kick_velocity
        d = d.replace(qvel=d.qvel.at[da].add(robot.task_to_joint(d.qpos[qa], kick)))
        x0 = robot.pos(d.qpos[qa])
        qs, qds, n = ik_refs(
            slow, cfg, d.qpos[qa], robot, carry.physics.force, carry.physics.normal
        )
        c = carry.physics._replace(data=d)
        c = jax.lax.fori_loop(0, IK_EVERY, lambda _, c: physics(c, qs, qds, n), c)
        q1 = c.data.qpos[qa]
        x1 = robot.pos(q1)
        travel = carry.travel + jnp.where(slow.contacted, jnp.linalg.norm(x1 - x0), 0.0)
        fn = jnp.linalg.norm(c.force)
        return IKCarry(c, travel), IKRecord(x1, fn, fn > thr, q1)

    def step(
        carry: SlowCarry, j: jax.Array, plan: PathPlan | None
    ) -> tuple[SlowCarry, tuple[SlowRecord, IKRecord]]:
        c = carry.physics
        d = c.data
        _, cn, _ = tip_contact_mjx(scene, m, d)
        tip0 = robot.pos(d.qpos[qa])
        slow2, sensed = slow_tick(carry.slow, cfg, tip0, c.force, cn, scene.tip_radius, plan)
        ks = j * SLOW_EVERY + jnp.arange(SLOW_EVERY)
        ik0 = IKCarry(c, carry.travel)
        ik, rec = jax.lax.scan(lambda cc, k: ik_tick(cc, k, slow2), ik0, ks)
        reason = bounds_reason(ik.physics, cfg)
        bad = carry.diverged | (reason != OK)
        reason = jnp.where(carry.diverged, carry.reason, reason)
        # a diverged run keeps its last good state (and records it)
        new = (ik.physics, ik.travel, slow2)
        old = (c, carry.travel, carry.slow)
        kept = jax.tree.map(lambda a, b: jnp.where(bad, b, a), new, old)
        rec = IKRecord(
            tip=jnp.where(bad, tip0, rec.tip),
            force=jnp.where(bad, jnp.linalg.norm(c.force), rec.force),
            in_contact=jnp.where(bad, jnp.linalg.norm(c.force) > thr, rec.in_contact),
            q=jnp.where(bad, d.qpos[qa], rec.q),
        )
        ks_ = kept[2]  # the GP update of a tick that went bad is dropped too
        out = SlowRecord(
            d.time, carry.travel, ks_.gp.n, sensed & ~bad, ks_.query, ks_.query + ks_.direction
        )
        return SlowCarry(*kept, bad, reason), (out, rec)

    return Loop(init, step)


def bounds_reason(c: PhysicsCarry, cfg: RolloutConfig) -> jax.Array:
    """() int32 status after a 5 Hz tick's physics: OK, or why the state left physical bounds
    (non-finite state, penetration beyond ``max_penetration``, filtered force beyond
    ``force_bound * f_max``; checked in that order)."""
    d = c.data
    finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
    finite = finite & jnp.isfinite(c.limit_force.integral) & jnp.all(jnp.isfinite(c.force))
    pen = c.stats.pen > cfg.max_penetration
    force = c.stats.f_peak > cfg.force_bound * cfg.controller.f_max
    r = jnp.where(force, DIVERGED_FORCE, OK)
    r = jnp.where(pen, DIVERGED_PENETRATION, r)
    return jnp.where(finite, r, DIVERGED).astype(jnp.int32)


def _run_one(
    m: mjx.Model,
    d0: mjx.Data,
    cfg: RolloutConfig,
    key: jax.Array,
    *,
    scene: Scene,
    n_slow: int,
    capacity: int,
) -> RolloutResult:
    cfg = cfg.as_arrays(d0.qpos.dtype)
    loop = build_loop(m, cfg, scene, capacity)
    carry0 = loop.init(d0, key)
    step = lambda c, j: loop.step(c, j, None)
    last, (outs, recs) = jax.lax.scan(step, carry0, jnp.arange(n_slow))
    return finish(last, outs, recs, cfg, float(scene.mj_model.opt.timestep))


def finish(
    last: SlowCarry, outs: SlowRecord, recs: IKRecord, cfg: RolloutConfig, timestep: float
) -> RolloutResult:
    """The result from the final carry and the (n_slow,) / (n_slow, SLOW_EVERY) records (the
    status by :func:`~jaxgpis.sim.physics.result.final_status`)."""
    st, slow = last.physics.stats, last.slow
    recs = IKRecord(*(a.reshape(-1, *a.shape[2:]) for a in recs))
    w = cfg.stall_ticks(timestep)
    status = final_status(
        last.reason,
        slow.contacted,
        outs.travel,
        last.travel,
        outs.sensed,
        cfg.alpha,
        cfg.stall_fraction,
        w,
    )
    nan = jnp.full(outs.t.shape, jnp.nan, outs.t.dtype)
    return RolloutResult(
        status=status,
        t=outs.t,
        travel=outs.travel,
        n_points=outs.n_points,
        uncertainty=nan,
        hausdorff=nan,
        sensed=outs.sensed,
        contact_fraction=st.n_contact / jnp.maximum(st.n_after, 1),
        peak_force=st.f_peak,
        impact_force=st.f_impact,
        mean_force=st.f_sum / jnp.maximum(st.n_contact, 1),
        max_penetration=st.pen,
        first_contact_time=st.t_first,
        tip=recs.tip,
        force=recs.force,
        in_contact=recs.in_contact,
        q=recs.q,
        query=outs.query,
        target=outs.target,
        gp=slow.gp,
    )


#: XLA options for the arm's rollouts on CPU. Measured here (one run of the arm on the bowl,
#: float32): default options 21 env-steps/s (compile 96 s); ``xla_disable_hlo_passes=fusion``
#: 272 (131 s); these 6,585 (26 s). The slowdown is specific to deep kinematic trees inside
#: nested loops: the same ``mjx.step`` in a flat ``lax.scan`` runs at ~6,500 steps/s with the
#: defaults, and the probe (depth 2) is unaffected.
ARM_CPU_COMPILER_OPTIONS: dict[str, Any] = dict(DEEP_CHAIN_COMPILER_OPTIONS)


def compiler_options(scene: Scene, batched: bool = False) -> dict[str, Any] | None:
    """XLA options a run of ``scene`` is compiled with: :data:`ARM_CPU_COMPILER_OPTIONS` for the
    arm on CPU (batched or not), else None (XLA's defaults)."""
    del batched  # the same for one run and for a batch
    if scene.robot == "arm" and jax.default_backend() == "cpu":
        return dict(ARM_CPU_COMPILER_OPTIONS)
    return None


@functools.lru_cache(maxsize=32)
def _compiled(
    scene: Scene, n_slow: int, capacity: int, batched: bool, chunk: int | None = None
) -> Any:
    f = functools.partial(_run_one, scene=scene, n_slow=n_slow, capacity=capacity)
    if batched:
        f = jax.vmap(f, in_axes=(None, None, 0, 0))
    if batched and chunk:
        f = chunked_vmap(f, chunk)
    return jax.jit(f, compiler_options=compiler_options(scene, batched))


def chunked_vmap(g: Any, chunk: int) -> Any:
    """``f(m, d0, cfg, keys)`` that applies ``g`` (vmapped over ``cfg`` and ``keys``, their
    leading axis) to chunks of ``chunk`` members one after another (``lax.map``) and
    concatenates the results; the batch size must be a multiple of ``chunk``."""

    def f(m, d0, cfg, keys):
        B = keys.shape[0]
        split = lambda a: a.reshape(B // chunk, chunk, *a.shape[1:])
        out = jax.lax.map(lambda ck: g(m, d0, *ck), (jax.tree.map(split, cfg), split(keys)))
        return jax.tree.map(lambda a: a.reshape(B, *a.shape[2:]), out)

    return f


def prepare(
    scene: Scene, config: RolloutConfig, ticks_multiple: int = 1
) -> tuple[mjx.Data, int, int, Any, RolloutConfig]:
    """(d0, 5 Hz ticks rounded up to a multiple of ``ticks_multiple``, GPIS capacity, float
    dtype, ``config`` resolved for ``scene``) of a run; checks the scene."""
    check_scene(scene)
    config = config.resolved(scene)
    h = float(scene.mj_model.opt.timestep)
    n_slow, cap = config.n_slow(h), config.gp_capacity(h)
    n_slow = -(-n_slow // ticks_multiple) * ticks_multiple
    dtype = jnp.result_type(float)
    d0 = scene.make_mjx_data()
    return d0, n_slow, cap, dtype, config


def rollout_fn(
    scene: Scene, config: RolloutConfig, batched: bool = False, chunk: int | None = None
) -> tuple[Any, mjx.Data]:
    """(jitted f, d0): ``f(scene.mjx_model, d0, cfg, key)`` for timing/compilation (``chunk``:
    see :func:`batch_rollout`; the batch must then be a multiple of it). ``config`` is resolved
    for ``scene`` here; ``f`` checks nothing (a poisoned config runs, and is flagged)."""
    d0, n_slow, cap, _, _ = prepare(scene, config)
    return _compiled(scene, n_slow, cap, batched, chunk), d0


def rollout(
    scene: Scene,
    config: RolloutConfig,
    key: jax.Array,
    *,
    policy: Any = None,
    segment_ticks: int = 5,
    max_waypoints: int = 128,
    bounds_margin: float = 0.05,
    metrics: bool = False,
    **metric_kw: Any,
) -> RolloutResult:
    """One exploration run in MJX (jitted; compiled once per scene and static config fields).

    Args:
        scene: a probe or arm :class:`~jaxgpis.sim.physics.scene.Scene`.
        config: :class:`RolloutConfig` (scalar leaves).
        key: ``jax.random`` key (start jitter, first tangent direction).
        policy: None: the greedy strategy (eq. 28), the whole run one jitted scan. Else a
            host-side policy of :mod:`jaxgpis.strategies.policies` (``GlobalPolicy``,
            ``GreedyGlobal``, ...): the run is jitted segments of ``segment_ticks`` 5 Hz ticks
            with re-planning in between (:mod:`~jaxgpis.sim.physics.planning`); the duration is
            rounded up to whole segments.
        segment_ticks: 5 Hz ticks per segment (policy runs).
        max_waypoints: waypoints of a PATH plan inside a segment (longer paths are subsampled).
        bounds_margin: margin [m] of the policy's workspace box around ``scene.shape``.
        metrics: compute ``uncertainty``/``hausdorff`` at checkpoints (host-side, slow).
        **metric_kw: passed to :func:`~jaxgpis.sim.physics.result.add_metrics`.

    Returns:
        :class:`RolloutResult` (numpy-convertible arrays).
    """
    if policy is not None:
        from jaxgpis.sim.physics.segments import policy_rollout

        res, _ = policy_rollout(
            scene, config, key, policy, segment_ticks, max_waypoints, bounds_margin
        )
    else:
        d0, n_slow, cap, dtype, config = prepare(scene, config)
        cfg = config.as_arrays(dtype)
        res = _compiled(scene, n_slow, cap, False)(scene.mjx_model, d0, cfg, key)
    return add_metrics(scene, config, res, **metric_kw) if metrics else res


def batch_rollout(
    scene: Scene,
    configs: RolloutConfig,
    keys: jax.Array,
    *,
    chunk: int | None = None,
    metrics: bool = False,
    **metric_kw: Any,
) -> RolloutResult:
    """Many runs at once (``vmap``); ``configs`` from
    :func:`~jaxgpis.sim.physics.config.stack_configs`, ``keys`` (B,).

    ``chunk``: run the batch as ``vmap``-ed chunks of this many runs one after another inside
    the same compiled program (``lax.map``); a batch that is not a multiple is padded with
    copies of its first member (dropped from the result). The same runs as one ``vmap`` (each
    run is independent) up to floating-point rounding, which contact dynamics amplify: in
    float32 the tips of 128 two-second runs differed by up to 0.8 mm. On CPU, chunks of 32 are
    faster for large batches: 128 runs cost 1.27x batch 32 per run as 4 chunks of 32, 1.93x as
    one ``vmap`` (the batch's working set leaves the L2 cache;
    ``benchmarks/results/batch_scaling.json``).
    """
    d0, n_slow, cap, dtype, configs = prepare(scene, configs)
    cfg = jax.tree.map(
        lambda a: jnp.asarray(a, jnp.int32 if a.dtype.kind == "i" else dtype), configs
    )
    B = keys.shape[0]
    if chunk is not None and not (int(chunk) == chunk and chunk >= 1):
        raise ValueError(f"batch_rollout: chunk must be a positive integer, got {chunk}")
    chunk = None if chunk is None or chunk >= B else int(chunk)
    pad = (-B) % chunk if chunk else 0
    if pad:
        fill = lambda a: jnp.concatenate([a, jnp.repeat(a[:1], pad, axis=0)])
        cfg, keys = jax.tree.map(fill, cfg), fill(keys)
    res = _compiled(scene, n_slow, cap, True, chunk)(scene.mjx_model, d0, cfg, keys)
    if pad:
        res = jax.tree.map(lambda a: a[:B], res)
    if not metrics:
        return res
    runs = [add_metrics(scene, configs, res.take(i), **metric_kw) for i in range(len(keys))]
    return jax.tree.map(lambda *xs: np.stack(xs), *runs)
