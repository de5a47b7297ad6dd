"""Acquisition functions (paper sec. IV and VI-C/D), composable and differentiable.

An acquisition is a function ``a(state, x) -> scalar`` of the GPIS state and one point; its
gradient is ``jax.grad(a, argnums=1)``. Potentials (eq. 31) are functions ``P(x) -> scalar`` of the
point alone, ``P <= 0``, ``P = 0`` inside the allowed region, and C^1; :func:`penalized` adds them.

    a = acquisition.penalized(acquisition.variance, acquisition.height_limit(0.56, c=100.0))
    d = strategies.greedy_direction(state, x, a, alpha=0.04)
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis import gpis
from jaxgpis.gpis import GPISState

Acquisition = Callable[[GPISState, jax.Array], jax.Array]
Potential = Callable[[jax.Array], jax.Array]


def variance(state: GPISState, x: jax.Array) -> jax.Array:
    """The variance acquisition ``a(x) = V_F(x)`` (eq. 9): explore where the model is unsure."""
    return gpis.variance(state, x)


#: ``surface_std``'s default gradient floor (1/m)
SURFACE_STD_GRAD_FLOOR = 0.5


def surface_std(
    state: GPISState, x: jax.Array, grad_floor: float = SURFACE_STD_GRAD_FLOOR
) -> jax.Array:
    """Level-set position uncertainty ``a(x) = sqrt(V_F(x)) / max(|grad mu_F(x)|, g0)`` (m).

    Near the estimated surface the zero level set moves by ``delta = -f / |grad mu|`` when the
    field changes by ``f`` (first order), so ``sigma / |grad mu|`` is the standard deviation of
    the surface's position along its normal: how far the true surface could be from the mean's
    zero set at ``x``. Unlike the variance (eq. 9) it is large where the mean is flat -- the
    bulges and lids of the estimate far from the data, where the worst-case (Hausdorff) error
    lives -- and it is comparable between models with different kernel amplitudes. The floor
    ``grad_floor`` (1/m) keeps it finite where the gradient vanishes.
    """
    v = gpis.variance(state, x)
    g = gpis.mean_grad(state, x)
    g2 = jnp.dot(g, g)
    floor = jnp.asarray(grad_floor, v.dtype)
    return jnp.sqrt(v + jnp.finfo(v.dtype).tiny) * jax.lax.rsqrt(jnp.maximum(g2, floor**2))


def normal_finding(n_desired) -> Acquisition:
    """Normal-finding acquisition ``a(x) = <n_d, n_F(x)> / ||n_d||`` (eq. 30), in ``[-1, 1]``.

    Args:
        n_desired: ``(3,)`` desired outward surface normal (need not be unit length).

    Returns:
        ``a(state, x)``. It reaches 1 where the estimated normal equals ``n_d / ||n_d||``.
    """
    # a host vector, validated with numpy so that building the acquisition inside jit works
    n_np = np.asarray(n_desired, dtype=np.float64)
    if n_np.shape != (3,) or not np.all(np.isfinite(n_np)) or np.linalg.norm(n_np) == 0:
        raise ValueError(
            f"normal_finding: n_desired must be a finite non-zero (3,) vector, got {n_desired!r}"
        )
    n_unit = n_np / np.linalg.norm(n_np)

    def acquisition(state: GPISState, x: jax.Array) -> jax.Array:
        # 0 where the normal is undefined (gpis.normal is NaN there), with a zero gradient
        return jnp.dot(jnp.asarray(n_unit, state.dtype), gpis.normal_or_zero(state, x))

    return acquisition


def height_limit(z_limit: float, c: float = 100.0) -> Potential:
    """The height potential of eq. 32: ``-c (x_3 - z_limit)^2`` below ``z_limit``, else 0.

    It is C^1 (value and slope vanish at ``z_limit``), so the greedy gradient stays continuous.
    """
    if c < 0:
        raise ValueError(f"height_limit: c must be >= 0, got {c}")

    def potential(x: jax.Array) -> jax.Array:
        below = jnp.minimum(x[2] - z_limit, 0.0)
        return -c * below**2

    return potential


def box_limit(lower, upper, c: float = 100.0) -> Potential:
    """Quadratic penalty outside an axis-aligned box (a generalisation of eq. 32 to all axes)."""
    lo, hi = jnp.asarray(lower), jnp.asarray(upper)

    def potential(x: jax.Array) -> jax.Array:
        out = jnp.minimum(x - lo, 0.0) ** 2 + jnp.maximum(x - hi, 0.0) ** 2
        return -c * jnp.sum(out)

    return potential


def penalized(acquisition: Acquisition, *potentials: Potential) -> Acquisition:
    """``a~(x) = a(x) + sum_k P_k(x)`` (eq. 31): any user-supplied C^1 penalties restrict the range.

    Args:
        acquisition: base acquisition ``a(state, x)``.
        *potentials: functions ``P(x) -> scalar``, ``<= 0`` where the robot should not go.
    """
    for p in potentials:
        if not callable(p):
            raise ValueError(f"penalized: potentials must be callables P(x), got {p!r}")

    def total(state: GPISState, x: jax.Array) -> jax.Array:
        a = acquisition(state, x)
        for p in potentials:
            a = a + p(x).astype(a.dtype)
        return a

    return total


def value_and_grad(acquisition: Acquisition, state: GPISState, x: jax.Array):
    """``(a(x), grad a(x))`` by autodiff."""
    return jax.value_and_grad(acquisition, argnums=1)(state, x)
