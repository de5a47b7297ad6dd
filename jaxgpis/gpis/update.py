"""Incremental updates of the factor: append one row or a block, delete a row, swap the prior.

Instead of the weights ``b = G^{-1}(y - m)`` the state keeps ``w = L^{-1}(y - m)``, which extends
in O(n) when a row is appended, so :func:`add` costs one triangular solve (O(n^2), whatever the
capacity: :mod:`~jaxgpis.gpis.triangular`). ``m`` is
the prior mean of each row (:func:`~jaxgpis.gpis.prior_rows`); the prior does not enter ``G``,
so :func:`set_prior` changes it with one forward solve and leaves the factor alone. Called
eagerly, each update validates its input and raises :class:`GPISError`; under ``jit`` it never
raises: a rejected update returns the state unchanged except for ``status`` (a :class:`Status`
code) and the ``n_rejected`` counter.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.linalg import solve_triangular

from jaxgpis.gpis.factor import (
    forward_solve,
    gram,
    prior_rows,
    select_prior,
    valid_mask,
    value_coef,
)
from jaxgpis.gpis.predict import kappa, prior_at
from jaxgpis.gpis.triangular import cholesky_delete, set_columns
from jaxgpis.gpis.types import GPISError, GPISState, Status
from jaxgpis.gpis.validate import (
    NO_COEF_MESSAGE,
    all_passed,
    check_points,
    check_prior,
    first_failure,
    guarded,
    param_checks,
    pivot_rtol,
    prior_is_finite,
    raise_for,
    require_room,
)
from jaxgpis.kernels import functional_covariance
from jaxgpis.numerics import is_concrete
from jaxgpis.priors import PriorParams

__all__ = ["add", "add_many", "add_row", "append_block", "remove", "set_prior"]


def _finish(old: GPISState, new: GPISState, status: jax.Array) -> GPISState:
    return new._replace(
        status=status.astype(jnp.int32),
        n_rejected=old.n_rejected + (status != Status.OK).astype(jnp.int32),
    )


def add(state: GPISState, x, y) -> GPISState:
    """Add one observation, appending a row to the Cholesky factor in O(n^2) (one solve).

    For an update loop, jit it with the state donated so the buffers are updated in place::

        add_ = jax.jit(jaxgpis.add, donate_argnums=0)
        state = add_(state, x, c)

    Under ``jit`` the eager validation is skipped (only the static shape checks remain), so
    ``jax.jit(add)`` is the non-raising update that reports failure in ``status``.

    Args:
        state: current state.
        x: ``(d,)`` point.
        y: scalar target (0 = contact, 1 = free space).

    Returns:
        The new state. A rejected observation (full buffer, NaN/inf, non-positive pivot) leaves
        every buffer unchanged and sets ``status``; eager calls raise :class:`GPISError` instead.
    """
    x = check_points(x, state.dim, "add", batch=False, name="x")
    y = jnp.asarray(y)
    if y.ndim != 0:
        raise GPISError(f"add: y must be a scalar, got shape {y.shape}")
    return guarded(
        "add", _add_impl, _add_jit, state, x, y, check=lambda: require_room(state, 1, "add")
    )


def _add_impl(state: GPISState, x, y) -> GPISState:
    x = x.astype(state.dtype)
    l = forward_solve(state, kappa(state, x))  # noqa: E741  (the new row of L)
    return add_row(state, x, y, l)


def add_row(state: GPISState, x, y, l) -> GPISState:  # noqa: E741
    """Traced :func:`add` given the new row ``l = L^{-1} kappa(x)`` of the factor (``(cap,)``,
    zero in the padding), e.g. from a multi-column solve that also serves a prediction at ``x``
    (:func:`jaxgpis.gpis.add_with_jets`). No eager validation; never raises."""
    dtype = state.dtype
    x = x.astype(dtype)
    y = y.astype(dtype)
    l = l.astype(dtype)  # noqa: E741
    p = state.params
    cap, n = state.capacity, state.n
    kxx = p.kernel_fn(x, x, p.length_scale) + p.noise**2
    d2 = kxx - jnp.dot(l, l)
    full = n >= cap
    finite = jnp.isfinite(x).all() & jnp.isfinite(y) & jnp.isfinite(d2)
    piv_ok = d2 > pivot_rtol(dtype) * kxx
    m_x = prior_at(state, x)
    checks = [*param_checks(p), (~full, Status.FULL), (finite, Status.NONFINITE)]
    if state.prior is not None:
        checks.append((jnp.isfinite(m_x), Status.BAD_PRIOR))
    checks.append((piv_ok, Status.BAD_PIVOT))
    ok, status = all_passed(checks), first_failure(*checks)
    idx = jnp.minimum(n, cap - 1)
    d = jnp.sqrt(jnp.where(ok, d2, 1.0))
    # the new row of L is column idx of the row-major Lt: written where ok, only its n + 1
    # entries above the diagonal (the native kernel; no read of the old column)
    Lt = set_columns(state.Lt, l.at[idx].set(d)[:, None], idx, ok)
    w_new = (y - m_x - jnp.dot(l, state.w)) / d
    new = state._replace(
        X=state.X.at[idx].set(jnp.where(ok, x, state.X[idx])),
        y=state.y.at[idx].set(jnp.where(ok, y, state.y[idx])),
        Lt=Lt,
        w=state.w.at[idx].set(jnp.where(ok, w_new, state.w[idx])),
        n=n + ok.astype(jnp.int32),
    )
    if state.coef is not None:
        e0 = value_coef(1, state.dim, dtype)[0]
        new = new._replace(coef=state.coef.at[idx].set(jnp.where(ok, e0, state.coef[idx])))
    return _finish(state, new, status)


_add_jit = jax.jit(_add_impl)


def add_many(state: GPISState, X, y) -> GPISState:
    """Add a block of ``k`` observations at once (block append of the factor, O(k n^2 + k^3)).

    All-or-nothing: if any point is rejected, none is added.

    Args:
        state: current state.
        X: ``(k, d)`` points.
        y: ``(k,)`` targets.
    """
    X = check_points(X, state.dim, "add_many", batch=True, name="X")
    y = jnp.asarray(y)
    k = X.shape[0]
    if y.shape != (k,):
        raise GPISError(f"add_many: y must have shape ({k},), got {y.shape}")
    if k == 0:
        return state
    if k > state.capacity:
        raise GPISError(f"add_many: {k} points exceed the capacity {state.capacity}", Status.FULL)
    return guarded(
        "add_many",
        append_block,
        _append_jit,
        state,
        X,
        y,
        check=lambda: require_room(state, k, "add_many"),
    )


def append_block(state: GPISState, X, y, coef=None) -> GPISState:
    """Traced block append of ``k`` rows, all or nothing (no eager validation, never raises).

    The common core of :func:`add_many` and :func:`jaxgpis.gpis.add_observations`: with the
    Schur complement ``S = G22 - L21^T L21`` the new factor block is ``chol(S)``.

    Args:
        state: current state (with gradients if ``coef`` is given).
        X: ``(k, d)`` points.
        y: ``(k,)`` observed values.
        coef: optional ``(k, d + 1)`` functional coefficients (None: values).

    Returns:
        The new state; on failure the buffers are unchanged and ``status`` says why.
    """
    dtype = state.dtype
    X = X.astype(dtype)
    y = y.astype(dtype)
    C = coef
    if C is not None:
        if state.coef is None:
            raise GPISError(NO_COEF_MESSAGE)
        C = C.astype(dtype)
    p = state.params
    cap, n, k = state.capacity, state.n, X.shape[0]
    Kc = functional_covariance(p.kernel_fn, state.X, state.coef, X, C, p.length_scale)
    Kc = jnp.where(valid_mask(state)[:, None], Kc, 0.0)  # (cap, k)
    L21 = forward_solve(state, Kc)  # (cap, k), zero rows >= n
    K22 = gram(p, X, C)
    S = K22 - L21.T @ L21
    L22 = jnp.linalg.cholesky(S)
    full = n + k > cap
    finite = jnp.isfinite(X).all() & jnp.isfinite(y).all()
    if C is not None:
        finite = finite & jnp.isfinite(C).all()
    piv_ok = jnp.isfinite(L22).all() & jnp.all(
        jnp.diagonal(L22) ** 2 > pivot_rtol(dtype) * jnp.diagonal(K22)
    )
    m_rows = prior_rows(p, state.prior, X, C)
    checks = [*param_checks(p), (~full, Status.FULL), (finite, Status.NONFINITE)]
    if state.prior is not None:
        checks.append((jnp.isfinite(m_rows).all(), Status.BAD_PRIOR))
    checks.append((piv_ok, Status.BAD_PIVOT))
    ok, status = all_passed(checks), first_failure(*checks)
    start = jnp.minimum(n, cap - k)
    zero = jnp.zeros_like(start)
    L22s = jnp.where(ok, L22, jnp.eye(k, dtype=dtype))
    w2 = solve_triangular(L22s, y - m_rows - L21.T @ state.w, lower=True)
    block = L21 + lax.dynamic_update_slice(jnp.zeros((cap, k), dtype), L22s.T, (start, zero))
    old_X = lax.dynamic_slice(state.X, (start, zero), (k, state.dim))
    old_y = lax.dynamic_slice(state.y, (start,), (k,))
    old_w = lax.dynamic_slice(state.w, (start,), (k,))
    new = state._replace(
        X=lax.dynamic_update_slice(state.X, jnp.where(ok, X, old_X), (start, zero)),
        y=lax.dynamic_update_slice(state.y, jnp.where(ok, y, old_y), (start,)),
        Lt=set_columns(state.Lt, block, start, ok),
        w=lax.dynamic_update_slice(state.w, jnp.where(ok, w2, old_w), (start,)),
        n=n + jnp.where(ok, k, 0).astype(jnp.int32),
    )
    if state.coef is not None:
        Cn = value_coef(k, state.dim, dtype) if C is None else C
        old_C = lax.dynamic_slice(state.coef, (start, zero), (k, state.dim + 1))
        new = new._replace(
            coef=lax.dynamic_update_slice(state.coef, jnp.where(ok, Cn, old_C), (start, zero))
        )
    return _finish(state, new, status)


_append_jit = jax.jit(append_block)


def remove(state: GPISState, i) -> GPISState:
    """Delete observation ``i`` with an O(n^2) Cholesky downdate (no refactorisation).

    Deleting row/column ``i`` of ``G`` leaves the leading block of the factor untouched and turns
    the trailing block into a rank-one *update* ``L33 L33^T + l32 l32^T``, applied column by column
    with Givens-like rotations (to ``w`` too); later observations shift down by one slot. The
    factor is updated in place (:func:`jaxgpis.gpis.triangular.cholesky_delete`): jitted with the
    state donated, no copy of the ``(cap, cap)`` buffer is made.

    Args:
        state: current state.
        i: index in ``[0, n)`` (observations are kept in insertion order, so ``0`` is the oldest).
    """
    i = jnp.asarray(i)
    if i.ndim != 0 or not jnp.issubdtype(i.dtype, jnp.integer):
        raise GPISError(f"remove: index must be an integer scalar, got {i!r}")

    def in_range():
        if not 0 <= int(i) < int(state.n):
            raise GPISError(f"remove: index {int(i)} outside [0, {int(state.n)})", Status.BAD_INDEX)

    return guarded("remove", _remove_impl, _remove_jit, state, i, check=in_range)


def _remove_impl(state: GPISState, i) -> GPISState:
    checks = [*param_checks(state.params), ((i >= 0) & (i < state.n), Status.BAD_INDEX)]
    ok = all_passed(checks)
    # a rejected removal deletes nothing: index -1 leaves the factor and w unchanged
    i = jnp.where(ok, i, -1).astype(jnp.asarray(i).dtype)
    return _finish(state, _remove_core(state, i, ok), first_failure(*checks))


def _remove_core(state: GPISState, i, ok) -> GPISState:
    # the factor and w: in place, O(n^2) (unchanged when i is outside [0, n))
    Lt, w = cholesky_delete(state.Lt, state.w, state.n, i)
    cap, dtype = state.capacity, state.dtype
    idx = jnp.arange(cap)
    src = jnp.minimum(jnp.where(idx >= i, idx + 1, idx), cap - 1)
    last = idx == cap - 1

    def shift(a, fill):  # rows after i move down one slot, the last one becomes padding
        keep = last.reshape(-1, *([1] * (a.ndim - 1)))
        return jnp.where(ok, jnp.where(keep, fill, a[src]), a)

    coef = None
    if state.coef is not None:
        coef = shift(state.coef, value_coef(1, state.dim, dtype)[0])
    return state._replace(
        X=shift(state.X, 0.0),
        y=shift(state.y, 0.0),
        Lt=Lt,
        w=w,
        n=state.n - ok.astype(jnp.int32),
        coef=coef,
    )


_remove_jit = jax.jit(_remove_impl)


def set_prior(state: GPISState, prior: PriorParams | None) -> GPISState:
    """Swap the prior mean of a GPIS, keeping its data and factor (one forward solve, O(n^2)).

    The prior mean does not enter the covariance ``G``, so only ``w = L^{-1}(y - m_rows)``
    changes: the raw targets ``y`` are kept and the residuals under the new prior solved once
    over the valid rows. Use it to re-fit a :class:`~jaxgpis.priors.PriorParams` to the
    contacts so far (:func:`jaxgpis.priors.fit_prior`) during exploration.

    Jittable and vmappable (e.g. over a batch of priors). Going from ``prior=None`` to a
    :class:`~jaxgpis.priors.PriorParams` (or back) changes the pytree structure; in a
    ``lax.scan`` carry start from ``init(..., prior=constant_prior(m))`` instead.

    Args:
        state: the GPIS (``dim = 3`` for a superquadric prior).
        prior: the new prior mean, or None for the constant ``params.prior_mean``.

    Returns:
        The state with ``prior`` and the new ``w``. Under ``jit`` a prior that is NaN/inf (its
        parameters, or its value at a data row) leaves the model unchanged (the old prior, or
        its equivalent :func:`~jaxgpis.priors.constant_prior` when it was None) and sets
        ``status = BAD_PRIOR``.

    Raises:
        GPISError: a malformed prior; eagerly also a non-finite one (the message names the
            parameter, e.g. ``prior.center``).
    """
    prior = check_prior(prior, state.dim, state.dtype, "set_prior")
    if not is_concrete(state, prior):
        return _set_prior_impl(state, prior)
    new = _set_prior_jit(state, prior)
    raise_for(new.status, "set_prior")
    return new


def _set_prior_impl(state: GPISState, prior: PriorParams | None) -> GPISState:
    valid = valid_mask(state)
    m_rows = prior_rows(state.params, prior, state.X, state.coef)
    w = forward_solve(state, jnp.where(valid, state.y - m_rows, 0.0))
    checks = param_checks(state.params)
    if prior is not None:
        checks.append((prior_is_finite(prior), Status.BAD_PRIOR))
    checks.append((jnp.isfinite(w).all(), Status.BAD_PRIOR))
    ok = all_passed(checks)
    if prior is None:
        # rejected only for bad hyperparameters (a NaN prior_mean): the model is flagged, and
        # the old (finite) w is kept so that no NaN enters the state
        new = state._replace(w=jnp.where(ok, w, state.w), prior=None)
        return _finish(state, new, first_failure(*checks))
    new = state._replace(
        w=jnp.where(ok, w, state.w),
        prior=select_prior(ok, prior, state.prior, state.params.prior_mean, state.dtype),
    )
    return _finish(state, new, first_failure(*checks))


_set_prior_jit = jax.jit(_set_prior_impl)
