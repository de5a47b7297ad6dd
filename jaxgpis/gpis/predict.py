"""Posterior prediction of the GPIS (paper eq. 2-6): mean, variance, their gradients, normals.

With ``v = L^{-1} kappa(x)``:

* mean:      ``mu(x) = m(x) + kappa(x)^T L^{-T} w`` (one back-solve per call, shared by ``vmap``),
* variance:  ``V(x) = k(x, x) - ||L^{-1} kappa(x)||^2``,
* joint:     ``mu = m(x) + v.w`` and ``V = k - v.v`` (see :func:`predict`).

``m(x)`` is the constant ``params.prior_mean`` or the state's prior mean function
(``state.prior``, see :func:`prior_at`); it does not change the variance. Single-point
functions, batched with ``vmap``; gradients and Hessians are autodiff of them (through ``m``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from jaxgpis.gpis.factor import forward_solve, prior_rows, valid_mask, weights
from jaxgpis.gpis.types import GPISState
from jaxgpis.kernels import functional_covariance, kernel_vector
from jaxgpis.priors import prior_mean

__all__ = [
    "kappa",
    "kappa_matrix",
    "mean",
    "mean_grad",
    "mean_hessian",
    "mean_with_weights",
    "normal",
    "predict",
    "prior_at",
    "variance",
    "variance_grad",
]


def kappa(state: GPISState, x: jax.Array) -> jax.Array:
    """Cross-covariance ``kappa(x) = (k(x, x_i))_i`` over the buffer, zero in the padding.

    Args:
        state: the GPIS state.
        x: ``(d,)`` query point.

    Returns:
        ``(cap,)`` vector.
    """
    p = state.params
    if state.coef is None:
        k = kernel_vector(p.kernel_fn, x, state.X, p.length_scale)
    else:
        k = functional_covariance(p.kernel_fn, state.X, state.coef, x[None], None, p.length_scale)
        k = k[:, 0]
    return jnp.where(valid_mask(state), k, 0.0)


def kappa_matrix(state: GPISState, Xq: jax.Array) -> jax.Array:
    """``(cap, m)`` cross-covariances of the buffer with ``(m, d)`` queries, zero in the padding."""
    p = state.params
    K = functional_covariance(p.kernel_fn, state.X, state.coef, Xq, None, p.length_scale)
    return jnp.where(valid_mask(state)[:, None], K, 0.0)


def prior_at(state: GPISState, x: jax.Array) -> jax.Array:
    """Prior mean ``m(x)`` at one ``(d,)`` point: ``params.prior_mean`` or ``state.prior``'s."""
    if state.prior is None:
        return state.params.prior_mean
    return prior_mean(state.prior, x)


def mean_with_weights(state: GPISState, b: jax.Array, x: jax.Array) -> jax.Array:
    """Posterior mean (eq. 2) at ``x`` given precomputed :func:`weights` ``b``."""
    return prior_at(state, x) + jnp.dot(kappa(state, x), b)


def mean(state: GPISState, x: jax.Array) -> jax.Array:
    """Posterior mean ``mu_F(x) = m(x) + kappa(x)^T G^{-1}(Y - m_rows)`` (eq. 2) at one point.

    ``x`` is ``(d,)``; ``m`` is the prior mean (:func:`prior_at`), ``m_rows`` that of the data
    rows (:func:`~jaxgpis.gpis.prior_rows`).
    """
    return mean_with_weights(state, weights(state), x)


def variance(state: GPISState, x: jax.Array) -> jax.Array:
    """Posterior variance ``V_F(x) = k(x, x) - kappa^T G^{-1} kappa`` (eq. 3), clamped at 0."""
    p = state.params
    v = forward_solve(state, kappa(state, x))
    return jnp.maximum(p.kernel_fn(x, x, p.length_scale) - jnp.dot(v, v), 0.0)


def predict(state: GPISState, Xq: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Mean and variance at a batch of points with one multi-right-hand-side solve.

    Args:
        state: the GPIS.
        Xq: ``(m, d)`` query points.

    Returns:
        ``(mean, variance)``, each ``(m,)``. Memory is ``O(cap * m)``: chunk large batches.
    """
    p = state.params
    K = kappa_matrix(state, Xq)
    V = forward_solve(state, K)
    kxx = jax.vmap(lambda x: p.kernel_fn(x, x, p.length_scale))(Xq)
    m = p.prior_mean if state.prior is None else prior_rows(p, state.prior, Xq)
    mu = m + V.T @ state.w
    var = jnp.maximum(kxx - jnp.sum(V * V, axis=0), 0.0)
    return mu, var


def mean_grad(state: GPISState, x: jax.Array) -> jax.Array:
    """Gradient of the mean ``g_F(x)`` (eq. 4) by autodiff, ``(d,)``."""
    return jax.grad(mean, argnums=1)(state, x)


def _safe_normalize(g: jax.Array) -> jax.Array:
    # Not numerics.safe_unit: the threshold is on the squared norm at finfo.tiny (so a subnormal
    # |g|^2 gives 0, not a direction from a subnormal), and the scaling is one rsqrt.
    n2 = jnp.dot(g, g)
    ok = n2 > jnp.finfo(g.dtype).tiny
    return jnp.where(ok, g * lax.rsqrt(jnp.where(ok, n2, 1.0)), 0.0)


def normal(state: GPISState, x: jax.Array) -> jax.Array:
    """Surface normal ``n_F = g_F / ||g_F||`` (eq. 5), pointing outwards (towards free space).

    Returns zeros where the gradient vanishes (e.g. far from all data), never NaN.
    """
    return _safe_normalize(mean_grad(state, x))


def variance_grad(state: GPISState, x: jax.Array) -> jax.Array:
    """Gradient of the variance (eq. 6) by autodiff, ``(d,)``."""
    return jax.grad(variance, argnums=1)(state, x)


def mean_hessian(state: GPISState, x: jax.Array) -> jax.Array:
    """Hessian of the mean ``(d, d)`` (surface curvature is its projection on the tangent plane)."""
    return jax.hessian(mean, argnums=1)(state, x)
