"""Mean, variance, their gradients and the normal at one point from one pass over the factor.

The greedy step (eq. 28) needs the variance gradient and the normal at the probe. Through
autodiff of :func:`~jaxgpis.gpis.variance` and :func:`~jaxgpis.gpis.normal` that is three
triangular solves over the ``n x n`` factor (``L^{-1} kappa``, its transpose for the gradient,
and the weights ``L^{-T} w`` of the mean). With ``v = L^{-1} kappa(x)`` and
``U = L^{-1} J`` (``J = d kappa / dx``, ``(cap, d)``) everything follows from one solve with
``d + 1`` right-hand sides, which the native kernel does in one pass over the factor:

* ``mu = m(x) + v . w``,        ``grad mu = grad m(x) + U^T w``,
* ``V = k(x, x) - v . v``,      ``grad V = grad_x k(x, x) - 2 U^T v``,

since ``kappa^T G^{-1} (y - m) = (L^{-1} kappa) . (L^{-1} (y - m))``. The results equal those of
:func:`~jaxgpis.gpis.mean`, :func:`~jaxgpis.gpis.mean_grad`, :func:`~jaxgpis.gpis.variance`,
:func:`~jaxgpis.gpis.variance_grad` and :func:`~jaxgpis.gpis.normal_or_zero` up to rounding
(tested); a NaN query or bad hyperparameters give NaN (a zero normal), as they do.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxgpis.gpis.factor import forward_solve
from jaxgpis.gpis.predict import kappa, normal_rtol, prior_at
from jaxgpis.gpis.types import GPISState
from jaxgpis.gpis.validate import check_points, params_ok
from jaxgpis.numerics import nan_unless_finite

__all__ = ["PointJets", "point_jets"]


class PointJets(NamedTuple):
    """First-order quantities of the posterior at one point (see :func:`point_jets`)."""

    mean: jax.Array  #: ``()`` posterior mean (eq. 2)
    mean_grad: jax.Array  #: ``(d,)`` its gradient (eq. 4)
    variance: jax.Array  #: ``()`` posterior variance (eq. 3), clamped at 0
    variance_grad: jax.Array  #: ``(d,)`` its gradient (eq. 6)
    normal: jax.Array  #: ``(d,)`` unit normal (eq. 5), zeros where it is undefined


def _unit(g: jax.Array, scale: jax.Array) -> jax.Array:
    # gpis.normal_or_zero's rule: zero where |g| <= normal_rtol * (size of the terms of g) or
    # below finfo.tiny, one rsqrt otherwise
    n2 = jnp.dot(g, g)
    size = jnp.sqrt(lax.stop_gradient(n2))
    ok = (size > normal_rtol(g.dtype) * lax.stop_gradient(scale)) & (n2 > jnp.finfo(g.dtype).tiny)
    return jnp.where(ok, g * lax.rsqrt(jnp.where(ok, n2, 1.0)), 0.0)


def point_jets(state: GPISState, x: jax.Array) -> PointJets:
    """Mean, variance, their gradients and the normal at ``x`` with one multi-column solve.

    Args:
        state: the GPIS.
        x: ``(d,)`` query point.

    Returns:
        A :class:`PointJets`. Jittable and vmappable over points (a batch of points becomes
        more columns of the same solve, see :mod:`jaxgpis.gpis.triangular`).
    """
    x = check_points(x, state.dim, "point_jets", batch=False, name="x")
    x = x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(state.dtype)
    p = state.params
    k = kappa(state, x)
    J = jax.jacfwd(lambda x: kappa(state, x))(x)  # (cap, d), zero in the padding
    VU = forward_solve(state, jnp.concatenate([k[:, None], J], axis=1))
    v, U = VU[:, 0], VU[:, 1:]
    m, dm = jax.value_and_grad(lambda x: prior_at(state, x).astype(x.dtype))(x)
    kxx, dkxx = jax.value_and_grad(lambda x: p.kernel_fn(x, x, p.length_scale))(x)
    mu = m + jnp.dot(v, state.w)
    g_mu = dm + U.T @ state.w
    raw = kxx - jnp.dot(v, v)
    g_raw = dkxx - 2.0 * (U.T @ v)
    # d max(raw, 0): as jnp.maximum differentiates (half the gradient at a tie)
    scale = jnp.where(raw > 0, 1.0, jnp.where(raw == 0, 0.5, 0.0)).astype(raw.dtype)
    # the size of the terms U^T w is summed from (in the whitened basis: the same round-off
    # argument as gpis.normal_rtol's, the threshold of gpis.normal up to its basis)
    terms = jnp.sqrt(jnp.dot(dm, dm)) + jnp.dot(jnp.abs(state.w), jnp.sqrt(jnp.sum(U * U, axis=1)))
    # NaN everywhere for a non-finite x or bad hyperparameters, as the predict functions
    bad_params = jnp.where(params_ok(p), 0.0, jnp.nan).astype(x.dtype)
    nan = nan_unless_finite(jnp.append(jnp.ravel(x), bad_params))
    n = _unit(g_mu, terms)
    return PointJets(
        mu + nan,
        g_mu + nan,
        jnp.maximum(raw, 0.0) + nan,
        scale * g_raw + nan,
        jnp.where(jnp.isfinite(nan), n, 0.0),
    )
