"""The Cholesky factor of ``G = K + sigma_n^2 I`` in fixed-capacity buffers (paper eq. 2-3).

Construction (:func:`init`, :func:`fit`), the one batch factorisation shared by :func:`fit` and
:func:`jaxgpis.learn.refit` (:func:`factorize`), buffer growth (:func:`ensure_capacity`,
:func:`resize`) and the small pieces every other module of the core uses: the validity mask,
the Gram matrix with its noise and prior terms, triangular solves with the stored factor and the
weights ``b = G^{-1}(y - m)``.

The prior mean ``m`` is the constant ``params.prior_mean`` (the paper's) or, with a
:class:`jaxgpis.priors.PriorParams` in ``state.prior``, a function ``m(x)``; :func:`prior_rows`
gives the prior of every observation row for both.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import solve_triangular

from jaxgpis.gpis.triangular import solve_lower, solve_upper
from jaxgpis.gpis.types import GPISError, GPISParams, GPISState, Status
from jaxgpis.gpis.validate import (
    all_passed,
    check_points,
    check_prior,
    first_failure,
    param_checks,
    pivot_rtol,
    prior_is_finite,
    raise_for,
)
from jaxgpis.kernels import functional_covariance
from jaxgpis.limits import check_memory
from jaxgpis.numerics import float_dtype, is_concrete
from jaxgpis.priors import PriorParams, constant_prior, prior_mean_rows

__all__ = [
    "Factorization",
    "default_capacity",
    "ensure_capacity",
    "factorize",
    "fit",
    "forward_solve",
    "gram",
    "init",
    "noise_variance",
    "prior_rows",
    "prior_values",
    "resize",
    "select_prior",
    "valid_data",
    "valid_mask",
    "value_coef",
    "weights",
]


def valid_mask(state: GPISState) -> jax.Array:
    """``(cap,)`` bool, True for the ``n`` valid rows of the buffers."""
    return jnp.arange(state.capacity) < state.n


def gram(
    params: GPISParams,
    X: jax.Array,
    coef: jax.Array | None = None,
    mask: jax.Array | None = None,
) -> jax.Array:
    """``G = K + noise`` of ``(n, d)`` observations (values, or linear functionals ``coef``).

    With an ``(n,)`` bool ``mask``, the rows and columns of the masked-out observations are
    those of the identity (the padding layout of :class:`GPISState`).
    """
    K = functional_covariance(params.kernel_fn, X, coef, X, coef, params.length_scale)
    G = K + jnp.diag(noise_variance(params, coef, X.shape[0], X.dtype))
    if mask is not None:
        G = jnp.where(mask[:, None] & mask[None, :], G, jnp.eye(X.shape[0], dtype=X.dtype))
    return G


def noise_variance(params: GPISParams, coef: jax.Array | None, n: int, dtype) -> jax.Array:
    """``(n,)`` observation noise variances: ``a^2 sigma_n^2 + |v|^2 sigma_g^2`` per row."""
    if coef is None:
        return jnp.full((n,), params.noise**2, dtype)
    a2 = coef[:, 0] ** 2
    v2 = jnp.sum(coef[:, 1:] ** 2, axis=-1)
    return a2 * params.noise**2 + v2 * params.gradient_noise**2


def prior_values(params: GPISParams, coef: jax.Array | None, n: int, dtype) -> jax.Array:
    """``(n,)`` prior means of the observations: ``m`` for values, ``0`` for derivatives."""
    if coef is None:
        return jnp.full((n,), params.prior_mean, dtype)
    return coef[:, 0] * params.prior_mean


def prior_rows(
    params: GPISParams,
    prior: PriorParams | None,
    X: jax.Array,
    coef: jax.Array | None = None,
) -> jax.Array:
    """``(n,)`` prior means ``m_rows`` of observation rows at ``(n, d)`` inputs ``X``.

    With ``prior=None`` this is :func:`prior_values` (the constant ``params.prior_mean``);
    with a :class:`~jaxgpis.priors.PriorParams` it is ``m(x_i)`` for values and
    ``a_i m(x_i) + v_i . grad m(x_i)`` for rows observing ``a f(x) + v . grad f(x)``
    (:func:`jaxgpis.priors.prior_mean_rows`). The GP models the residual ``y - m_rows``.
    """
    if prior is None:
        return prior_values(params, coef, X.shape[0], X.dtype)
    return prior_mean_rows(prior, X, coef)


def value_coef(k: int, dim: int, dtype) -> jax.Array:
    """``(k, dim + 1)`` functional coefficients of ``k`` value observations: rows ``(1, 0, ..)``."""
    return jnp.zeros((k, dim + 1), dtype).at[:, 0].set(1.0)


def forward_solve(state: GPISState, b: jax.Array) -> jax.Array:
    """``L^{-1} b`` for ``b`` of shape ``(cap,)`` or ``(cap, m)`` (rows ``>= n`` stay ``b``'s).

    Reads only the leading ``n x n`` triangle of the buffer, so the cost follows ``n``, not the
    capacity (:func:`jaxgpis.gpis.triangular.solve_lower`).
    """
    return solve_lower(state.Lt, b, state.n)


def weights(state: GPISState) -> jax.Array:
    """The GP weights ``b = G^{-1}(y - m_rows)`` of eq. 2 (zero in the padding), one back-solve.

    Compute once and pass to :func:`mean_with_weights` when evaluating many points in separate
    calls; under ``vmap`` of :func:`mean` over points it is computed once automatically.
    """
    return solve_upper(state.Lt, state.w, state.n)


class Factorization(NamedTuple):
    """Result of :func:`factorize` (a pytree of arrays).

    Attributes:
        Lt: ``(N, N)`` upper factor ``L^T`` of ``G``; the identity where masked, and entirely
            the identity when ``ok`` is False.
        w: ``(N,)`` ``L^{-1} (y - m_rows)``, zero where masked (and entirely zero when not
            ``ok``: every leaf is finite whatever the input).
        ok: bool scalar, the factorisation succeeded.
        status: int32 :class:`Status`: ``BAD_PARAMS`` for a hyperparameter out of range
            (traced), ``NONFINITE`` for NaN/inf data, ``BAD_PRIOR`` for a prior mean that is
            NaN/inf (``params.prior_mean``, the prior's parameters or its value at the data),
            ``BAD_PIVOT`` when ``G`` is not numerically positive definite (a pivot
            ``L_ii^2 <= pivot_rtol(dtype) G_ii``, see :func:`~jaxgpis.gpis.pivot_rtol`).
    """

    Lt: jax.Array
    w: jax.Array
    ok: jax.Array
    status: jax.Array


def factorize(
    params: GPISParams,
    X: jax.Array,
    y: jax.Array,
    coef: jax.Array | None = None,
    mask: jax.Array | None = None,
    prior: PriorParams | None = None,
) -> Factorization:
    """One Cholesky factorisation of ``G = K + noise`` and ``w = L^{-1}(y - m_rows)`` (traceable).

    The batch path of the core: :func:`fit` factorises its data with it, and
    :func:`jaxgpis.learn.refit` the valid rows of a buffer (``mask``) under new hyperparameters.
    Masked rows and columns of ``G`` are replaced by the identity and their residuals by zero,
    which is the buffer layout of :class:`GPISState`.

    Args:
        params: hyperparameters (leaves may be traced).
        X: ``(N, d)`` inputs.
        y: ``(N,)`` targets.
        coef: optional ``(N, d + 1)`` functional coefficients (None: values only).
        mask: optional ``(N,)`` bool, True for the rows that count.
        prior: optional prior mean function (None: the constant ``params.prior_mean``); it
            enters only the residual ``y - m_rows`` (:func:`prior_rows`), not ``G``.

    Returns:
        A :class:`Factorization`; never raises (failure is reported in ``ok`` and ``status``).
    """
    N, dtype = X.shape[0], X.dtype
    G = gram(params, X, coef, mask)
    r = y - prior_rows(params, prior, X, coef)
    if mask is not None:
        r = jnp.where(mask, r, 0.0)
    L = jnp.linalg.cholesky(G)
    finite = jnp.isfinite(X).all() & jnp.isfinite(y).all()
    if coef is not None:
        finite = finite & jnp.isfinite(coef).all()
    pivot_ok = jnp.isfinite(L).all() & jnp.all(
        jnp.diagonal(L) ** 2 > pivot_rtol(dtype) * jnp.diagonal(G)
    )
    checks = [*param_checks(params), (finite, Status.NONFINITE)]
    if prior is not None:
        checks.append((prior_is_finite(prior) & jnp.isfinite(r).all(), Status.BAD_PRIOR))
    checks.append((pivot_ok, Status.BAD_PIVOT))
    ok = all_passed(checks)
    L = jnp.where(ok, L, jnp.eye(N, dtype=dtype))
    w = solve_triangular(L, jnp.where(ok, r, 0.0), lower=True)
    status = first_failure(*checks)
    return Factorization(Lt=L.T, w=w, ok=ok, status=status)


# ----------------------------------------------------------------------------------------------
# construction


def init(
    params: GPISParams,
    capacity: int,
    dim: int = 3,
    dtype=None,
    gradients: bool = False,
    prior: PriorParams | None = None,
) -> GPISState:
    """An empty GPIS with room for ``capacity`` observations.

    Args:
        params: hyperparameters.
        capacity: static buffer size (the cost of updates follows it; see :func:`ensure_capacity`).
            A gradient observation takes ``d`` rows.
        dim: input dimension.
        dtype: float dtype; default is JAX's default float (float32, or float64 with x64 enabled).
        gradients: allocate the ``coef`` buffer so the model can take gradient (normal)
            observations besides values (:func:`add_gradient`, :func:`add_normal`).
        prior: optional prior mean function (:class:`jaxgpis.priors.PriorParams`, needs
            ``dim = 3``); None is the constant ``params.prior_mean``. A state that will get a
            prior later inside ``jit``/``lax.scan`` should start with one (e.g.
            ``priors.constant_prior(1.0)``, exactly the constant) so its pytree structure
            stays fixed.

    Returns:
        A state with ``n = 0`` (mean = prior mean everywhere, variance = ``k(x, x)``). With
        traced hyperparameters out of range its ``status`` is ``BAD_PARAMS`` (``BAD_PRIOR``
        for a NaN/inf ``prior_mean``), every update is rejected and the predictions are NaN.

    Raises:
        GPISError: bad sizes, (eagerly) hyperparameters out of range, or a malformed or
            non-finite ``prior``.
    """
    if int(capacity) < 1 or int(dim) < 1:
        raise GPISError(f"init: capacity and dim must be >= 1, got {capacity}, {dim}")
    dtype = jnp.dtype(dtype) if dtype is not None else jnp.result_type(float)
    capacity = int(capacity)
    _check_capacity_memory("init", capacity, int(dim), dtype)
    prior = check_prior(prior, int(dim), dtype, "init")
    params = params.cast(dtype)  # validates concrete values (raises GPISError)
    return GPISState(
        X=jnp.zeros((capacity, dim), dtype),
        y=jnp.zeros((capacity,), dtype),
        Lt=jnp.eye(capacity, dtype=dtype),
        w=jnp.zeros((capacity,), dtype),
        n=jnp.zeros((), jnp.int32),
        # traced hyperparameters out of range (e.g. under vmap) are flagged here, and every
        # update of the state is then rejected with the same status
        status=first_failure(*param_checks(params)),
        n_rejected=jnp.zeros((), jnp.int32),
        params=params,
        coef=value_coef(capacity, dim, dtype) if gradients else None,
        prior=prior,
    )


def default_capacity(n: int) -> int:
    """A capacity with room to grow: ``n`` plus 25 % headroom, rounded up to a multiple of 128."""
    n = max(int(n), 1)
    return int(math.ceil(n * 1.25 / 128.0) * 128)


def fit(
    params: GPISParams,
    X,
    y,
    capacity: int | None = None,
    coef=None,
    prior: PriorParams | None = None,
) -> GPISState:
    """Build a GPIS from a batch of observations (one Cholesky factorisation).

    Args:
        params: hyperparameters (leaves may be traced, e.g. ``vmap`` over length scales).
        X: ``(n, d)`` inputs, ``n >= 1``.
        y: ``(n,)`` targets.
        capacity: static buffer size ``>= n``; default :func:`default_capacity`.
        coef: optional ``(n, d + 1)`` functional coefficients (see :class:`GPISState`): row
            ``i`` observes ``coef[i, 0] f(X[i]) + coef[i, 1:] . grad f(X[i])``. Given, the
            state holds gradient observations (``state.coef``); None fits values only.
        prior: optional prior mean function (:class:`jaxgpis.priors.PriorParams`, ``d = 3``):
            the GP models ``y - m_rows`` (see :class:`GPISState`); None is the constant
            ``params.prior_mean``, the paper's model.

    Returns:
        The state; its dtype follows ``X`` (float64 when x64 is enabled and X is float64).

    Raises:
        GPISError: (eager calls) empty or non-finite data, wrong shapes, capacity < n, or a
            non-positive-definite ``G``, a malformed or non-finite ``prior``. Inside ``jit`` a
            failure returns an empty state whose ``status`` says why (with a non-finite prior:
            ``BAD_PRIOR``, and the constant prior ``params.prior_mean`` in its place).
    """
    X = check_points(X, None, "fit", batch=True, name="X")
    y = jnp.asarray(y)
    n, dim = X.shape
    if n == 0:
        raise GPISError("fit: no data (use jaxgpis.init for an empty model)")
    if y.shape != (n,):
        raise GPISError(f"fit: y must have shape ({n},), got {y.shape}")
    capacity = default_capacity(n) if capacity is None else int(capacity)
    if capacity < n:
        raise GPISError(f"fit: capacity {capacity} < number of points {n}")
    dtype = float_dtype(X)
    _check_capacity_memory("fit", capacity, dim, dtype)
    X = X.astype(dtype)
    y = y.astype(dtype)
    if coef is not None:
        coef = jnp.asarray(coef, dtype)
        if coef.shape != (n, dim + 1):
            raise GPISError(f"fit: coef must have shape ({n}, {dim + 1}), got {coef.shape}")
    prior = check_prior(prior, dim, dtype, "fit")
    concrete = is_concrete(params, X, y, coef, prior)
    # concrete checks on the host (NumPy): jnp reductions would compile once per n
    if concrete and not (np.isfinite(np.asarray(X)).all() and np.isfinite(np.asarray(y)).all()):
        raise GPISError("fit: the data contain NaN or inf", Status.NONFINITE)
    if concrete and coef is not None and not np.isfinite(np.asarray(coef)).all():
        raise GPISError("fit: coef contains NaN or inf", Status.NONFINITE)
    state = _fit_jit(params.cast(dtype), X, y, capacity, coef, prior)
    if concrete:
        raise_for(state.status, "fit")
    return state


def _fit_impl(params: GPISParams, X, y, capacity: int, coef=None, prior=None) -> GPISState:
    n, dim = X.shape
    dtype = X.dtype
    f = factorize(params, X, y, coef, prior=prior)
    ok = f.ok
    empty = init(params, capacity, dim, dtype, gradients=coef is not None)
    if coef is not None:
        empty = empty._replace(
            coef=empty.coef.at[:n].set(jnp.where(ok, coef, value_coef(n, dim, dtype)))
        )
    # a rejected fit leaves the empty buffers exactly: no NaN of the input survives in the
    # padding (NaN * 0 is NaN), or later gradients of the state would be NaN
    return GPISState(
        X=empty.X.at[:n].set(jnp.where(ok, X, 0.0)),
        y=empty.y.at[:n].set(jnp.where(ok, y, 0.0)),
        Lt=empty.Lt.at[:n, :n].set(jnp.where(ok, f.Lt, empty.Lt[:n, :n])),
        w=empty.w.at[:n].set(jnp.where(ok, f.w, 0.0)),
        n=jnp.where(ok, n, 0).astype(jnp.int32),
        status=f.status,
        n_rejected=(~ok).astype(jnp.int32),
        params=params,
        coef=empty.coef,
        prior=select_prior(ok, prior, None, params.prior_mean, dtype),
    )


def select_prior(
    ok: jax.Array, new: PriorParams | None, old: PriorParams | None, m0, dtype
) -> PriorParams | None:
    """``new`` where ``ok`` else ``old`` (traceable); None on one side stands for the constant.

    None against a :class:`PriorParams` becomes :func:`jaxgpis.priors.constant_prior` of
    ``m0`` (the same model), so the result has the pytree structure of ``new``.
    """
    if new is None:
        return None
    old = constant_prior(m0, dtype) if old is None else old
    return PriorParams(*(jnp.where(ok, a, b) for a, b in zip(new, old, strict=True)))


# ----------------------------------------------------------------------------------------------
# buffers


def ensure_capacity(state: GPISState, needed: int, growth: float = 2.0) -> GPISState:
    """Host-side: return a state with capacity ``>= needed``, growing geometrically.

    The cost of every update follows the capacity, so start small and call this before a batch of
    updates (e.g. ``state = ensure_capacity(state, int(state.n) + 1)``): capacity doubles when
    exceeded, so the cost stays within a constant factor of the cost at ``n`` and jitted functions
    recompile only O(log n) times. Rounds to a multiple of 128.
    """
    cap = state.capacity
    needed = int(needed)
    if needed <= cap:
        return state
    new_cap = max(needed, int(math.ceil(cap * growth)))
    new_cap = int(math.ceil(new_cap / 128.0) * 128)
    _check_capacity_memory(f"ensure_capacity: needed={needed}", new_cap, state.dim, state.dtype)
    return resize(state, new_cap)


def resize(state: GPISState, capacity: int) -> GPISState:
    """Host-side: copy the state into buffers of a new ``capacity`` (``>= n``)."""
    n, cap, capacity = int(state.n), state.capacity, int(capacity)
    if capacity < n:
        raise GPISError(f"resize: capacity {capacity} < number of points {n}")
    m = min(cap, capacity)
    dtype = state.dtype
    _check_capacity_memory("resize", capacity, state.dim, dtype)
    Lt = jnp.eye(capacity, dtype=dtype).at[:m, :m].set(state.Lt[:m, :m])
    return state._replace(
        X=jnp.zeros((capacity, state.dim), dtype).at[:m].set(state.X[:m]),
        y=jnp.zeros((capacity,), dtype).at[:m].set(state.y[:m]),
        Lt=Lt,
        w=jnp.zeros((capacity,), dtype).at[:m].set(state.w[:m]),
        coef=None
        if state.coef is None
        else value_coef(capacity, state.dim, dtype).at[:m].set(state.coef[:m]),
    )


def _check_capacity_memory(where: str, capacity: int, dim: int, dtype) -> None:
    """Refuse (before allocating) buffers beyond the memory budget (:mod:`jaxgpis.limits`):
    the ``capacity^2`` factor, one temporary of its size (a refactorisation or a copy) and the
    ``capacity x (dim + 3)`` row buffers."""
    size = jnp.dtype(dtype).itemsize
    check_memory(
        (2 * capacity * capacity + capacity * (dim + 3)) * size,
        f"{where} (a capacity of {capacity} rows, {jnp.dtype(dtype).name})",
        "lower the capacity (or the number of points it must hold)",
        error=GPISError,
    )


# one program per (n, capacity): run eagerly, the ~60 operations of a fit were each compiled for
# every new n (about 2.5 s per new n in an exploration's model switch)
_fit_jit = jax.jit(_fit_impl, static_argnums=(3,))


def valid_data(state: GPISState) -> tuple[np.ndarray, np.ndarray]:
    """Host-side: the ``(n, d)`` inputs and ``(n,)`` targets currently in the model.

    With gradient observations these are rows of functionals: ``state.coef[:n]`` says which.
    """
    n = int(state.n)
    return np.asarray(state.X)[:n], np.asarray(state.y)[:n]  # host slices: no compile per n
