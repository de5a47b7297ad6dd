"""The exploration loop of :mod:`~jaxgpis.sim.physics.mjx_loop` on C MuJoCo (``mujoco.mj_step``),
one run.

The same pure controller pieces (:mod:`jaxgpis.sim.physics.core`: ``slow_tick`` at 5 Hz,
``ik_refs`` at 100 Hz, ``pd`` at every physics step; :func:`jitted_controller`) are called jitted
from a Python loop; the force filter and the contact statistics are the same formulas in numpy.
Used to check MJX against C MuJoCo and as the sequential throughput baseline (its speed is bounded
by ~1,100 jitted calls per simulated second, not by ``mj_step``). Robots: the probe and the 7-joint
arm (tip position from ``mj_kinematics``, the same forward kinematics the jitted controller
differentiates).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxgpis.control import limit_force_init
from jaxgpis.sim.physics import core
from jaxgpis.sim.physics.config import IK_EVERY, SLOW_EVERY, RolloutConfig
from jaxgpis.sim.physics.result import DIVERGED, NO_CONTACT, OK, RolloutResult
from jaxgpis.sim.physics.sensing import tip_contact_mj

if TYPE_CHECKING:  # pragma: no cover
    from jaxgpis.sim.physics.scene import Scene

__all__ = ["JittedController", "jitted_controller", "rollout_c"]


class JittedController(NamedTuple):
    """The controller pieces of :mod:`~jaxgpis.sim.physics.core`, jitted for one robot.

    Attributes:
        init: ``(cfg, key) -> (Slow, (3,) start offset)`` (:func:`~core.slow_init`).
        slow: :func:`~core.slow_tick` (``tip_radius`` static).
        ik: ``(slow, cfg, q) -> (q*, qdot*, n)`` (:func:`~core.ik_refs`).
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
    slow = jax.jit(core.slow_tick, static_argnums=5)
    ik = jax.jit(functools.partial(core.ik_refs, robot=robot))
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


def rollout_c(scene: Scene, config: RolloutConfig, key: jax.Array) -> RolloutResult:
    """One exploration run on C MuJoCo with the controller of
    :func:`~jaxgpis.sim.physics.mjx_loop.rollout`.

    Returns a :class:`~jaxgpis.sim.physics.result.RolloutResult` of numpy arrays (no metrics;
    pass it to :func:`~jaxgpis.sim.physics.result.add_metrics`). A non-finite state stops the run
    (``diverged``) and the remaining history repeats the last finite tick.
    """
    core.check_scene(scene)
    m = scene.mj_model
    h = float(m.opt.timestep)
    n_slow, cap = config.n_slow(h), config.gp_capacity(h)
    dtype = jnp.result_type(float)
    # duration and capacity do not enter the jitted pieces: normalise them so that runs of other
    # lengths reuse the compiled controller (they are static, i.e. part of the cache key)
    cfg = dataclasses.replace(config.as_arrays(dtype), duration=0.0, capacity=None)
    robot = core.robot_of(scene)
    ctl = jitted_controller(robot, cap)
    qa, da, act = scene.qpos_adr, scene.dof_adr, scene.actuator_ids
    thr = float(config.contact_threshold)
    tau = float(config.force_filter)
    a_f = h / (tau + h)
    kick_tick = int(config.kick_tick)
    kick = np.asarray(config.kick_velocity, float)

    slow, offset = ctl.init(cfg, key)
    d = scene.make_mj_data()
    d.qpos[qa] += np.asarray(ctl.to_joint(d.qpos[qa].copy(), offset))
    mujoco.mj_forward(m, d)
    slow = slow._replace(origin=jnp.asarray(_tip(scene, robot, m, d)))
    lf = limit_force_init(dtype)
    force = np.zeros(3)
    touched, t_first, n_after, n_con, f_sum, f_peak, pen_max = False, np.inf, 0, 0, 0.0, 0.0, 0.0
    travel = 0.0
    slow_recs: list[_SlowRecord] = []
    TIP, FN, INC, Q = [], [], [], []
    diverged = False
    for j in range(n_slow):
        if not diverged:
            _, cn, _ = tip_contact_mj(scene, d)
            t_now = d.time
            x1 = _tip(scene, robot, m, d)
            slow, sensed = ctl.slow(slow, cfg, x1, force, cn, scene.tip_radius)
            contacted = bool(slow.contacted)
            tips, fns, qs_rec = [], [], []
            for k in range(j * SLOW_EVERY, (j + 1) * SLOW_EVERY):
                if k == kick_tick:
                    d.qvel[da] += np.asarray(ctl.to_joint(d.qpos[qa].copy(), kick))
                x0 = x1
                qs, qds, n = ctl.ik(slow, cfg, d.qpos[qa].copy())
                for _ in range(IK_EVERY):
                    q, qd = d.qpos[qa].copy(), d.qvel[da].copy()
                    u, lf = ctl.pd(q, qd, qs, qds, n, lf, force, cfg, h)
                    d.ctrl[act] = np.asarray(u)
                    mujoco.mj_step(m, d)
                    raw, _, pen = tip_contact_mj(scene, d)
                    force = force + a_f * (raw - force)
                    fn = float(np.linalg.norm(force))
                    inc = fn > thr
                    if inc and not touched:
                        t_first = d.time
                    touched |= inc
                    n_after += touched
                    n_con += inc
                    f_sum += fn if inc else 0.0
                    f_peak = max(f_peak, fn if touched else 0.0)
                    pen_max = max(pen_max, pen)
                x1 = _tip(scene, robot, m, d)
                if contacted:
                    travel += float(np.linalg.norm(x1 - x0))
                tips.append(x1)
                fns.append(float(np.linalg.norm(force)))
                qs_rec.append(d.qpos[qa].copy())
            if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
                diverged = True
                tips, fns = [TIP[-1] if TIP else x0] * SLOW_EVERY, [0.0] * SLOW_EVERY
                qs_rec = [Q[-1] if Q else scene.home_qpos[qa]] * SLOW_EVERY
            qu = np.asarray(slow.query)
            last = _SlowRecord(
                t_now, travel, int(slow.gp.n), bool(sensed), qu, qu + np.asarray(slow.direction)
            )
        slow_recs.append(last)
        TIP.extend(tips), FN.extend(fns), INC.extend(f > thr for f in fns), Q.extend(qs_rec)
    status = DIVERGED if diverged else (OK if bool(slow.contacted) else NO_CONTACT)
    nan = np.full(n_slow, np.nan)
    return RolloutResult(
        status=np.int32(status),
        t=np.array([r.t for r in slow_recs]),
        travel=np.array([r.travel for r in slow_recs]),
        n_points=np.array([r.n_points for r in slow_recs]),
        uncertainty=nan,
        hausdorff=nan.copy(),
        sensed=np.array([r.sensed for r in slow_recs]),
        contact_fraction=n_con / max(n_after, 1),
        peak_force=f_peak,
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
