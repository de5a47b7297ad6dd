"""Task maps phi(q) -> y for the tangent-space IK (paper sec. V-A, eq. 11).

A task map is any differentiable function ``phi(q) -> y`` from the configuration q (n,) to a task
vector y (d,); the IK (:func:`jaxgpis.control.ik_step`) differentiates it with ``jax.jacfwd``. A
*task* is the tuple ``(phi, y_ref, ydot_ref, Kp, Kd)`` (:class:`Task`), with importance matrices
Kp, Kd (d, d) that may also be given as scalars or (d,) diagonals.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

TaskMap = Callable[[Array], Array]
NormalFn = Callable[[Array], Array]


class Task(NamedTuple):
    """One IK task (eq. 17): a task map with references and importance (stiffness/damping) matrices.

    Attributes:
        phi: task map ``phi(q) -> y`` with q (n,) and y (d,).
        y_ref: (d,) position reference, or None for "no position goal" (the current value).
        ydot_ref: (d,) velocity reference, or None for zero.
        kp: stiffness/importance Kp of the position term: scalar, (d,) diagonal or (d, d).
        kd: damping/importance Kd of the velocity term: scalar, (d,) diagonal or (d, d).
    """

    phi: TaskMap
    y_ref: Any = None
    ydot_ref: Any = None
    kp: Any = 0.0
    kd: Any = 0.0


def normal_task(pos_fn: TaskMap, normal_fn: NormalFn) -> TaskMap:
    """The 1-D contact-maintaining task phi_n(q) = -n_F(x)^T x with x = pos_fn(q) (eq. 11).

    Choice: n_F is evaluated at the current position but held constant for differentiation
    (``jax.lax.stop_gradient``), so the Jacobian is J_n = -n_F(x)^T J_pos. The paper's intent is a
    velocity reference *along the estimated normal* (ydot_n = -n_F^T xdot): with the full
    derivative the curvature term (dn_F/dx)^T x would mix in tangential motion and would depend on
    the origin of the world frame. A positive velocity reference moves the tip along -n_F, i.e.
    towards the object.

    Args:
        pos_fn: end-effector position map q (n,) -> x (3,).
        normal_fn: estimated outward unit surface normal x (3,) -> n_F (3,).

    Returns:
        phi_n: q (n,) -> (1,).
    """

    def phi_n(q: Array) -> Array:
        x = pos_fn(q)
        n = jax.lax.stop_gradient(normal_fn(x))
        return -jnp.dot(n, x)[None]

    return phi_n


def position_task(pos_fn: TaskMap) -> TaskMap:
    """The end-effector position task x = phi_pos(q) (3,); it is ``pos_fn`` itself (sec. V-A.2)."""
    return pos_fn


def posture_task() -> TaskMap:
    """The posture task phi(q) = q (n,), used as the IK regulariser with y_ref = q0 (sec. V-B)."""
    return lambda q: q


def joint_limit_task(
    q_min: ArrayLike,
    q_max: ArrayLike,
    margin: ArrayLike = 0.1,
    sharpness: ArrayLike | None = None,
) -> TaskMap:
    """A smooth barrier vector that is ~0 away from the joint limits and grows near them.

    phi_i(q) = [softplus(beta (q_min_i + m - q_i)) + softplus(beta (q_i - q_max_i + m))] / beta,
    a smoothed hinge that becomes active within the margin m of a limit and grows linearly (slope 1)
    beyond it. Use it with y_ref = 0 (the default None means "current value", so pass zeros) and a
    scalar importance Kp = Kd = k: its Gauss-Newton step pushes joints back inside [q_min + m,
    q_max - m]. Away from the limits its value and slope decay like exp(-beta * distance).

    Args:
        q_min: (n,) lower joint limits.
        q_max: (n,) upper joint limits.
        margin: activation distance m from each limit (rad or m), scalar or (n,).
        sharpness: softplus sharpness beta (1/rad); default 10 / margin.

    Returns:
        phi_lim: q (n,) -> (n,) nonnegative penalty vector.
    """

    def phi_lim(q: Array) -> Array:
        dt = q.dtype
        lo, hi, m = (jnp.asarray(v, dt) for v in (q_min, q_max, margin))
        beta = 10.0 / m if sharpness is None else jnp.asarray(sharpness, dt)
        below = jax.nn.softplus(beta * (lo + m - q)) / beta
        above = jax.nn.softplus(beta * (q - hi + m)) / beta
        return below + above

    return phi_lim


def orientation_task(
    rot_fn: Callable[[Array], Array], axis: ArrayLike = (0.0, 0.0, 1.0)
) -> TaskMap:
    """Direction of a tool axis in world coordinates, y = R(q) a (3,).

    With y_ref = d (unit) the task asks the tool axis a (default the z axis of the end-effector
    frame) to point along the world direction d; in the sliding controller d = -n_F, i.e. the probe
    points into the estimated surface (Fig. 2). Rotation about the axis is left free.

    Args:
        rot_fn: end-effector orientation q (n,) -> R (3, 3), columns are the frame axes in world.
        axis: (3,) tool axis in the end-effector frame.

    Returns:
        phi_axis: q (n,) -> (3,).
    """

    def phi_axis(q: Array) -> Array:
        rot = rot_fn(q)
        return rot @ jnp.asarray(axis, rot.dtype)

    return phi_axis
