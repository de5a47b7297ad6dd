"""Greedy exploration: the projected-gradient step of eq. 28 (paper sec. VI-A)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxgpis import gpis
from jaxgpis.acquisition import Acquisition, variance
from jaxgpis.gpis import GPISState
from jaxgpis.numerics import tangent_projector  # eq. 15, shared with the controller


def _gradient_and_normal(
    state: GPISState, x: jax.Array, acquisition: Acquisition
) -> tuple[jax.Array, jax.Array]:
    """``(grad a(x), n_F(x))``. For the default variance acquisition both come from one pass
    over the factor (:func:`jaxgpis.gpis.point_jets`) instead of three solves by autodiff."""
    if acquisition is variance:
        j = gpis.point_jets(state, x)
        return j.variance_grad, j.normal
    return jax.grad(acquisition, argnums=1)(state, x), gpis.normal_or_zero(state, x)


def projected_gradient(
    state: GPISState, x: jax.Array, acquisition: Acquisition = variance
) -> tuple[jax.Array, jax.Array]:
    """``(P_{n_F}(x) grad a(x), n_F(x))``: the acquisition gradient in the tangent plane."""
    g, n = _gradient_and_normal(state, x, acquisition)
    return tangent_projector(n) @ g, n


def greedy_direction(
    state: GPISState,
    x: jax.Array,
    acquisition: Acquisition = variance,
    alpha: float = 0.04,
    fallback: jax.Array | None = None,
    rel_tol: float = 1e-3,
    normal: jax.Array | None = None,
) -> jax.Array:
    """The optimal one-step query path direction ``d* = alpha P grad a / ||P grad a||`` (eq. 28).

    ``d*`` is tangent to the estimated surface at ``x``, has length ``alpha`` and, to first
    order, increases the acquisition fastest among such steps.

    Args:
        state: the GPIS.
        x: ``(3,)`` current probe position (on the estimated surface).
        acquisition: ``a(state, x)``; default the variance (eq. 9).
        alpha: step length (the paper's 0.04 m).
        fallback: ``(3,)`` direction used where the projected gradient vanishes (e.g. the
            previous step); it is projected onto the tangent plane too. Default: zeros.
        rel_tol: the projected gradient counts as vanishing below ``rel_tol * ||grad a||``
            (e.g. right after the first contact, when the data lie on one line and the variance
            gradient is parallel to the normal; rounding then leaves an arbitrary direction).
        normal: ``(3,)`` unit normal of the tangent plane to project onto; default the GPIS
            normal ``n_F(x)`` (eq. 28). A robot that measures the contact normal may pass it.

    Returns:
        ``(3,)`` step; zeros if both the projected gradient and the fallback vanish.
    """
    g, n = _gradient_and_normal(state, x, acquisition)
    return _direction(g, n, alpha, fallback, rel_tol, normal)


def add_and_greedy(
    state: GPISState,
    x: jax.Array,
    y,
    alpha: float = 0.04,
    fallback: jax.Array | None = None,
    rel_tol: float = 1e-3,
    normal: jax.Array | None = None,
) -> tuple[GPISState, jax.Array]:
    """Add the observation ``(x, y)`` and take the greedy step (eq. 28, variance acquisition)
    from ``x`` on the updated model: ``(state, d*)`` with one pass over the factor.

    Equal, up to rounding, to ``s = gpis.add(state, x, y)`` followed by
    ``greedy_direction(s, x, alpha=alpha, ...)`` -- the robot's update loop (add the contact it
    is at, steer from it) -- but the add and the jets at ``x`` share one multi-column solve
    (:func:`jaxgpis.gpis.add_with_jets`), half the memory traffic of the two calls at large
    ``n``. A rejected observation leaves the state unchanged but for its status (as
    :func:`jaxgpis.gpis.add`) and the step is that of the unchanged model. Arguments after
    ``y`` are :func:`greedy_direction`'s. Jit it with the state donated.
    """
    state, j = gpis.add_with_jets(state, x, y)
    return state, _direction(j.variance_grad, j.normal, alpha, fallback, rel_tol, normal)


def _direction(g, n, alpha, fallback, rel_tol, normal) -> jax.Array:
    n = n if normal is None else normal
    P = tangent_projector(n)
    pg = P @ g
    norm = jnp.linalg.norm(pg)
    tiny = jnp.finfo(pg.dtype).eps ** 0.75
    fb = jnp.zeros_like(pg) if fallback is None else P @ fallback
    use = jnp.where(norm > jnp.maximum(rel_tol * jnp.linalg.norm(g), tiny), pg, fb)
    un = jnp.linalg.norm(use)
    return jnp.where(un > tiny, alpha * use / jnp.where(un > tiny, un, 1.0), 0.0)
