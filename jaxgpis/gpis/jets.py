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
from jaxgpis.gpis.types import STATUS_MESSAGES, GPISError, GPISState, Status
from jaxgpis.gpis.update import add_row
from jaxgpis.gpis.validate import check_points, params_ok, raise_for, require_room
from jaxgpis.numerics import is_concrete, nan_unless_finite

__all__ = ["PointJets", "add_with_jets", "point_jets"]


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


def _solve_kappa_and_jacobian(state: GPISState, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(L^{-1} kappa(x), L^{-1} d kappa / dx)``: ``(cap,)`` and ``(cap, d)``, one solve with
    ``d + 1`` right-hand sides (zero in the padding)."""
    k = kappa(state, x)
    J = jax.jacfwd(lambda x: kappa(state, x))(x)
    VU = forward_solve(state, jnp.concatenate([k[:, None], J], axis=1))
    return VU[:, 0], VU[:, 1:]


def _jets(state: GPISState, x: jax.Array, v, U) -> PointJets:
    """The jets at ``x`` from ``v = L^{-1} kappa(x)`` and ``U = L^{-1} d kappa / dx``."""
    p = state.params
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
    return _jets(state, x, *_solve_kappa_and_jacobian(state, x))


def add_with_jets(state: GPISState, x, y) -> tuple[GPISState, PointJets]:
    """:func:`~jaxgpis.gpis.add` the observation ``(x, y)`` and return the :class:`PointJets`
    of the new model at ``x`` -- one pass over the factor for both.

    A robot's update loop adds the contact it is at and then steers from there (the greedy
    step, eq. 28, needs the variance gradient and the normal at that point). Done apart that
    is two passes over the ``n x n`` factor (the new row ``l = L^{-1} kappa(x)`` of the add,
    then ``[L'^{-1} kappa'(x), L'^{-1} J'(x)]`` of :func:`point_jets` on the grown factor);
    both are bandwidth-bound at large ``n``. But the first ``n`` entries of the second solve
    are ``l`` and ``U = L^{-1} J(x)`` of the old factor, and the new last entries follow in
    ``O(n)``: with the new pivot ``d``,

    * ``v_n = (k(x, x) - l . l) / d``,   ``U_n = (d_x k(x_n, x) - U^T l) / d``,

    so one solve with ``d + 1`` right-hand sides ``[kappa(x), J(x)]`` on the old factor gives
    the update and the jets. The state equals :func:`~jaxgpis.gpis.add`'s and the jets
    :func:`point_jets`'s on it up to rounding (tested against both and a dense solve).

    A rejected observation (full buffer, NaN/inf, bad pivot) leaves the state unchanged but
    for ``status``/``n_rejected``, as :func:`~jaxgpis.gpis.add` does, and the jets are those
    of the unchanged model at ``x``. Eagerly, the same checks as :func:`~jaxgpis.gpis.add`
    raise :class:`~jaxgpis.gpis.GPISError`.

    Args:
        state: current state.
        x: ``(d,)`` point.
        y: scalar target.

    Returns:
        ``(state, jets)``. Jit it with the state donated for an in-place update.
    """
    x = check_points(x, state.dim, "add_with_jets", batch=False, name="x")
    y = jnp.asarray(y)
    if y.ndim != 0:
        raise GPISError(f"add_with_jets: y must be a scalar, got shape {y.shape}")
    if not is_concrete(state, (x, y)):
        return _add_with_jets_impl(state, x, y)
    if not (bool(jnp.isfinite(x).all()) and bool(jnp.isfinite(y))):
        raise GPISError(f"add_with_jets: {STATUS_MESSAGES[Status.NONFINITE]}", Status.NONFINITE)
    require_room(state, 1, "add_with_jets")
    new, jets = _add_with_jets_jit(state, x, y)
    raise_for(new.status, "add_with_jets")
    return new, jets


def _add_with_jets_impl(state: GPISState, x, y) -> tuple[GPISState, PointJets]:
    dtype = state.dtype
    x = x.astype(dtype)
    p = state.params
    l, U = _solve_kappa_and_jacobian(state, x)  # noqa: E741
    new = add_row(state, x, y, l)
    added = new.n > state.n
    idx = jnp.minimum(state.n, state.capacity - 1)
    d = new.Lt[idx, idx]  # the new pivot (where added)
    d = jnp.where(added, d, 1.0)
    # the new row of kappa at x is k(x_n, x) = k(x, x) (no noise: a cross-covariance) and its
    # gradient in the query d_z k(x_n, z) at z = x (zero for the stationary kernels)
    xn = lax.stop_gradient(x)
    kn, jn = jax.value_and_grad(lambda z: p.kernel_fn(xn, z, p.length_scale))(x)
    v = jnp.where(added, l.at[idx].set((kn - jnp.dot(l, l)) / d), l)
    U = jnp.where(added, U.at[idx].set((jn - U.T @ l) / d), U)
    return new, _jets(new, x, v, U)


_add_with_jets_jit = jax.jit(_add_with_jets_impl)
