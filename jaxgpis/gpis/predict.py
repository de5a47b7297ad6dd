"""Posterior prediction of the GPIS (paper eq. 2-6): mean, variance, their gradients, normals.

With ``v = L^{-1} kappa(x)``:

* mean:      ``mu(x) = m(x) + kappa(x)^T L^{-T} w`` (one back-solve per call, shared by ``vmap``),
* variance:  ``V(x) = k(x, x) - ||L^{-1} kappa(x)||^2``,
* joint:     ``mu = m(x) + v.w`` and ``V = k - v.v`` (see :func:`predict`).

``m(x)`` is the constant ``params.prior_mean`` or the state's prior mean function
(``state.prior``, see :func:`prior_at`); it does not change the variance. Single-point
functions, batched with ``vmap``; gradients and Hessians are autodiff of them (through ``m``).

Reliability contract:

* shapes: a single-point function takes one ``(d,)`` point with the state's ``d`` and a batch
  function ``(m, d)`` points; anything else raises :class:`~jaxgpis.GPISError` naming the
  argument and the expected shape (shapes are static, so this also holds inside ``jit``);
* a query with a NaN or inf coordinate gives NaN in the mean, the variance, the normal and
  every derivative (never a finite number that ignores it, e.g. the prior far from the data),
  and so does any query of a state whose hyperparameters are out of range (traced ones,
  ``status = BAD_PARAMS`` / ``BAD_PRIOR``);
* :func:`normal` is NaN where it is undefined: where ``|grad mu(x)|`` is at most
  :func:`normal_rtol` times the size of the terms it is summed from (round-off), e.g. far from
  all data or at a symmetry point; :func:`normal_or_zero` gives zeros there instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from jaxgpis.gpis.factor import forward_solve, prior_rows, valid_mask, weights
from jaxgpis.gpis.types import GPISError, GPISState
from jaxgpis.gpis.validate import check_points, params_ok
from jaxgpis.kernels import functional_covariance, kernel_vector
from jaxgpis.numerics import nan_unless_finite
from jaxgpis.priors import prior_mean

__all__ = [
    "kappa",
    "kappa_matrix",
    "mean",
    "mean_grad",
    "mean_hessian",
    "mean_with_weights",
    "normal",
    "normal_or_zero",
    "normal_rtol",
    "predict",
    "prior_at",
    "variance",
    "variance_grad",
]


def _point(state: GPISState, x, where: str) -> jax.Array:
    x = check_points(x, state.dim, where, batch=False, name="x")
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(state.dtype)


def _guard(state: GPISState, x: jax.Array) -> jax.Array:
    """0, or NaN (with NaN derivatives) for a non-finite query or bad hyperparameters."""
    bad_params = jnp.where(params_ok(state.params), 0.0, jnp.nan)
    return nan_unless_finite(jnp.append(jnp.ravel(x), bad_params.astype(x.dtype)))


def kappa(state: GPISState, x: jax.Array) -> jax.Array:
    """Cross-covariance ``kappa(x) = (k(x, x_i))_i`` over the buffer, zero in the padding.

    Args:
        state: the GPIS state.
        x: ``(d,)`` query point.

    Returns:
        ``(cap,)`` vector.
    """
    x = _point(state, x, "kappa")
    p = state.params
    if state.coef is None:
        k = kernel_vector(p.kernel_fn, x, state.X, p.length_scale)
    else:
        k = functional_covariance(p.kernel_fn, state.X, state.coef, x[None], None, p.length_scale)
        k = k[:, 0]
    return jnp.where(valid_mask(state), k, 0.0)


def kappa_matrix(state: GPISState, Xq: jax.Array) -> jax.Array:
    """``(cap, m)`` cross-covariances of the buffer with ``(m, d)`` queries, zero in the padding."""
    Xq = check_points(Xq, state.dim, "kappa_matrix", batch=True, name="Xq")
    Xq = Xq if jnp.issubdtype(Xq.dtype, jnp.floating) else Xq.astype(state.dtype)
    p = state.params
    K = functional_covariance(p.kernel_fn, state.X, state.coef, Xq, None, p.length_scale)
    return jnp.where(valid_mask(state)[:, None], K, 0.0)


def prior_at(state: GPISState, x: jax.Array) -> jax.Array:
    """Prior mean ``m(x)`` at one ``(d,)`` point: ``params.prior_mean`` or ``state.prior``'s."""
    x = _point(state, x, "prior_at")
    if state.prior is None:
        return state.params.prior_mean
    return prior_mean(state.prior, x)


def mean_with_weights(state: GPISState, b: jax.Array, x: jax.Array) -> jax.Array:
    """Posterior mean (eq. 2) at one ``(d,)`` point ``x`` given :func:`weights` ``b``."""
    x = _point(state, x, "mean_with_weights")
    b = jnp.asarray(b)
    if b.shape != (state.capacity,):
        raise GPISError(f"mean_with_weights: b must have shape ({state.capacity},), got {b.shape}")
    return prior_at(state, x) + jnp.dot(kappa(state, x), b) + _guard(state, x)


def mean(state: GPISState, x: jax.Array) -> jax.Array:
    """Posterior mean ``mu_F(x) = m(x) + kappa(x)^T G^{-1}(Y - m_rows)`` (eq. 2) at one point.

    ``x`` is ``(d,)``; ``m`` is the prior mean (:func:`prior_at`), ``m_rows`` that of the data
    rows (:func:`~jaxgpis.gpis.prior_rows`). NaN for a NaN/inf ``x``.
    """
    return mean_with_weights(state, weights(state), _point(state, x, "mean"))


def variance(state: GPISState, x: jax.Array) -> jax.Array:
    """Posterior variance ``V_F(x) = k(x, x) - kappa^T G^{-1} kappa`` (eq. 3), clamped at 0.

    ``x`` is one ``(d,)`` point; NaN for a NaN/inf ``x``.
    """
    x = _point(state, x, "variance")
    p = state.params
    v = forward_solve(state, kappa(state, x))
    kxx = p.kernel_fn(x, x, p.length_scale)
    return jnp.maximum(kxx - jnp.dot(v, v), 0.0) + _guard(state, x)


def predict(state: GPISState, Xq: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Mean and variance at a batch of points with one multi-right-hand-side solve.

    Args:
        state: the GPIS.
        Xq: ``(m, d)`` query points.

    Returns:
        ``(mean, variance)``, each ``(m,)``, NaN at the rows with a NaN/inf coordinate. Memory
        is ``O(cap * m)``: chunk large batches.

    Raises:
        GPISError: ``Xq`` is not ``(m, d)`` with the state's ``d`` (also inside ``jit``).
    """
    Xq = check_points(Xq, state.dim, "predict", batch=True, name="Xq")
    Xq = Xq if jnp.issubdtype(Xq.dtype, jnp.floating) else Xq.astype(state.dtype)
    p = state.params
    K = kappa_matrix(state, Xq)
    V = forward_solve(state, K)
    kxx = jax.vmap(lambda x: p.kernel_fn(x, x, p.length_scale))(Xq)
    m = p.prior_mean if state.prior is None else prior_rows(p, state.prior, Xq)
    guard = jax.vmap(lambda x: _guard(state, x))(Xq)
    mu = m + V.T @ state.w + guard
    var = jnp.maximum(kxx - jnp.sum(V * V, axis=0), 0.0) + guard
    return mu, var


def mean_grad(state: GPISState, x: jax.Array) -> jax.Array:
    """Gradient of the mean ``g_F(x)`` (eq. 4) by autodiff, ``(d,)``; NaN for a NaN/inf ``x``."""
    return jax.grad(mean, argnums=1)(state, _point(state, x, "mean_grad"))


def normal_rtol(dtype) -> float:
    """Relative threshold below which :func:`normal` is undefined: ``1000 eps`` of ``dtype``.

    ``1.2e-4`` in float32, ``2.2e-13`` in float64. The gradient of the mean is a sum
    ``grad mu(x) = grad m(x) + sum_i b_i grad kappa_i(x)``; where its length is at most
    ``normal_rtol`` times the size of the terms, ``S(x) = |grad m(x)| + sum_i |b_i|
    |grad kappa_i(x)|``, what is left after the cancellation is of the order of the round-off
    (``~ sqrt(n) eps S``) and its direction is arbitrary.
    """
    return 1000.0 * float(jnp.finfo(dtype).eps)


def _gradient_scale(state: GPISState, b: jax.Array, x: jax.Array) -> jax.Array:
    # S(x) = |grad m| + sum_i |b_i| |grad kappa_i(x)|: d forward passes over the cap kernels
    J = jax.jacfwd(lambda z: kappa(state, z))(x)  # (cap, d)
    s = jnp.dot(jnp.abs(b), jnp.sqrt(jnp.sum(J * J, axis=-1)))
    if state.prior is not None:
        gm = jax.grad(lambda z: prior_at(state, z))(x)
        s = s + jnp.sqrt(jnp.dot(gm, gm))
    return lax.stop_gradient(s)


def normal(state: GPISState, x: jax.Array) -> jax.Array:
    """Surface normal ``n_F = g_F / ||g_F||`` (eq. 5), pointing outwards (towards free space).

    ``x`` is one ``(d,)`` point. The normal is **undefined, and returned as NaN** (all ``d``
    entries), where ``|g_F(x)| <= normal_rtol(dtype) * S(x)`` (see :func:`normal_rtol`): where
    the gradient vanishes (an empty model, far from all data with a fast-decaying kernel) or is
    round-off (e.g. the centre of a symmetric set of contacts), instead of an arbitrary unit
    vector. A NaN/inf ``x`` gives NaN too. Use :func:`normal_or_zero` for zeros there.
    """
    x = _point(state, x, "normal")
    b = weights(state)
    g = jax.grad(mean_with_weights, argnums=2)(state, b, x)
    n2 = jnp.dot(g, g)
    size = jnp.sqrt(lax.stop_gradient(n2))
    defined = (size > normal_rtol(g.dtype) * _gradient_scale(state, b, x)) & (
        n2 > jnp.finfo(g.dtype).tiny
    )
    return jnp.where(defined, g * lax.rsqrt(jnp.where(defined, n2, 1.0)), jnp.nan)


def normal_or_zero(state: GPISState, x: jax.Array) -> jax.Array:
    """:func:`normal`, with zeros where it is undefined (or ``x`` is NaN) instead of NaN.

    For consumers that project with the normal: the tangent projector of a zero normal
    (eq. 15) is the identity, so a step taken where no normal exists is not projected. The
    derivatives are finite (zero) there.
    """
    n = normal(state, x)
    return jnp.where(jnp.isfinite(n), n, 0.0)


def variance_grad(state: GPISState, x: jax.Array) -> jax.Array:
    """Gradient of the variance (eq. 6) by autodiff, ``(d,)``; NaN for a NaN/inf ``x``."""
    return jax.grad(variance, argnums=1)(state, _point(state, x, "variance_grad"))


def mean_hessian(state: GPISState, x: jax.Array) -> jax.Array:
    """Hessian of the mean ``(d, d)`` (surface curvature is its projection on the tangent plane).

    NaN for a NaN/inf ``x``.
    """
    return jax.hessian(mean, argnums=1)(state, _point(state, x, "mean_hessian"))
