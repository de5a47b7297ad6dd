"""The compliant sliding controller of sec. V composed for one control tick.

Two loops (sec. V-B): :func:`sliding_ik` is the slow loop (100 Hz in the paper) that builds the
tasks from the current surface estimate and solves for (q*, qdot*) (eq. 11-19); :func:`sliding_pd`
is the fast loop (1 kHz) with the compliant PD law and the limit force controller (eq. 20-23).
:func:`sliding_control` runs both in one tick. Tasks built by :func:`sliding_ik`:

- position task x = pos(q), x_ref from :func:`projected_reference` (eq. 16), Kp = k_p (I - n n^T),
  Kd = k_d (I - n n^T) (eq. 12-14), ydot_ref = 0: position control in the tangent plane only;
- normal task (eq. 11) with Kp = 0, Kd = k_n and velocity reference v_n > 0, i.e. a velocity v_n
  along -n_F towards the object: it keeps contact and, when contact is lost, drives the probe back
  to the surface (the paper's recovery behaviour); in contact it presses with about kd_joint * v_n;
- optionally a tool-axis task (tool axis along -n_F, i.e. pointing into the surface) and a
  joint-limit barrier task;
- the posture regulariser (weight w_posture) inside :func:`ik_step`.
"""

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from jaxgpis.control.compliance import compliant_stiffness, pd_torque
from jaxgpis.control.ik import ik_step
from jaxgpis.control.limit_force import LimitForceState, limit_force_torque, limit_force_update
from jaxgpis.control.tangent import position_stiffness, projected_reference
from jaxgpis.control.tasks import Task, joint_limit_task, orientation_task
from jaxgpis.numerics import float_dtype, safe_unit, value_and_jacfwd

Fn = Callable[[Array], Array]


class ControllerParams(NamedTuple):
    """Gains of the sliding controller, a pytree (fields may be arrays, e.g. batched for vmap).

    Defaults suit a ~1 kg point probe in SI units (metres, newtons), with q the probe position;
    :func:`arm7_params` gives starting points for a 7-dof arm.

    Attributes:
        k_p: tangential importance/stiffness of the position task in the IK (eq. 14).
        k_d: tangential damping of the position task in the IK (eq. 19).
        k_n: importance of the normal velocity task (Kd of eq. 11's task).
        v_n: approach speed [m/s] along -n_F (> 0 presses/returns to the surface).
        w_posture: posture regulariser weight (eq. 18-19), > 0.
        k_orient: importance (Kp and Kd) of the tool-axis task, used only with ``rot_fn``.
        k_limit: importance (Kp and Kd) of the joint-limit task, used only with ``q_limits``.
        limit_margin: activation distance of the joint-limit barrier [rad or m].
        kp_joint: base joint stiffness Kp_base (eq. 21), scalar or (n,).
        kd_joint: joint damping Kd_hat (eq. 20), scalar or (n,).
        gamma: compliance weight along p = J^T n_F (eq. 22), in [0, 1].
        f_max: contact force limit [N].
        k_f: proportional gain of the limit force controller.
        k_i: integral rate of the limit force controller [1/s].
        f_sharpness: onset sharpness beta of the limit force controller [1/N].
        f_int_max: anti-windup cap of its integral [N].
        max_step: largest sub-step of the projected reference (eq. 16) [m].
    """

    k_p: ArrayLike = 1.0
    k_d: ArrayLike = 1.0
    k_n: ArrayLike = 1.0
    v_n: ArrayLike = 0.1
    w_posture: ArrayLike = 1e-3
    k_orient: ArrayLike = 0.1
    k_limit: ArrayLike = 1.0
    limit_margin: ArrayLike = 0.1
    kp_joint: ArrayLike = 100.0
    kd_joint: ArrayLike = 20.0
    gamma: ArrayLike = 0.9
    f_max: ArrayLike = 1.0
    k_f: ArrayLike = 1.0
    k_i: ArrayLike = 20.0
    f_sharpness: ArrayLike = 20.0
    f_int_max: ArrayLike = 20.0
    max_step: ArrayLike = 0.01


def arm7_params() -> ControllerParams:
    """Starting-point gains for a 7-dof torque-controlled arm (joint units: rad, N m)."""
    return ControllerParams(
        v_n=0.05,
        w_posture=1e-2,
        kp_joint=50.0,
        kd_joint=5.0,
        f_max=2.0,
        f_int_max=10.0,
    )


class IKRefs(NamedTuple):
    """Output of the slow loop: joint references and the geometry they were built from.

    Attributes:
        q_star: (n,) q* (eq. 18).
        qdot_star: (n,) qdot* (eq. 19).
        x: (3,) end-effector position.
        n: (3,) estimated unit normal at x.
        x_ref: (3,) projected position reference (eq. 16).
    """

    q_star: Array
    qdot_star: Array
    x: Array
    n: Array
    x_ref: Array


class PDInfo(NamedTuple):
    """Diagnostics of the fast loop.

    Attributes:
        kp_hat: (n, n) compliant joint stiffness (eq. 21).
        f_normal: () measured normal force n_F^T f [N].
        f_cmd: (3,) limit-force counter-force (world).
        u_f: (n,) its joint torques.
    """

    kp_hat: Array
    f_normal: Array
    f_cmd: Array
    u_f: Array


class SlidingInfo(NamedTuple):
    """Diagnostics of one :func:`sliding_control` tick: the fields of :class:`IKRefs` and
    :class:`PDInfo`."""

    q_star: Array
    qdot_star: Array
    x: Array
    n: Array
    x_ref: Array
    kp_hat: Array
    f_normal: Array
    f_cmd: Array
    u_f: Array


def sliding_ik(
    q: ArrayLike,
    pos_fn: Fn,
    normal_fn: Fn,
    d: ArrayLike | Fn,
    params: ControllerParams,
    *,
    rot_fn: Fn | None = None,
    tool_axis: ArrayLike = (0.0, 0.0, 1.0),
    tool_dir: ArrayLike | None = None,
    q_limits: tuple[ArrayLike, ArrayLike] | None = None,
    max_substeps: int = 4,
) -> IKRefs:
    """Slow loop: tasks from the surface estimate, then one IK step (eq. 11-19).

    Args:
        q: (n,) configuration.
        pos_fn: q -> (3,) end-effector position.
        normal_fn: x -> (3,) estimated outward unit normal (normalised again here).
        d: (3,) exploration direction (length = requested step) or a callable x -> (3,).
        params: :class:`ControllerParams`.
        rot_fn: optional q -> (3, 3) end-effector orientation; adds the tool-axis task.
        tool_axis: (3,) tool axis in the end-effector frame that should point into the surface.
        tool_dir: (3,) fixed world direction for the tool axis instead (e.g. straight down for
            a stick held vertical); None points it along ``-n``.
        q_limits: optional (q_min, q_max), each (n,); adds the joint-limit task.
        max_substeps: static sub-step count of :func:`projected_reference`.

    Returns:
        :class:`IKRefs`.
    """
    q = jnp.asarray(q)
    dt = float_dtype(q)
    q = q.astype(dt)
    p = ControllerParams(*(jnp.asarray(v, dt) for v in params))
    x = pos_fn(q)
    n = safe_unit(normal_fn(x))
    x_ref = projected_reference(x, d, normal_fn, p.max_step, max_substeps)
    # Eq. 11 with n_F held at its current value (same as normal_task, one normal evaluation fewer).
    tasks = [
        Task(pos_fn, x_ref, None, position_stiffness(n, p.k_p), position_stiffness(n, p.k_d)),
        Task(lambda qq: -jnp.dot(n, pos_fn(qq))[None], None, p.v_n, 0.0, p.k_n),
    ]
    if rot_fn is not None:
        target = -n if tool_dir is None else jnp.asarray(tool_dir, dt)
        tasks.append(
            Task(orientation_task(rot_fn, tool_axis), target, None, p.k_orient, p.k_orient)
        )
    if q_limits is not None:
        phi_lim = joint_limit_task(q_limits[0], q_limits[1], p.limit_margin)
        tasks.append(Task(phi_lim, jnp.zeros_like(q), None, p.k_limit, p.k_limit))
    sol = ik_step(q, tasks, posture_weight=p.w_posture)
    return IKRefs(sol.q_star, sol.qdot_star, x, n, x_ref)


def sliding_pd(
    q: ArrayLike,
    qdot: ArrayLike,
    q_star: ArrayLike,
    qdot_star: ArrayLike,
    state: LimitForceState,
    f_meas: ArrayLike,
    pos_fn: Fn,
    normal_fn: Fn,
    params: ControllerParams,
    dt: ArrayLike,
    *,
    n: ArrayLike | None = None,
) -> tuple[Array, LimitForceState, PDInfo]:
    """Fast loop: compliant PD (eq. 20-23) plus the limit force controller.

    Args:
        q, qdot: (n,) measured configuration and joint velocity.
        q_star, qdot_star: (n,) references from :func:`sliding_ik`.
        state: :class:`LimitForceState`.
        f_meas: (3,) measured contact force on the tip, world frame (along +n_F when pressing).
        pos_fn: q -> (3,) end-effector position.
        normal_fn: x -> (3,) estimated unit normal.
        params: :class:`ControllerParams`.
        dt: tick length of this loop [s] (for the limit-force integrator).
        n: optional (3,) normal at pos_fn(q), to skip evaluating ``normal_fn``.

    Returns:
        (u, new_state, info): u (n,) joint torques, :class:`PDInfo`.
    """
    q = jnp.asarray(q)
    dtype = float_dtype(q)
    q = q.astype(dtype)
    p = ControllerParams(*(jnp.asarray(v, dtype) for v in params))
    f_meas = jnp.asarray(f_meas, dtype)
    x, j_pos = value_and_jacfwd(pos_fn, q)
    n = safe_unit(normal_fn(x) if n is None else jnp.asarray(n, dtype))
    kp_hat = compliant_stiffness(p.kp_joint, j_pos, n, p.gamma)
    state, f_cmd = limit_force_update(
        state,
        f_meas,
        n,
        dt,
        f_max=p.f_max,
        k_f=p.k_f,
        k_i=p.k_i,
        sharpness=p.f_sharpness,
        z_max=p.f_int_max,
    )
    u_f = limit_force_torque(j_pos, f_cmd)
    u = pd_torque(q, qdot, q_star, qdot_star, kp_hat, p.kd_joint, u_f)
    f_normal = jnp.dot(n, f_meas)
    return u, state, PDInfo(kp_hat, f_normal, f_cmd, u_f)


def sliding_control(
    q: ArrayLike,
    qdot: ArrayLike,
    state: LimitForceState,
    pos_fn: Fn,
    normal_fn: Fn,
    d: ArrayLike | Fn,
    f_meas: ArrayLike,
    params: ControllerParams,
    dt: ArrayLike,
    *,
    rot_fn: Fn | None = None,
    tool_axis: ArrayLike = (0.0, 0.0, 1.0),
    q_limits: tuple[ArrayLike, ArrayLike] | None = None,
    max_substeps: int = 4,
) -> tuple[Array, LimitForceState, SlidingInfo]:
    """One tick of the full sliding controller: :func:`sliding_ik` then :func:`sliding_pd`.

    For the paper's two rates call the two halves separately (IK every 10th PD tick).

    Args:
        q, qdot: (n,) measured configuration and joint velocity.
        state: :class:`LimitForceState` (start with :func:`limit_force_init`).
        pos_fn: q -> (3,) end-effector position.
        normal_fn: x -> (3,) estimated outward unit normal.
        d: (3,) exploration direction or callable x -> (3,).
        f_meas: (3,) measured contact force on the tip (world frame, object on probe).
        params: :class:`ControllerParams`.
        dt: tick length [s].
        rot_fn, tool_axis, q_limits, max_substeps: see :func:`sliding_ik`.

    Returns:
        (u, new_state, info): u (n,) joint torques and :class:`SlidingInfo`.
    """
    refs = sliding_ik(
        q,
        pos_fn,
        normal_fn,
        d,
        params,
        rot_fn=rot_fn,
        tool_axis=tool_axis,
        q_limits=q_limits,
        max_substeps=max_substeps,
    )
    u, state, pd = sliding_pd(
        q, qdot, refs.q_star, refs.qdot_star, state, f_meas, pos_fn, normal_fn, params, dt, n=refs.n
    )
    return u, state, SlidingInfo(*refs, *pd)
