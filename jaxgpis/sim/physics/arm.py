"""The 7-joint arm of ``make_scene(shape, "arm")`` for the sliding controller (paper sec. V, VII-B).

Three pieces, all pure:

* :class:`ArmKinematics` / :func:`arm_kinematics`: the kinematic chain read from the compiled
  MuJoCo model (body offsets, joint axes, tip site), and :func:`forward_kinematics`, the tip centre
  and tip frame as a function of the joint angles, on numpy or on jax (jit/vmap; its own
  geometric-Jacobian derivative rule, cheap enough for the 1 kHz loop), same formulas as MuJoCo.
* :func:`arm_controller_params`: gains of the sliding controller for this arm (joint units rad,
  N m); :func:`jaxgpis.sim.physics.config.arm_config` builds the paper's robot experiment from
  them (tip stiffness/damping of the arm's PD, see :func:`jaxgpis.sim.physics.core.pd`).
* :func:`arm_ik`: the slow (100 Hz) loop for the arm: the tasks of
  :func:`jaxgpis.control.sliding_ik` (tangential position, eq. 12-16, and normal velocity, eq. 11)
  plus the paper's two extra tasks for the PR2 (sec. VII-B): joint limits and "the robot points
  downwards" (the tool axis along a fixed world direction; ``sliding_ik``'s own tool-axis task
  points it along -n_F instead), solved by :func:`jaxgpis.control.ik_step` (eq. 17-19).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxgpis.control import ControllerParams, sliding_ik

__all__ = [
    "ArmKinematics",
    "arm_controller_params",
    "arm_ik",
    "arm_kinematics",
    "forward_kinematics",
    "approach_direction",
    "first_surface_point",
]


class ArmKinematics(NamedTuple):
    """A serial chain of hinge joints from a fixed base to the tip site (numpy arrays).

    Body k (k = 0..n-1) sits at ``pos[k]`` / ``rot[k]`` in its parent's frame and turns about
    ``axis[k]`` through ``anchor[k]`` (both in its own frame) by ``q[k]``.

    Attributes:
        base_pos: (3,) world position of the fixed base body.
        base_rot: (3, 3) its world orientation.
        pos: (n, 3) body offsets in the parent frame.
        rot: (n, 3, 3) body orientations in the parent frame.
        axis: (n, 3) unit joint axes in the body frame.
        anchor: (n, 3) joint anchor points in the body frame.
        site_pos: (3,) tip site in the last body's frame.
        site_rot: (3, 3) tip site orientation in the last body's frame.
    """

    base_pos: np.ndarray
    base_rot: np.ndarray
    pos: np.ndarray
    rot: np.ndarray
    axis: np.ndarray
    anchor: np.ndarray
    site_pos: np.ndarray
    site_rot: np.ndarray


def _quat2mat(q: np.ndarray) -> np.ndarray:
    import mujoco

    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(q, np.float64))
    return out.reshape(3, 3)


def arm_kinematics(scene: Any) -> ArmKinematics:
    """The chain from the world-welded base to ``scene.tip_site``, read from ``scene.mj_model``.

    Raises:
        ValueError: if a moving body on the chain does not have exactly one hinge joint, or the
            chain's joints are not ``scene.qpos_adr`` in order.
    """
    import mujoco

    m = scene.mj_model
    bodies = []
    b = int(m.site_bodyid[scene.tip_site])
    while m.body_jntnum[b] > 0:
        bodies.append(b)
        b = int(m.body_parentid[b])
    bodies.reverse()
    base = b
    jnts = []
    for b in bodies:
        j = int(m.body_jntadr[b])
        if m.body_jntnum[b] != 1 or m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"arm_kinematics: body {b} must have exactly one hinge joint")
        jnts.append(j)
    if list(m.jnt_qposadr[jnts]) != list(scene.qpos_adr):
        raise ValueError("arm_kinematics: chain joints differ from scene.qpos_adr")
    # the base is welded to the world: its world pose is fixed (xpos after kinematics at qpos0)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    return ArmKinematics(
        base_pos=d.xpos[base].copy(),
        base_rot=d.xmat[base].reshape(3, 3).copy(),
        pos=m.body_pos[bodies].copy(),
        rot=np.stack([_quat2mat(m.body_quat[b]) for b in bodies]),
        axis=m.jnt_axis[jnts].copy(),
        anchor=m.jnt_pos[jnts].copy(),
        site_pos=m.site_pos[scene.tip_site].copy(),
        site_rot=_quat2mat(m.site_quat[scene.tip_site]),
    )


def _homogeneous(R: Any, t: Any, xp: Any) -> Any:
    """(..., 4, 4) homogeneous transforms from rotations (..., 3, 3) and translations (..., 3)."""
    top = xp.concatenate([R, t[..., :, None]], axis=-1)
    bottom = xp.broadcast_to(xp.asarray([0.0, 0.0, 0.0, 1.0], R.dtype), top.shape[:-2] + (1, 4))
    return xp.concatenate([top, bottom], axis=-2)


def _mm(A: Any, B: Any, xp: Any) -> Any:
    """A @ B for tiny matrices as a broadcast multiply-sum (XLA:CPU fuses it; a ``dot`` of
    4 x 4 matrices is a library call with microseconds of overhead)."""
    if xp is np:
        return A @ B
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def _chain(kin: ArmKinematics, q: Any, xp: Any) -> tuple[Any, Any, Any, Any]:
    """(tip pos (3,), tip rot (3, 3), joint anchors (n, 3), joint axes (n, 3)), world frame.

    Vectorised over the joints except for the n sequential 4 x 4 products, so the compiled
    program has a few dozen ops (it runs at every 1 kHz step).
    """
    dt = q.dtype
    n = kin.pos.shape[0]
    ax = xp.asarray(kin.axis, dt)
    K = np.cross(kin.axis[:, None, :], -np.eye(3)[None])  # (n, 3, 3) [a]_x
    K2 = K @ K
    K = xp.asarray(K, dt)
    s, c = xp.sin(q)[:, None, None], xp.cos(q)[:, None, None]
    Rq = xp.eye(3, dtype=dt) + s * K + (1 - c) * xp.asarray(K2, dt)  # Rodrigues, (n, 3, 3)
    a = xp.asarray(kin.anchor, dt)
    Aq = _homogeneous(Rq, a - (Rq * a[:, None, :]).sum(-1), xp)  # rotation about the anchor
    C = _homogeneous(xp.asarray(kin.rot, dt), xp.asarray(kin.pos, dt), xp)  # body offsets
    W = _homogeneous(xp.asarray(kin.base_rot, dt), xp.asarray(kin.base_pos, dt), xp)
    frames = []
    for k in range(n):
        F = _mm(W, C[k], xp)  # body k at q_k = 0
        frames.append(F)
        W = _mm(F, Aq[k], xp)
    F = xp.stack(frames)
    axes = (F[:, :3, :3] * ax[:, None, :]).sum(-1)
    anchors = (F[:, :3, :3] * a[:, None, :]).sum(-1) + F[:, :3, 3]
    tip = (W[:3, :3] * xp.asarray(kin.site_pos, dt)).sum(-1) + W[:3, 3]
    return tip, _mm(W[:3, :3], xp.asarray(kin.site_rot, dt), xp), anchors, axes


def forward_kinematics(kin: ArmKinematics, q: Any) -> tuple[Any, Any]:
    """Tip site position and orientation for joint angles q.

    Numpy in, numpy out (no jax dispatch); otherwise jax, jit/vmap-able and differentiable. The
    same formulas as MuJoCo's ``mj_kinematics`` for a hinge chain. The jax version carries its
    own derivative rule (``jax.custom_jvp``): the geometric Jacobian ``J_i = z_i x (p - o_i)``,
    ``dR = [w]_x R`` with ``w = sum_i z_i dq_i``, from one pass over the chain. Differentiating
    the chain itself instead (what ``jax.jacfwd`` would do, 7 tangents through 7 chained 3 x 3
    products) puts a few hundred tiny ops into every 1 kHz step, which on XLA:CPU cost more
    than ``mjx.step`` itself.

    Args:
        kin: :class:`ArmKinematics`.
        q: (n,) joint angles [rad].

    Returns:
        (pos (3,), rot (3, 3)): tip centre in world frame and the tip frame's axes as columns.
    """
    if isinstance(q, np.ndarray):
        return _chain(kin, q, np)[:2]

    @jax.custom_jvp
    def fk(q):
        return _chain(kin, q, jnp)[:2]

    @fk.defjvp
    def fk_jvp(primals, tangents):
        (q,), (dq,) = primals, tangents
        p, R, o, z = _chain(kin, q, jnp)
        w = (z * dq[:, None]).sum(0)  # (3,) angular velocity of the tip frame
        dp = jnp.cross(w, p) - (jnp.cross(z, o) * dq[:, None]).sum(0)  # sum dq_i z_i x (p - o_i)
        return (p, R), (dp, jnp.cross(w[:, None], R, axis=0))

    return fk(jnp.asarray(q, jnp.result_type(q, float)))


def arm_controller_params() -> ControllerParams:
    """Sliding-controller gains for the 7-joint arm of ``make_scene(..., "arm")`` (rad, N m).

    Use with :func:`~jaxgpis.sim.physics.config.arm_config`, which adds the tip gains the arm's
    PD is built from (``tip_stiffness`` 150 N/m, ``tip_damping`` 100 N s/m, see
    :func:`jaxgpis.sim.physics.core.pd`): here ``kp_joint`` 5 N m/rad and ``kd_joint``
    0.5 N m s/rad are only the null-space terms. The normal-velocity task presses with about
    ``tip_damping * v_n`` = 5 N at ``v_n`` 0.05 m/s, which the limit force loop (``k_f`` 0.3,
    ``k_i`` 5 / s, 5 N cap, as for the probe) brings to ``f_max`` = 3 N; the tangential reference
    leads by at most 4 x ``max_step`` = 2 cm, i.e. slides at up to ~150 x 0.02 / 100 = 0.03 m/s,
    slower than ``v_n`` so that contact lost at an edge is regained. ``k_orient`` 0.3 keeps the
    stick within a few degrees of vertical; ``k_limit`` 1 with a 0.15 rad margin keeps the joints
    off their limits.
    """
    return ControllerParams(
        k_p=1.0,
        k_d=1.0,
        k_n=1.0,
        v_n=0.05,
        w_posture=1e-3,
        k_orient=0.3,
        k_limit=1.0,
        limit_margin=0.15,
        kp_joint=5.0,
        kd_joint=0.5,
        gamma=0.9,
        f_max=3.0,
        k_f=0.3,
        k_i=5.0,
        f_int_max=5.0,
        max_step=0.005,
    )


def arm_ik(
    q: Array,
    pos_fn: Any,
    rot_fn: Any,
    normal_fn: Any,
    d: Array,
    params: ControllerParams,
    q_limits: tuple[Any, Any],
    *,
    tool_axis: Any = (0.0, 0.0, 1.0),
    tool_dir: Any = (0.0, 0.0, -1.0),
    max_substeps: int = 4,
) -> tuple[Array, Array, Array]:
    """Slow loop of the arm: eq. 11-16 tasks + joint limits + tool axis along ``tool_dir``.

    Args:
        q: (7,) joint angles.
        pos_fn: q -> (3,) tip centre; rot_fn: q -> (3, 3) tip frame.
        normal_fn: x -> (3,) estimated outward unit normal.
        d: (3,) exploration step (eq. 28), zeros to hold position tangentially.
        params: :class:`~jaxgpis.control.ControllerParams` (uses k_p, k_d, k_n, v_n, w_posture,
            k_orient, k_limit, limit_margin, max_step).
        q_limits: ((7,), (7,)) joint ranges.
        tool_axis: (3,) tool axis in the tip frame (the stick: +z).
        tool_dir: (3,) world direction it should point along (down).
        max_substeps: static sub-steps of the projected reference (eq. 16).

    Returns:
        (q* (7,), qdot* (7,), n (3,)): the IK references (eq. 18-19) and the normal used.
    """
    refs = sliding_ik(
        q,
        pos_fn,
        normal_fn,
        d,
        params,
        rot_fn=rot_fn,
        tool_axis=tool_axis,
        tool_dir=tool_dir,
        q_limits=q_limits,
        max_substeps=max_substeps,
    )
    return refs.q_star, refs.qdot_star, refs.n


def approach_direction(scene: Any, target: Any) -> np.ndarray:
    """(3,) unit direction from the home tip centre towards ``target`` (e.g. a surface point)."""
    import mujoco

    d = mujoco.MjData(scene.mj_model)
    d.qpos[:] = scene.home_qpos
    mujoco.mj_kinematics(scene.mj_model, d)
    v = np.asarray(target, np.float64) - d.site_xpos[scene.tip_site]
    return v / np.linalg.norm(v)


def first_surface_point(
    shape: Any, origin: Any, direction: Any, max_dist: float = 1.0, step: float = 5e-4
) -> np.ndarray:
    """(3,) first point along the ray ``origin + s direction`` where ``shape.sdf`` is <= 0.

    Sampled every ``step`` m up to ``max_dist`` (so it works for any shape, e.g. a bowl's inner
    wall seen from its axis); a handy approach target for
    :func:`~jaxgpis.sim.physics.config.arm_config`.

    Raises:
        ValueError: if the ray misses the shape within ``max_dist``.
    """
    o, v = np.asarray(origin, np.float64), np.asarray(direction, np.float64)
    v = v / np.linalg.norm(v)
    s = np.arange(0.0, max_dist, step)
    pts = o + s[:, None] * v
    inside = np.flatnonzero(np.asarray(shape.sdf_batch(pts)) <= 0)
    if not len(inside):
        raise ValueError(f"first_surface_point: the ray from {o} along {v} misses the shape")
    return pts[inside[0]]
