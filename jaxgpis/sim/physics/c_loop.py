"""The exploration loop of :mod:`~jaxgpis.sim.physics.mjx_loop` on C MuJoCo (``mujoco.mj_step``),
one run.

The same controller (:mod:`jaxgpis.sim.physics.core`): ``slow_tick`` at 5 Hz and ``ik_refs`` at
100 Hz are jitted calls (:func:`jitted_controller`), the 1 kHz PD law runs in host NumPy
(:class:`~jaxgpis.sim.physics.host_pd.HostPD`, between ``mj_step1`` and ``mj_step2``; or jitted
with ``pd="jax"``), the force filter and the contact statistics are the same formulas in numpy.
Used to check MJX against C MuJoCo and as the sequential throughput baseline: with the host PD
a physics step costs ``mj_step`` plus ~20-40 us of Python (the jitted PD call alone was ~80-130
us). Robots: the probe and the 7-joint arm (tip position from ``mj_kinematics``, the same
forward kinematics the jitted controller differentiates).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxgpis.control import limit_force_init
from jaxgpis.sim.physics import core
from jaxgpis.sim.physics.config import IK_EVERY, SLOW_EVERY, RolloutConfig
from jaxgpis.sim.physics.host_pd import HostPD
from jaxgpis.sim.physics.planning import (
    PlanDriver,
    SegmentState,
    inactive_plan,
    planning_bounds,
    policy_between,
)
from jaxgpis.sim.physics.result import (
    DIVERGED,
    DIVERGED_FORCE,
    DIVERGED_PENETRATION,
    OK,
    RolloutResult,
    final_status,
)
from jaxgpis.sim.physics.sensing import tip_contact_mj

if TYPE_CHECKING:  # pragma: no cover
    from jaxgpis.sim.physics.scene import Scene

__all__ = ["JittedController", "jitted_controller", "rollout_c"]


class JittedController(NamedTuple):
    """The controller pieces of :mod:`~jaxgpis.sim.physics.core`, jitted for one robot.

    Attributes:
        init: ``(cfg, key) -> (Slow, (3,) start offset)`` (:func:`~core.slow_init`).
        slow: :func:`~core.slow_tick` (``tip_radius`` static).
        ik: ``(slow, cfg, q, force, n_sensed) -> (q*, qdot*, n)`` (:func:`~core.ik_refs`).
        pd: ``(q, qdot, q*, qdot*, n, lf, force, cfg, dt) -> (u, lf)`` (:func:`~core.pd`).
        to_joint: :meth:`~core.Robot.task_to_joint`.
    """

    init: Callable
    slow: Callable
    ik: Callable
    pd: Callable
    to_joint: Callable


@functools.lru_cache(maxsize=8)
def jitted_controller(robot: core.Robot, capacity: int) -> JittedController:
    """The jitted controller pieces for ``robot`` and a GPIS of ``capacity`` (cached)."""
    init = jax.jit(lambda cfg, key: core.slow_init(cfg, key, capacity, jnp.result_type(float)))
    slow = jax.jit(core.slow_tick, static_argnums=5)  # plan: None (greedy) or a PathPlan
    ik = jax.jit(
        lambda slow, cfg, q, force, n_sensed: core.ik_refs(slow, cfg, q, robot, force, n_sensed)
    )
    pd = jax.jit(functools.partial(core.pd, robot=robot))
    to_joint = jax.jit(robot.task_to_joint)
    return JittedController(init, slow, ik, pd, to_joint)


class _SlowRecord(NamedTuple):
    """What a 5 Hz tick records (numpy; as :class:`~jaxgpis.sim.physics.mjx_loop.SlowRecord`)."""

    t: float
    travel: float
    n_points: int
    sensed: bool
    query: np.ndarray
    target: np.ndarray


def _tip(scene: Scene, robot: core.Robot, m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """(3,) tip centre at the current qpos (probe: qpos[:3]; arm: ``mj_kinematics``)."""
    if robot.kin is None:
        return d.qpos[scene.qpos_adr[:3]].copy()
    mujoco.mj_kinematics(m, d)
    return d.site_xpos[scene.tip_site].copy()


def rollout_c(
    scene: Scene,
    config: RolloutConfig,
    key: jax.Array,
    *,
    policy: Any = None,
    segment_ticks: int = 5,
    max_waypoints: int = 128,
    bounds_margin: float = 0.05,
    pd: str = "numpy",
    between: Any = None,
) -> RolloutResult:
    """One exploration run on C MuJoCo with the controller of
    :func:`~jaxgpis.sim.physics.mjx_loop.rollout` (same arguments, same statuses).

    ``pd="numpy"`` (default) evaluates the 1 kHz PD law in host NumPy
    (:class:`~jaxgpis.sim.physics.host_pd.HostPD`, float64, between ``mj_step1`` and
    ``mj_step2`` so that the arm's Jacobian comes from MuJoCo's fresh kinematics); ``"jax"``
    calls the jitted :func:`~jaxgpis.sim.physics.core.pd` at every step (the same law, ~5x
    slower: the reference of :mod:`~jaxgpis.sim.physics.host_pd`'s test). The 100 Hz IK and the
    5 Hz GP tick are jitted calls either way.

    Returns a :class:`~jaxgpis.sim.physics.result.RolloutResult` of numpy arrays (no metrics;
    pass it to :func:`~jaxgpis.sim.physics.result.add_metrics`). A state that leaves physical
    bounds (non-finite, penetration beyond ``max_penetration``, force beyond ``force_bound *
    f_max``) stops the run at its last good 5 Hz tick (``diverged*``) and the remaining history
    repeats it. With a ``policy`` it is asked for a plan every ``segment_ticks`` 5 Hz ticks
    (:class:`~jaxgpis.sim.physics.planning.PlanDriver`); any other host-side decision is a
    ``between`` (:data:`~jaxgpis.sim.physics.planning.Between`, called every ``segment_ticks``
    ticks as in :func:`~jaxgpis.sim.physics.segments.run_segments`; not with a ``policy``).
    """
    core.check_scene(scene)
    if pd not in ("numpy", "jax"):
        raise ValueError(f'pd must be "numpy" or "jax", got {pd!r}')
    host = pd == "numpy"
    m = scene.mj_model
    h = float(m.opt.timestep)
    config = config.resolved(scene)
    n_slow, cap = config.n_slow(h), config.gp_capacity(h)
    if policy is not None and between is not None:
        raise ValueError("rollout_c: pass a policy or a between function, not both")
    if policy is not None or between is not None:
        n_slow = -(-n_slow // segment_ticks) * segment_ticks
    dtype = jnp.result_type(float)
    # duration and capacity do not enter the jitted pieces: normalise them so that runs of other
    # lengths reuse the compiled controller (they are static, i.e. part of the cache key)
    cfg = dataclasses.replace(config.as_arrays(dtype), duration=1.0, capacity=None)
    robot = core.robot_of(scene)
    ctl = jitted_controller(robot, cap)
    qa, da, act = scene.qpos_adr, scene.dof_adr, scene.actuator_ids
    thr = float(config.contact_threshold)
    tau = float(config.force_filter)
    a_f = h / (tau + h)
    kick_tick = int(config.kick_tick)
    kick = np.asarray(config.kick_velocity, float)
    pen_bound = float(config.max_penetration)
    f_bound = float(config.force_bound) * float(config.controller.f_max)
    plan = None
    if policy is not None:
        driver = PlanDriver(policy, planning_bounds(scene, bounds_margin), max_waypoints, dtype)
        between = policy_between(driver)
    if between is not None:
        plan = inactive_plan(max_waypoints, dtype)
    stopped = False

    slow, offset = ctl.init(cfg, key)
    d = scene.make_mj_data()
    reason = OK
    if np.isfinite(np.asarray(offset)).all():
        d.qpos[qa] += np.asarray(ctl.to_joint(d.qpos[qa].copy(), offset))
    else:
        reason = DIVERGED  # a non-finite start: frozen at the home pose
    mujoco.mj_forward(m, d)
    slow = slow._replace(origin=jnp.asarray(_tip(scene, robot, m, d)))
    lf = 0.0 if host else limit_force_init(dtype)  # the limit force's integral z
    hpd = HostPD(config, robot.n_joints, robot.kin is not None, h)
    is_arm, site = robot.kin is not None, scene.tip_site
    jp = np.zeros((3, m.nv))
    force, n_sensed = np.zeros(3), np.zeros(3)
    touched, t_first, n_after, n_con, f_sum, f_peak, pen_max = False, np.inf, 0, 0, 0.0, 0.0, 0.0
    f_impact, window = 0.0, float(config.impact_window)
    travel = 0.0
    slow_recs: list[_SlowRecord] = []
    TIP, FN, INC, Q = [], [], [], []
    x_home = _tip(scene, robot, m, d)
    last = _SlowRecord(d.time, 0.0, 0, False, np.zeros(3), np.zeros(3))
    for j in range(n_slow):
        if reason == OK:
            if between is not None and j > 0 and j % segment_ticks == 0:
                st = SegmentState(j // segment_ticks - 1, slow, travel, d.time, cfg, plan)
                new = between(st)
                if new is not None:
                    slow, cfg, plan, stopped = new
                    if stopped:
                        break
            good = (d.qpos.copy(), d.qvel.copy(), d.time, lf, force, slow, travel, n_sensed)
            good_stats = (touched, t_first, n_after, n_con, f_sum, f_peak, pen_max, f_impact)
            _, cn, _ = tip_contact_mj(scene, d)
            t_now = d.time
            x1 = _tip(scene, robot, m, d)
            tip0, fn0 = x1, float(np.linalg.norm(force))
            slow, sensed = ctl.slow(slow, cfg, x1, force, cn, scene.tip_radius, plan)
            contacted = bool(slow.contacted)
            tips, fns, qs_rec = [], [], []
            for k in range(j * SLOW_EVERY, (j + 1) * SLOW_EVERY):
                if k == kick_tick:
                    d.qvel[da] += np.asarray(ctl.to_joint(d.qpos[qa].copy(), kick))
                x0 = x1
                qs, qds, n = ctl.ik(slow, cfg, d.qpos[qa].copy(), force, n_sensed)
                if host:  # one device-to-host transfer for the three
                    qs, qds, n = (np.asarray(a, np.float64) for a in jax.device_get((qs, qds, n)))
                    hpd.set_normal(n)
                for _ in range(IK_EVERY):
                    if host:
                        mujoco.mj_step1(m, d)  # kinematics at the current q
                        J = None
                        if is_arm:
                            mujoco.mj_jacSite(m, d, jp, None, site)
                            J = jp[:, da]
                        u, lf = hpd(d.qpos[qa], d.qvel[da], qs, qds, lf, force, J)
                        d.ctrl[act] = u
                        mujoco.mj_step2(m, d)
                    else:
                        q, qd = d.qpos[qa].copy(), d.qvel[da].copy()
                        u, lf = ctl.pd(q, qd, qs, qds, n, lf, force, cfg, h)
                        d.ctrl[act] = np.asarray(u)
                        mujoco.mj_step(m, d)
                    raw, cn_k, pen = tip_contact_mj(scene, d)
                    force = force + a_f * (raw - force)
                    if cn_k @ cn_k > 0.25:
                        n_sensed = cn_k
                    fn = math.sqrt(force @ force)
                    inc = fn > thr
                    if inc and not touched:
                        t_first = d.time
                    touched |= inc
                    n_after += touched
                    n_con += inc
                    f_sum += fn if inc else 0.0
                    f_peak = max(f_peak, fn if touched else 0.0)
                    if touched and d.time <= t_first + window:
                        f_impact = max(f_impact, fn)
                    pen_max = max(pen_max, pen)
                x1 = _tip(scene, robot, m, d)
                if contacted:
                    travel += float(np.linalg.norm(x1 - x0))
                tips.append(x1)
                fns.append(float(np.linalg.norm(force)))
                qs_rec.append(d.qpos[qa].copy())
            finite = np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
            z_lf = lf if host else np.asarray(lf.integral)
            finite = finite and np.isfinite(force).all() and np.isfinite(z_lf)
            if not finite:
                reason = DIVERGED
            elif pen_max > pen_bound:
                reason = DIVERGED_PENETRATION
            elif f_peak > f_bound:
                reason = DIVERGED_FORCE
            if reason != OK:  # back to the last good tick (as the MJX loop keeps it)
                d.qpos[:], d.qvel[:], d.time, lf, force, slow, travel, n_sensed = good
                touched, t_first, n_after, n_con, f_sum, f_peak, pen_max, f_impact = good_stats
                tips, fns = [tip0] * SLOW_EVERY, [fn0] * SLOW_EVERY
                qs_rec = [good[0][qa].copy()] * SLOW_EVERY
            qu = np.asarray(slow.query)
            last = _SlowRecord(
                t_now,
                good[6],
                int(slow.gp.n),
                bool(sensed) and reason == OK,
                qu,
                qu + np.asarray(slow.direction),
            )
        else:
            tips = [TIP[-1] if TIP else x_home] * SLOW_EVERY
            fns = [FN[-1] if FN else 0.0] * SLOW_EVERY
            qs_rec = [Q[-1] if Q else d.qpos[qa].copy()] * SLOW_EVERY
        slow_recs.append(last)
        TIP.extend(tips), FN.extend(fns), INC.extend(f > thr for f in fns), Q.extend(qs_rec)
    travel_hist = np.array([r.travel for r in slow_recs])
    sensed_hist = np.array([r.sensed for r in slow_recs])
    status = final_status(
        np.int32(reason),
        np.bool_(bool(slow.contacted)),
        travel_hist,
        travel,
        sensed_hist,
        float(config.alpha),
        float(config.stall_fraction),
        config.stall_ticks(h),
    )
    nan = np.full(len(slow_recs), np.nan)  # n_slow, or fewer if between stopped the run
    return RolloutResult(
        status=np.int32(status),
        t=np.array([r.t for r in slow_recs]),
        travel=travel_hist,
        n_points=np.array([r.n_points for r in slow_recs]),
        uncertainty=nan,
        hausdorff=nan.copy(),
        sensed=sensed_hist,
        contact_fraction=n_con / max(n_after, 1),
        peak_force=f_peak,
        impact_force=f_impact,
        mean_force=f_sum / max(n_con, 1),
        max_penetration=pen_max,
        first_contact_time=t_first,
        tip=np.array(TIP),
        force=np.array(FN),
        in_contact=np.array(INC),
        q=np.array(Q),
        query=np.array([r.query for r in slow_recs]),
        target=np.array([r.target for r in slow_recs]),
        gp=jax.tree.map(np.asarray, slow.gp),
    )
