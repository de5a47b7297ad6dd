"""The exploration loop of :mod:`jaxgpis.sim.rollout` on C MuJoCo (``mujoco.mj_step``), one run.

The same pure controller pieces (``jaxgpis.sim._rollout_core``: ``slow_tick`` at 5 Hz, ``ik_refs``
at 100 Hz, ``pd`` at every physics step) are called jitted from a Python loop; the force filter
and the contact statistics are the same formulas in numpy. Used to check MJX against C MuJoCo and
as the sequential throughput baseline (its speed is bounded by ~1,100 jitted calls per simulated
second, not by ``mj_step``). Robots: the probe and the 7-joint arm (tip position from
``mj_kinematics``, the same forward kinematics the jitted controller differentiates).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxgpis.control import limit_force_init
from jaxgpis.sim.physics import core
from jaxgpis.sim.physics.mjx_loop import RolloutResult, _check_scene

__all__ = ["rollout_c", "tip_contact_mj"]


def tip_contact_mj(scene, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, float]:
    """(force (3,), unit normal out of the object (3,) or 0, penetration) on the tip (C)."""
    m, tip = scene.mj_model, scene.tip_geom
    force, nsum, f6, pen = np.zeros(3), np.zeros(3), np.zeros(6), 0.0
    for i in range(d.ncon):
        c = d.contact[i]
        if tip not in (c.geom1, c.geom2) or c.dist >= 0:
            continue
        sign = 1.0 if c.geom2 == tip else -1.0
        frame = c.frame.reshape(3, 3)
        if c.efc_address >= 0:
            mujoco.mj_contactForce(m, d, i, f6)
            force += sign * (frame.T @ f6[:3])
        nsum += sign * frame[0]
        pen = max(pen, -float(c.dist))
    nn = np.linalg.norm(nsum)
    return force, (nsum / nn if nn > 0 else nsum), pen


@functools.lru_cache(maxsize=8)
def _jitted(robot: core.Robot, capacity: int):
    init = jax.jit(lambda cfg, key: core.slow_init(cfg, key, capacity, jnp.result_type(float)))
    slow = jax.jit(core.slow_tick, static_argnums=5)
    ik = jax.jit(functools.partial(core.ik_refs, robot=robot))
    pd = jax.jit(functools.partial(core.pd, robot=robot))
    to_joint = jax.jit(robot.task_to_joint)
    return init, slow, ik, pd, to_joint


def _tip(scene, robot: core.Robot, m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """(3,) tip centre at the current qpos (probe: qpos[:3]; arm: ``mj_kinematics``)."""
    if robot.kin is None:
        return d.qpos[scene.qpos_adr[:3]].copy()
    mujoco.mj_kinematics(m, d)
    return d.site_xpos[scene.tip_site].copy()


def rollout_c(scene, config: core.RolloutConfig, key) -> RolloutResult:
    """One exploration run on C MuJoCo with the controller of :func:`~jaxgpis.sim.rollout.rollout`.

    Returns a :class:`~jaxgpis.sim.rollout.RolloutResult` of numpy arrays (no metrics; pass it to
    :func:`~jaxgpis.sim.rollout.add_metrics`). A non-finite state stops the run (``diverged``) and
    the remaining history repeats the last finite tick.
    """
    _check_scene(scene)
    m = scene.mj_model
    h = float(m.opt.timestep)
    n_slow, cap = config.n_slow(h), config.gp_capacity(h)
    dtype = jnp.result_type(float)
    # duration and capacity do not enter the jitted pieces: normalise them so that runs of other
    # lengths reuse the compiled controller (they are static, i.e. part of the cache key)
    cfg = dataclasses.replace(config.as_arrays(dtype), duration=0.0, capacity=None)
    robot = core.robot_of(scene)
    init_j, slow_j, ik_j, pd_j, to_joint_j = _jitted(robot, cap)
    qa, da, act = scene.qpos_adr, scene.dof_adr, scene.actuator_ids
    thr = float(config.contact_threshold)
    tau = float(config.force_filter)
    a_f = h / (tau + h)
    kick_tick = int(config.kick_tick)
    kick = np.asarray(config.kick_velocity, float)

    slow, offset = init_j(cfg, key)
    d = scene.make_mj_data()
    d.qpos[qa] += np.asarray(to_joint_j(d.qpos[qa].copy(), offset))
    mujoco.mj_forward(m, d)
    slow = slow._replace(origin=jnp.asarray(_tip(scene, robot, m, d)))
    lf = limit_force_init(dtype)
    force = np.zeros(3)
    touched, t_first, n_after, n_con, f_sum, f_peak, pen_max = False, np.inf, 0, 0, 0.0, 0.0, 0.0
    travel = 0.0
    T, TR, NP, SE, TIP, FN, INC, Q, QU, TG = [], [], [], [], [], [], [], [], [], []
    diverged = False
    for j in range(n_slow):
        if not diverged:
            _, cn, _ = tip_contact_mj(scene, d)
            t_now = d.time
            x1 = _tip(scene, robot, m, d)
            slow, sensed = slow_j(slow, cfg, x1, force, cn, scene.tip_radius)
            contacted = bool(slow.contacted)
            tips, fns, qs_rec = [], [], []
            for k in range(j * core.SLOW_EVERY, (j + 1) * core.SLOW_EVERY):
                if k == kick_tick:
                    d.qvel[da] += np.asarray(to_joint_j(d.qpos[qa].copy(), kick))
                x0 = x1
                qs, qds, n = ik_j(slow, cfg, d.qpos[qa].copy())
                for _ in range(core.IK_EVERY):
                    q, qd = d.qpos[qa].copy(), d.qvel[da].copy()
                    u, lf = pd_j(q, qd, qs, qds, n, lf, force, cfg, h)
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
                tips, fns = [TIP[-1] if TIP else x0] * core.SLOW_EVERY, [0.0] * core.SLOW_EVERY
                qs_rec = [Q[-1] if Q else scene.home_qpos[qa]] * core.SLOW_EVERY
            qu = np.asarray(slow.query)
            tg = qu + np.asarray(slow.direction)
            last = (t_now, travel, int(slow.gp.n), bool(sensed), qu, tg)
        T.append(last[0]), TR.append(last[1]), NP.append(last[2]), SE.append(last[3])
        QU.append(last[4]), TG.append(last[5])
        TIP.extend(tips), FN.extend(fns), INC.extend(f > thr for f in fns), Q.extend(qs_rec)
    status = core.DIVERGED if diverged else (core.OK if bool(slow.contacted) else core.NO_CONTACT)
    nan = np.full(n_slow, np.nan)
    return RolloutResult(
        status=np.int32(status),
        t=np.array(T),
        travel=np.array(TR),
        n_points=np.array(NP),
        uncertainty=nan,
        hausdorff=nan.copy(),
        sensed=np.array(SE),
        contact_fraction=n_con / max(n_after, 1),
        peak_force=f_peak,
        mean_force=f_sum / max(n_con, 1),
        max_penetration=pen_max,
        first_contact_time=t_first,
        tip=np.array(TIP),
        force=np.array(FN),
        in_contact=np.array(INC),
        q=np.array(Q),
        query=np.array(QU),
        target=np.array(TG),
        gp=jax.tree.map(np.asarray, slow.gp),
    )
