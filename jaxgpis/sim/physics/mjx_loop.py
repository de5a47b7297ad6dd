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
paper's robot experiment: joint-limit and tool-down tasks, see :mod:`jaxgpis.sim.arm`; configure
it with :func:`jaxgpis.sim.arm.arm_config`). On CPU the arm's program is compiled with
:data:`ARM_CPU_COMPILER_OPTIONS` (XLA:CPU's legacy fusion emitters): with the default (new MLIR)
emitters, ``mjx.step`` of the 8-deep kinematic tree inside a loop nested in another loop runs
~100x slower (21 env-steps/s instead of ~6,600 for one run; turning fusion off altogether, the
earlier workaround, gives ~270).

Example::

    scene = make_scene(Box(size=(0.2, 0.2, 0.2)), probe_start=(0.16, 0, 0))
    cfg = RolloutConfig(duration=2.0)
    res = rollout(scene, cfg, jax.random.key(0))
    batch = batch_rollout(scene, stack_configs([cfg, cfg2]), jax.random.split(key, 2))

The C MuJoCo loop with the same controller is :func:`jaxgpis.sim.rollout_c.rollout_c`.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis import gpis
from jaxgpis.control import limit_force_init
from jaxgpis.sim.physics import scene as _scenes
from jaxgpis.sim.physics.core import (
    DIVERGED,
    IK_EVERY,
    NO_CONTACT,
    OK,
    SLOW_EVERY,
    STATUS_NAMES,
    RolloutConfig,
    filter_force,
    ik_refs,
    pd,
    probe_controller_params,
    robot_of,
    slow_init,
    slow_tick,
)

__all__ = [
    "ARM_CPU_COMPILER_OPTIONS",
    "RolloutConfig",
    "RolloutResult",
    "STATUS_NAMES",
    "batch_rollout",
    "probe_controller_params",
    "rollout",
    "stack_configs",
    "add_metrics",
    "compiler_options",
    "rollout_fn",
]


class RolloutResult(NamedTuple):
    """Outcome of one run (leading batch axis on every field for :func:`batch_rollout`).

    History fields are per 5 Hz tick (T5 = duration * 5), sampled after that tick's sensing:

    Attributes:
        status: () int: 0 ok, 1 diverged, 2 no_contact (:data:`STATUS_NAMES`).
        t: (T5,) time of each 5 Hz tick [s].
        travel: (T5,) tip path length since the first recorded contact [m].
        n_points: (T5,) data points in the GPIS.
        uncertainty: (T5,) uncertainty measure (eq. 8), NaN except at metric checkpoints.
        hausdorff: (T5,) Hausdorff distance to the true shape [m], NaN except at checkpoints.
        sensed: (T5,) bool, contact sensed at that tick.
        contact_fraction: () fraction of physics steps in contact after the first touch.
        peak_force: () largest (filtered) tip force norm after the first touch [N], impacts
            included.
        mean_force: () mean tip force norm over the physics steps in contact [N].
        max_penetration: () deepest tip penetration [m].
        first_contact_time: () time of the first touch [s] (inf if none).
        tip: (T100, 3) tip centre at the end of each 100 Hz tick.
        force: (T100,) tip force norm at the end of each 100 Hz tick [N].
        in_contact: (T100,) bool, force > threshold.
        q: (T100, n) joint positions at the end of each 100 Hz tick.
        query: (T5, 3) estimated surface point below the tip where the strategy's step was
            computed at that tick.
        target: (T5, 3) the strategy's target point, ``query`` plus the greedy step (eq. 28).
        gp: the final GPIS state (data in recording order: ``gp.X[:n]``, ``gp.y[:n]``).
    """

    status: Any
    t: Any
    travel: Any
    n_points: Any
    uncertainty: Any
    hausdorff: Any
    sensed: Any
    contact_fraction: Any
    peak_force: Any
    mean_force: Any
    max_penetration: Any
    first_contact_time: Any
    tip: Any
    force: Any
    in_contact: Any
    q: Any
    query: Any
    target: Any
    gp: Any

    def status_name(self) -> str | list[str]:
        s = np.asarray(self.status)
        return STATUS_NAMES[int(s)] if s.ndim == 0 else [STATUS_NAMES[int(v)] for v in s]

    def take(self, i: int) -> RolloutResult:
        """Run ``i`` of a batched result."""
        return jax.tree.map(lambda a: a[i], self)


def stack_configs(configs: list[RolloutConfig]) -> RolloutConfig:
    """Stack configurations into one whose numeric leaves have a leading batch axis.

    Raises:
        ValueError: if the static fields (duration, capacity, kernel, max_substeps,
            acquisition, n_desired, height_c) differ.
    """
    if not configs:
        raise ValueError("stack_configs: no configurations")
    statics = {c.statics() for c in configs}
    if len(statics) != 1:
        raise ValueError(f"stack_configs: static fields differ between configurations: {statics}")
    arrs = [c.as_numpy() for c in configs]
    return jax.tree.map(lambda *xs: np.stack(xs), *arrs)


def _check_scene(scene) -> None:
    if scene.robot not in ("probe", "arm"):
        raise ValueError(f"rollout supports the 'probe' and 'arm' robots, got {scene.robot!r}")


class _Stats(NamedTuple):
    touched: Any
    t_first: Any
    n_after: Any
    n_contact: Any
    f_sum: Any
    f_peak: Any
    pen: Any


def _stats_init(dt) -> _Stats:
    z = jnp.zeros((), dt)
    return _Stats(jnp.asarray(False), jnp.asarray(jnp.inf, dt), z, z, z, z, z)


def stats_update(s: _Stats, fn, pen, thr, time) -> _Stats:
    """Per physics step: contact statistics (used by both loops)."""
    inc = fn > thr
    touched = s.touched | inc
    a = touched.astype(fn.dtype)
    return _Stats(
        touched,
        jnp.where(inc & ~s.touched, time, s.t_first),
        s.n_after + a,
        s.n_contact + inc.astype(fn.dtype),
        s.f_sum + jnp.where(inc, fn, 0.0),
        jnp.maximum(s.f_peak, a * fn),
        jnp.maximum(s.pen, pen),
    )


def tip_contact_mjx(scene, m, d):
    """(force (3,), unit normal out of the object (3,) or 0, penetration ()) on the tip."""
    from jaxgpis.sim.physics.scene import contact_force_mjx

    force, _ = contact_force_mjx(scene, m, d)
    con = d._impl.contact
    if len(con.dist) == 0:
        z = jnp.zeros(3, d.qpos.dtype)
        return force, z, jnp.zeros((), d.qpos.dtype)
    tip = scene.tip_geom
    sign = jnp.where(con.geom[:, 1] == tip, 1.0, jnp.where(con.geom[:, 0] == tip, -1.0, 0.0))
    sign = jnp.where(con.dist < 0, sign, 0.0).astype(d.qpos.dtype)
    nsum = jnp.sum(sign[:, None] * con.frame[:, 0, :], axis=0)
    nn = jnp.linalg.norm(nsum)
    normal = jnp.where(nn > 0, nsum / jnp.where(nn > 0, nn, 1), 0.0)
    pen = jnp.max(jnp.abs(sign) * jnp.maximum(-con.dist, 0.0))
    return force, normal, pen


def _run_one(m, d0, cfg: RolloutConfig, key, *, scene, n_slow: int, capacity: int):
    from mujoco import mjx

    dtype = d0.qpos.dtype
    cfg = cfg.as_arrays(dtype)
    qa, da = np.asarray(scene.qpos_adr), np.asarray(scene.dof_adr)
    act = np.asarray(scene.actuator_ids)
    h = float(scene.mj_model.opt.timestep)
    robot = robot_of(scene)
    slow, offset = slow_init(cfg, key, capacity, dtype)
    d = d0.replace(qpos=d0.qpos.at[qa].add(robot.task_to_joint(d0.qpos[qa], offset)))
    slow = slow._replace(origin=robot.pos(d.qpos[qa]))
    thr = cfg.contact_threshold

    def physics(c, qs, qds, n):
        d, lf, force, st = c
        u, lf = pd(d.qpos[qa], d.qvel[da], qs, qds, n, lf, force, cfg, h, robot)
        d = mjx.step(m, d.replace(ctrl=d.ctrl.at[act].set(u)))
        raw, _, pen = tip_contact_mjx(scene, m, d)
        force = filter_force(force, raw, cfg, h)
        st = stats_update(st, jnp.linalg.norm(force), pen, thr, d.time)
        return (d, lf, force, st)

    def ik_tick(carry, k, slow):
        c, travel = carry
        d = c[0]
        kick = jnp.where(k == cfg.kick_tick, 1.0, 0.0) * cfg.kick_velocity
        d = d.replace(qvel=d.qvel.at[da].add(robot.task_to_joint(d.qpos[qa], kick)))
        x0 = robot.pos(d.qpos[qa])
        qs, qds, n = ik_refs(slow, cfg, d.qpos[qa], robot)
        c = jax.lax.fori_loop(0, IK_EVERY, lambda _, c: physics(c, qs, qds, n), (d, *c[1:]))
        q1 = c[0].qpos[qa]
        x1 = robot.pos(q1)
        travel = travel + jnp.where(slow.contacted, jnp.linalg.norm(x1 - x0), 0.0)
        fn = jnp.linalg.norm(c[2])
        return (c, travel), (x1, fn, fn > thr, q1)

    def slow_step(carry, j):
        c, travel, slow, bad = carry
        d = c[0]
        _, cn, _ = tip_contact_mjx(scene, m, d)
        tip0 = robot.pos(d.qpos[qa])
        slow2, sensed = slow_tick(slow, cfg, tip0, c[2], cn, scene.tip_radius)
        ks = j * SLOW_EVERY + jnp.arange(SLOW_EVERY)
        (c2, travel2), ys = jax.lax.scan(lambda cc, k: ik_tick(cc, k, slow2), (c, travel), ks)
        new = (c2, travel2, slow2)
        d2 = c2[0]
        finite = jnp.all(jnp.isfinite(d2.qpos)) & jnp.all(jnp.isfinite(d2.qvel))
        finite = finite & jnp.isfinite(c2[1].integral)
        bad2 = bad | ~finite
        new = jax.tree.map(lambda a, b: jnp.where(bad2, b, a), new, (c, travel, slow))
        q0 = d.qpos[qa]
        ys = (
            jnp.where(bad2, tip0, ys[0]),
            jnp.where(bad2, 0.0, ys[1]),
            ys[2] & ~bad2,
            jnp.where(bad2, q0, ys[3]),
        )
        out = (d.time, travel, slow2.gp.n, sensed, slow2.query, slow2.query + slow2.direction)
        return (*new, bad2), (out, ys)

    c0 = (d, limit_force_init(dtype), jnp.zeros(3, dtype), _stats_init(dtype))
    carry0 = (c0, jnp.zeros((), dtype), slow, jnp.asarray(False))
    (c, travel, slow, bad), (outs, ys) = jax.lax.scan(slow_step, carry0, jnp.arange(n_slow))
    return _finish(c[3], slow, bad, outs, ys)


def _finish(st: _Stats, slow, bad, outs, ys) -> RolloutResult:
    t, travel, n, sensed, query, target = outs
    tip, fn, inc, q = (a.reshape(-1, *a.shape[2:]) for a in ys)
    status = jnp.where(bad, DIVERGED, jnp.where(slow.contacted, OK, NO_CONTACT)).astype(jnp.int32)
    nan = jnp.full(t.shape, jnp.nan, t.dtype)
    return RolloutResult(
        status=status,
        t=t,
        travel=travel,
        n_points=n,
        uncertainty=nan,
        hausdorff=nan,
        sensed=sensed,
        contact_fraction=st.n_contact / jnp.maximum(st.n_after, 1),
        peak_force=st.f_peak,
        mean_force=st.f_sum / jnp.maximum(st.n_contact, 1),
        max_penetration=st.pen,
        first_contact_time=st.t_first,
        tip=tip,
        force=fn,
        in_contact=inc,
        q=q,
        query=query,
        target=target,
        gp=slow.gp,
    )


#: XLA options for the arm's rollouts on CPU. Measured here (one run of the arm on the bowl,
#: float32): default options 21 env-steps/s (compile 96 s); ``xla_disable_hlo_passes=fusion``
#: 272 (131 s); these 6,585 (26 s). The slowdown is specific to deep kinematic trees inside
#: nested loops: the same ``mjx.step`` in a flat ``lax.scan`` runs at ~6,500 steps/s with the
#: defaults, and the probe (depth 2) is unaffected.
ARM_CPU_COMPILER_OPTIONS: dict[str, Any] = dict(_scenes.DEEP_CHAIN_COMPILER_OPTIONS)


def compiler_options(scene, batched: bool = False) -> dict[str, Any] | None:
    """XLA options a run of ``scene`` is compiled with: :data:`ARM_CPU_COMPILER_OPTIONS` for the
    arm on CPU (batched or not), else None (XLA's defaults)."""
    del batched  # the same for one run and for a batch
    if scene.robot == "arm" and jax.default_backend() == "cpu":
        return dict(ARM_CPU_COMPILER_OPTIONS)
    return None


@functools.lru_cache(maxsize=32)
def _compiled(scene, n_slow: int, capacity: int, batched: bool):
    f = functools.partial(_run_one, scene=scene, n_slow=n_slow, capacity=capacity)
    if batched:
        f = jax.vmap(f, in_axes=(None, None, 0, 0))
    return jax.jit(f, compiler_options=compiler_options(scene, batched))


def _prepare(scene, config: RolloutConfig):
    _check_scene(scene)
    h = float(scene.mj_model.opt.timestep)
    n_slow, cap = config.n_slow(h), config.gp_capacity(h)
    dtype = jnp.result_type(float)
    d0 = scene.make_mjx_data()
    return d0, n_slow, cap, dtype


def rollout_fn(scene, config: RolloutConfig, batched: bool = False):
    """(jitted f, args builder): ``f(scene.mjx_model, d0, cfg, key)`` for timing/compilation."""
    d0, n_slow, cap, _ = _prepare(scene, config)
    return _compiled(scene, n_slow, cap, batched), d0


def rollout(scene, config: RolloutConfig, key, *, metrics: bool = False, **metric_kw):
    """One exploration run in MJX (jitted; compiled once per scene and static config fields).

    Args:
        scene: a probe or arm :class:`~jaxgpis.sim.scenes.Scene`.
        config: :class:`RolloutConfig` (scalar leaves).
        key: ``jax.random`` key (start jitter, first tangent direction).
        metrics: compute ``uncertainty``/``hausdorff`` at checkpoints (host-side, slow).
        **metric_kw: passed to :func:`add_metrics`.

    Returns:
        :class:`RolloutResult` (numpy-convertible arrays).
    """
    d0, n_slow, cap, dtype = _prepare(scene, config)
    cfg = config.as_arrays(dtype)
    res = _compiled(scene, n_slow, cap, False)(scene.mjx_model, d0, cfg, key)
    return add_metrics(scene, config, res, **metric_kw) if metrics else res


def batch_rollout(scene, configs: RolloutConfig, keys, *, metrics: bool = False, **metric_kw):
    """Many runs at once (``vmap``); ``configs`` from :func:`stack_configs`, ``keys`` (B,)."""
    d0, n_slow, cap, dtype = _prepare(scene, configs)
    cfg = jax.tree.map(
        lambda a: jnp.asarray(a, jnp.int32 if a.dtype.kind == "i" else dtype), configs
    )
    res = _compiled(scene, n_slow, cap, True)(scene.mjx_model, d0, cfg, keys)
    if not metrics:
        return res
    runs = [add_metrics(scene, configs, res.take(i), **metric_kw) for i in range(len(keys))]
    return jax.tree.map(lambda *xs: np.stack(xs), *runs)


def add_metrics(
    scene,
    config,
    res: RolloutResult,
    n_checkpoints: int = 4,
    resolution: int = 32,
    samples: int = 2000,
    margin: float = 0.05,
) -> RolloutResult:
    """Fill ``uncertainty``/``hausdorff`` at ``n_checkpoints`` ticks after the first contact by
    fitting a GPIS to the data prefix recorded by then (host-side; one unbatched run)."""
    from jaxgpis import metrics, surface

    n = np.asarray(res.n_points)
    X, y = np.asarray(res.gp.X), np.asarray(res.gp.y)
    U = np.full(n.shape, np.nan)
    H = np.full(n.shape, np.nan)
    first = np.flatnonzero(np.asarray(res.sensed))
    if int(res.status) == OK and len(first):
        ticks = np.unique(np.linspace(first[0], len(n) - 1, n_checkpoints).round().astype(int))
        gp_p = res.gp.params
        params = gpis.GPISParams(
            float(gp_p.length_scale), float(gp_p.noise), float(gp_p.prior_mean), gp_p.kernel
        )
        bounds = scene.shape.bounds(margin)
        truth = scene.shape.sample_surface(samples, 0)
        for k in ticks:
            st = gpis.fit(params, X[: n[k]], y[: n[k]])
            mesh = surface.extract_mesh(st, bounds, resolution)
            if not mesh.is_empty:
                U[k] = surface.surface_average(mesh.vertices, mesh.faces, mesh.variance)
                H[k] = metrics.hausdorff(mesh, truth, n_samples=samples)
    return res._replace(uncertainty=U, hausdorff=H)
