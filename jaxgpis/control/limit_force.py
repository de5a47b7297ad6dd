"""Limit force controller: lets motion run freely below a force limit and pushes back above it.

The paper (sec. V-C) uses the limit force controller of its ref. [16] without giving it; this is our
own design with the same contract: no switching between free and constrained motion.

Design. Let f be the measured contact force on the tip (3,), world frame, *exerted by the object on
the probe* (so it points out of the surface, along +n_F, while pressing), and f_n = n_F^T f the
normal force. With the excess e = f_n - f_max the controller commands a world-frame counter-force
along +n_F (away from the surface)

    f_cmd = (k_f * softplus_beta(e) + z) n_F,      softplus_beta(e) = log(1 + exp(beta e)) / beta,

where z is a one-sided integral of the excess with anti-windup,

    z <- clip(z + dt * k_i * e, 0, z_max).

Below the limit the proportional part is exponentially small (softplus_beta(-1 N) ~ exp(-beta)/beta)
and the integrator unwinds to and stays at 0, so the motion controller acts alone; above it the
proportional part reacts at once (impacts) and the integrator removes the remaining excess, so a
steady push F > f_max settles at f_n = f_max with z = F - f_max (as long as that is < z_max). The
clip to z >= 0 is the anti-windup in free space (z can only ever push back) and z_max bounds how
much motion command it may cancel. Joint torques are u_f = J_pos^T f_cmd (eq. 20).

Parameters (see :class:`jaxgpis.control.ControllerParams`): f_max [N] force limit; k_f [-]
proportional gain on the excess; k_i [1/s] integral rate (time constant of the force settling ~1/k_i
for a quasi-static contact); beta [1/N] sharpness of the onset (width ~1/beta); z_max [N] integral
cap. The integrator is meant to run at the fast PD rate with its dt.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from jaxgpis.numerics import float_dtype


class LimitForceState(NamedTuple):
    """State of the limit force controller.

    Attributes:
        integral: () integral counter-force z >= 0 [N].
    """

    integral: Array


def limit_force_init(dtype: jnp.dtype = float) -> LimitForceState:
    """Initial (zero) limit force state; pass the dtype of the measured force (and of q)."""
    return LimitForceState(jnp.zeros((), dtype))


def limit_force_update(
    state: LimitForceState,
    f_meas: ArrayLike,
    n: ArrayLike,
    dt: ArrayLike,
    *,
    f_max: ArrayLike = 1.0,
    k_f: ArrayLike = 1.0,
    k_i: ArrayLike = 20.0,
    sharpness: ArrayLike = 20.0,
    z_max: ArrayLike = 20.0,
) -> tuple[LimitForceState, Array]:
    """One tick of the limit force controller (module docstring has the design).

    Args:
        state: :class:`LimitForceState`.
        f_meas: (3,) measured contact force on the tip, world frame (points along +n when pressing).
        n: (3,) estimated outward unit normal n_F.
        dt: tick length [s].
        f_max: force limit [N].
        k_f: proportional gain on the smoothed excess.
        k_i: integral rate [1/s].
        sharpness: softplus sharpness beta [1/N].
        z_max: cap of the integral counter-force [N].

    Returns:
        (new_state, f_cmd): f_cmd (3,) world-frame counter-force along +n (0 below the limit).
    """
    f_meas = jnp.asarray(f_meas)
    dt_ = float_dtype(f_meas, n)  # the state follows the measurement's dtype
    f_meas, n = f_meas.astype(dt_), jnp.asarray(n, dt_)
    f_max, k_f, k_i, beta, z_max, dt = (
        jnp.asarray(v, dt_) for v in (f_max, k_f, k_i, sharpness, z_max, dt)
    )
    excess = jnp.dot(n, f_meas) - f_max
    z = jnp.clip(state.integral.astype(dt_) + dt * k_i * excess, 0, z_max)
    magnitude = k_f * jax.nn.softplus(beta * excess) / beta + z
    return LimitForceState(z), magnitude * n


def limit_force_torque(j_pos: ArrayLike, f_cmd: ArrayLike) -> Array:
    """Joint torques u_f = J_pos^T f_cmd of a world-frame force at the end-effector.

    Args:
        j_pos: (3, n) position Jacobian.
        f_cmd: (3,) force.

    Returns:
        (n,) torques.
    """
    j_pos = jnp.asarray(j_pos)
    return j_pos.T @ jnp.asarray(f_cmd, j_pos.dtype)
