"""Hyperparameter learning for the GPIS: log marginal likelihood, fitting, refactorisation.

The paper fixes the hyperparameters (IMQ kernel, ``l = 0.2``, ``sigma_n = 0.3``). This module
learns them by maximising the GP log marginal likelihood (LML) of the data,

    ``log p(y | X) = -1/2 (y - m)^T G^{-1} (y - m) - 1/2 log|G| - n/2 log(2 pi)``,
    ``G = K + sigma_n^2 I``,

over ``(log l, log sigma_n)`` and optionally the constant prior mean ``m`` (a state with a prior
mean function, ``state.prior``, uses the residual ``y - m_rows`` instead), with ``optax.lbfgs`` or
``optax.adam``; the whole optimisation is one ``lax.while_loop`` under ``jit``. Everything works
on the fixed-capacity buffers of a :class:`jaxgpis.GPISState` through a validity mask, so a refit
inside a jitted exploration loop does not recompile as data arrive (the cost is that of the
capacity, ``O(cap^3)`` per LML evaluation).

GPIS targets are 0/1 occupancy labels, not samples of a smooth function: the LML optimum is the
best *regression* model of those labels and need not give the best surface. On exploration data
it interpolates (``sigma_n`` runs to its lower bound, ``l`` shrinks to 0.09-0.14) and its meshes
are worse than with the paper's values; ``docs/learning.md`` has the measurements. Keep a noise
floor (e.g. ``bounds={"noise": (0.05, 10.0)}``) when fitting GPIS data.

Refitting every ``k`` updates during exploration::

    import jax, jaxgpis
    from jaxgpis import learn

    add_ = jax.jit(jaxgpis.add, donate_argnums=0)
    state = jaxgpis.init(jaxgpis.GPISParams(), capacity=1024)
    for t, (x, c) in enumerate(stream):            # tactile samples (x, label)
        state = add_(state, x, c)
        if (t + 1) % 100 == 0:                     # refit every k = 100 updates
            params, info = learn.fit_hyperparameters(
                state, init=state.params, bounds={"noise": (0.05, 10.0)}
            )
            state = learn.refit(state, params)     # one Cholesky factorisation

Warm-starting from ``state.params`` keeps each refit to a few L-BFGS iterations; bounds, steps,
``tol`` and the learning rate are traced, so changing them does not recompile. Both calls are
jittable, so the same pattern works inside a ``lax.scan`` with ``lax.cond(t % k == 0, ...)``.
A refit costs ``O(cap^3)`` (a Cholesky and a ``G^{-1}`` per L-BFGS evaluation): about 0.25 s at
``n = 500`` and 7 s at ``n = 2000`` in float64 on 2 cores.

:func:`refactorize` (``refit`` with the state's own parameters) rebuilds the factor from the
stored data, discarding the round-off of incremental updates. Measured in
``tests/test_float32_long.py``: with the paper's values 10,000 float32 updates need no remedy;
with a small noise (``sigma_n = 0.05``) the error plateaus at 3-8x the float32 floor, and only a
frequent refactorisation (every ~25 updates) brings it back.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import lax
from jax.scipy.linalg import cho_solve, solve_triangular

from jaxgpis.gpis import (
    GPISError,
    GPISParams,
    GPISState,
    Status,
    factorize,
    gram,
    prior_rows,
    valid_mask,
)
from jaxgpis.numerics import float_dtype, is_concrete
from jaxgpis.priors import PriorParams

_LOG_2PI = math.log(2.0 * math.pi)

#: Default search box of :func:`fit_hyperparameters` (``None`` = unbounded; prior mean only).
DEFAULT_BOUNDS: dict[str, tuple[float, float] | None] = {
    "length_scale": (1e-2, 1e1),
    "noise": (1e-3, 1e1),
    "prior_mean": None,
}
_NOISE_FLOOR_F32 = 1e-2  # below this, G is too ill-conditioned for a float32 Cholesky


class FitStatus(enum.IntEnum):
    """Why :func:`fit_hyperparameters` stopped (``FitResult.status``)."""

    GTOL = 0  #: gradient norm below ``tol``
    FTOL = 1  #: L-BFGS made no further progress at working precision (a stationary point)
    MAX_STEPS = 2  #: ran out of ``steps``
    NONFINITE = 3  #: the LML became NaN/inf (e.g. Cholesky failure); the last finite point is kept


class FitResult(NamedTuple):
    """Summary of a hyperparameter fit (a pytree of scalars).

    Attributes:
        lml: final log marginal likelihood (total over the valid points, not per point).
        initial_lml: log marginal likelihood at the initial parameters.
        steps: int32, optimiser iterations done.
        converged: bool, ``status`` is ``GTOL`` or ``FTOL``.
        grad_norm: final gradient norm of ``-LML / n`` in the unconstrained coordinates.
        status: int32 :class:`FitStatus`.
    """

    lml: jax.Array
    initial_lml: jax.Array
    steps: jax.Array
    converged: jax.Array
    grad_norm: jax.Array
    status: jax.Array


# ----------------------------------------------------------------------------------------------
# log marginal likelihood


def _float(X) -> jax.Array:
    X = jnp.asarray(X)
    return X.astype(float_dtype(X))


@jax.custom_jvp
def _gaussian_lml(G: jax.Array, r: jax.Array) -> jax.Array:
    """``-1/2 r^T G^{-1} r - 1/2 log|G|`` for an SPD ``(n, n)`` ``G`` and ``(n,)`` ``r``."""
    L = jnp.linalg.cholesky(G)
    a = solve_triangular(L, r, lower=True)
    return -0.5 * jnp.dot(a, a) - jnp.sum(jnp.log(jnp.diagonal(L)))


@_gaussian_lml.defjvp
def _gaussian_lml_jvp(primals, tangents):
    # d = 1/2 sum((alpha alpha^T - G^{-1}) * dG) - alpha . dr with alpha = G^{-1} r. Linear in
    # the tangents, so reverse mode transposes it: one Cholesky plus one G^{-1} (two triangular
    # solves) per gradient, 1.5-1.7x faster on CPU than autodiff through the factorisation at
    # n = 1000-2000.
    G, r = primals
    dG, dr = tangents
    L = jnp.linalg.cholesky(G)
    a = solve_triangular(L, r, lower=True)
    value = -0.5 * jnp.dot(a, a) - jnp.sum(jnp.log(jnp.diagonal(L)))
    alpha = solve_triangular(L, a, lower=True, trans="T")
    Ginv = cho_solve((L, True), jnp.eye(G.shape[0], dtype=G.dtype))
    W = 0.5 * (alpha[:, None] * alpha[None, :] - Ginv)
    return value, jnp.sum(W * dG) - jnp.dot(alpha, dr)


def log_marginal_likelihood(
    params: GPISParams,
    X: jax.Array,
    y: jax.Array,
    mask: jax.Array | None = None,
    coef: jax.Array | None = None,
    prior: PriorParams | None = None,
) -> jax.Array:
    """GP log marginal likelihood of ``y`` at ``X``; differentiable in the params' leaves.

    Masked rows contribute exactly nothing (their rows/columns of ``G`` become the identity and
    their residuals zero), so ``mask = jnp.arange(cap) < state.n`` evaluates the LML of the
    valid part of a fixed-capacity buffer under ``jit``. Derivatives (forward and reverse, first
    order) use the closed form ``1/2 tr((alpha alpha^T - G^{-1}) dG) - alpha^T dr``.

    Args:
        params: hyperparameters (``length_scale``, ``noise``, ``prior_mean`` may be traced).
        X: ``(N, d)`` inputs.
        y: ``(N,)`` targets.
        mask: optional ``(N,)`` bool, True for the rows that count.
        coef: optional ``(N, d + 1)`` functional coefficients of gradient observations (see
            :class:`jaxgpis.GPISState`); None for values only.
        prior: optional prior mean function (:class:`jaxgpis.priors.PriorParams`): the LML of
            the residual ``y - m_rows`` (:func:`jaxgpis.gpis.prior_rows`); None is the constant
            ``params.prior_mean``.

    Returns:
        Scalar LML in the dtype of ``X``; NaN if ``G`` is not numerically positive definite.
    """
    X = _float(X)
    y = jnp.asarray(y, X.dtype)
    G = gram(params, X, coef, mask)
    r = y - prior_rows(params, prior, X, coef)
    if mask is None:
        n = jnp.asarray(X.shape[0], X.dtype)
    else:
        mask = jnp.asarray(mask, bool)
        r = jnp.where(mask, r, 0.0)
        n = jnp.sum(mask).astype(X.dtype)
    return _gaussian_lml(G, r) - 0.5 * n * _LOG_2PI


def state_log_marginal_likelihood(state: GPISState, params: GPISParams | None = None) -> jax.Array:
    """LML of the valid data of a GPIS state.

    With ``params=None`` it reads the stored factor (``-w.w/2 - sum log diag L - n/2 log 2 pi``,
    ``O(cap)``, no refactorisation; not differentiable w.r.t. the hyperparameters). With
    ``params`` it refactorises under those parameters (``O(cap^3)``, differentiable).

    Args:
        state: the GPIS.
        params: hyperparameters to evaluate, or None for the state's own (from its factor).

    Returns:
        Scalar LML.
    """
    if params is not None:
        return log_marginal_likelihood(
            params, state.X, state.y, valid_mask(state), state.coef, state.prior
        )
    valid = valid_mask(state)
    logdiag = jnp.where(valid, jnp.log(jnp.where(valid, jnp.diagonal(state.Lt), 1.0)), 0.0)
    n = state.n.astype(state.dtype)
    return -0.5 * jnp.dot(state.w, state.w) - jnp.sum(logdiag) - 0.5 * n * _LOG_2PI


# ----------------------------------------------------------------------------------------------
# fitting


class _Static(NamedTuple):
    """Static part of the fit configuration (changing it recompiles)."""

    optimizer: str
    learn_prior_mean: bool
    mean_bounded: bool
    memory_size: int


class _Dynamic(NamedTuple):
    """Traced part: changing bounds, steps, tol or the learning rate does not recompile."""

    lo: jax.Array  # (3,) lower bounds of (log l, log sigma_n, m)
    hi: jax.Array  # (3,) upper bounds
    steps: jax.Array
    tol: jax.Array
    learning_rate: jax.Array


def _to_box(u, lo, hi):
    return lo + (hi - lo) * jax.nn.sigmoid(u)


def _from_box(v, lo, hi):
    s = jnp.clip((v - lo) / (hi - lo), 1e-3, 1.0 - 1e-3)  # start strictly inside the box
    return jnp.log(s) - jnp.log1p(-s)


def _unpack(u: jax.Array, base: GPISParams, st: _Static, dy: _Dynamic) -> GPISParams:
    m = base.prior_mean
    if st.learn_prior_mean:
        m = _to_box(u[2], dy.lo[2], dy.hi[2]) if st.mean_bounded else u[2]
    return dataclasses.replace(
        base,
        length_scale=jnp.exp(_to_box(u[0], dy.lo[0], dy.hi[0])),
        noise=jnp.exp(_to_box(u[1], dy.lo[1], dy.hi[1])),
        prior_mean=m,
    )


def _pack(p: GPISParams, st: _Static, dy: _Dynamic) -> jax.Array:
    u = [
        _from_box(jnp.log(p.length_scale), dy.lo[0], dy.hi[0]),
        _from_box(jnp.log(p.noise), dy.lo[1], dy.hi[1]),
    ]
    if st.learn_prior_mean:
        m = jnp.asarray(p.prior_mean, dy.lo.dtype)
        u.append(_from_box(m, dy.lo[2], dy.hi[2]) if st.mean_bounded else m)
    return jnp.stack(u)


def _run_adam(obj, u0, static: _Static, dy: _Dynamic):
    opt = optax.adam(dy.learning_rate)
    vg = jax.value_and_grad(obj)
    f0, g0 = vg(u0)

    def cond(c):
        return (c[2] < dy.steps) & (c[5] < 0)

    def body(c):
        u, ost, it, f, g, _ = c
        upd, ost = opt.update(g, ost, u)
        u_new = optax.apply_updates(u, upd)
        f_new, g_new = vg(u_new)
        finite = jnp.isfinite(f_new) & jnp.all(jnp.isfinite(g_new))
        done_g = finite & (optax.tree.norm(g_new) <= dy.tol)
        reason = jnp.where(~finite, FitStatus.NONFINITE, jnp.where(done_g, FitStatus.GTOL, -1))
        keep = lambda a, b: jnp.where(finite, a, b)
        return (keep(u_new, u), ost, it + 1, keep(f_new, f), keep(g_new, g), reason.astype(int))

    reason0 = jnp.where(optax.tree.norm(g0) <= dy.tol, FitStatus.GTOL, -1).astype(int)
    reason0 = jnp.where(jnp.isfinite(f0), reason0, FitStatus.NONFINITE)
    c = (u0, opt.init(u0), jnp.int32(0), f0, g0, reason0)
    u, _, it, f, g, reason = lax.while_loop(cond, body, c)
    return u, it, f, f0, g, jnp.where(reason < 0, FitStatus.MAX_STEPS, reason)


def _run_lbfgs(obj, u0, static: _Static, dy: _Dynamic):
    # The documented optax pattern: value and gradient of the last line search are reused
    # through ``value_and_grad_from_state``; the whole loop is a ``lax.while_loop``.
    opt = optax.lbfgs(memory_size=static.memory_size)
    vg = optax.value_and_grad_from_state(obj)
    ftol = 10.0 * float(jnp.finfo(u0.dtype).eps)
    f0 = obj(u0)

    def cond(c):
        return (c[2] < dy.steps) & (c[4] < 0)

    def body(c):
        u, ost, it, _, _ = c
        value, grad = vg(u, state=ost)
        upd, ost_new = opt.update(grad, ost, u, value=value, grad=grad, value_fn=obj)
        u_new = optax.apply_updates(u, upd)
        f_new = optax.tree.get(ost_new, "value")
        g_new = optax.tree.get(ost_new, "grad")
        finite = jnp.isfinite(f_new) & jnp.all(jnp.isfinite(g_new))
        gnorm = optax.tree.norm(g_new)
        decrease = value - f_new
        ok = finite & (decrease >= 0)
        stalled = ok & (decrease <= ftol * jnp.maximum(jnp.abs(f_new), 1.0))
        reason = jnp.where(
            ~finite,
            FitStatus.NONFINITE,
            jnp.where(
                gnorm <= dy.tol,
                FitStatus.GTOL,
                jnp.where(~ok | stalled, FitStatus.FTOL, -1),
            ),
        ).astype(int)
        keep_new = finite & (decrease >= 0)
        u_out = jnp.where(keep_new, u_new, u)
        ost_out = jax.tree.map(lambda a, b: jnp.where(keep_new, a, b), ost_new, ost)
        return (u_out, ost_out, it + 1, jnp.where(keep_new, f_new, value), reason)

    reason0 = jnp.where(jnp.isfinite(f0), -1, FitStatus.NONFINITE).astype(int)
    c = (u0, opt.init(u0), jnp.int32(0), f0, reason0)
    u, ost, it, f, reason = lax.while_loop(cond, body, c)
    _, g = vg(u, state=ost)  # stored gradient of the last accepted point (no extra evaluation)
    reason = jnp.where(reason < 0, FitStatus.MAX_STEPS, reason)
    reason = jnp.where(optax.tree.norm(g) <= dy.tol, FitStatus.GTOL, reason)
    return u, it, f, f0, g, reason


def _fit_impl(X, y, mask, init: GPISParams, dy: _Dynamic, static: _Static, coef=None, prior=None):
    dtype = X.dtype
    n = jnp.maximum(jnp.sum(mask), 1).astype(dtype)

    def obj(u):
        p = _unpack(u, init, static, dy)
        return -log_marginal_likelihood(p, X, y, mask, coef, prior) / n

    u0 = _pack(init, static, dy)
    run = _run_lbfgs if static.optimizer == "lbfgs" else _run_adam
    u, it, f, f0, g, reason = run(obj, u0, static, dy)
    p = _unpack(u, init, static, dy)
    params = p.cast(dtype)
    reason = reason.astype(jnp.int32)
    result = FitResult(
        lml=-f * n,
        initial_lml=-f0 * n,
        steps=it,
        converged=(reason == FitStatus.GTOL) | (reason == FitStatus.FTOL),
        grad_norm=optax.tree.norm(g),
        status=reason,
    )
    return params, result


_fit_jit = jax.jit(_fit_impl, static_argnames=("static",))


def _check_bounds(bounds, dtype) -> tuple:
    b = dict(DEFAULT_BOUNDS)
    if bounds is not None:
        unknown = set(bounds) - set(b)
        if unknown:
            raise ValueError(f"fit_hyperparameters: unknown bounds {sorted(unknown)}")
        b.update(bounds)
    out = []
    for name in ("length_scale", "noise", "prior_mean"):
        v = b[name]
        if v is None:
            if name != "prior_mean":
                raise ValueError(f"fit_hyperparameters: {name} needs bounds (lo, hi)")
            out.append(None)
            continue
        lo, hi = float(v[0]), float(v[1])
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"fit_hyperparameters: bounds for {name} must be lo < hi, got {v}")
        if name != "prior_mean" and lo <= 0:
            raise ValueError(f"fit_hyperparameters: bounds for {name} must be positive, got {v}")
        if name == "noise" and jnp.dtype(dtype) == jnp.float32 and (bounds or {}).get(name) is None:
            lo = max(lo, _NOISE_FLOOR_F32)
        out.append((lo, hi))
    return tuple(out)


def fit_hyperparameters(
    data: GPISState | tuple,
    init: GPISParams | None = None,
    optimizer: str = "lbfgs",
    steps: int | None = None,
    learn_prior_mean: bool = False,
    bounds: Mapping[str, tuple[float, float] | None] | None = None,
    tol: float | None = None,
    learning_rate: float = 0.05,
    memory_size: int = 10,
) -> tuple[GPISParams, FitResult]:
    """Maximise the log marginal likelihood over ``(log l, log sigma_n[, m])``.

    The parameters are optimised in unconstrained coordinates ``u`` mapped into the ``bounds``
    box by a logistic function of the log value (so the bounds hold exactly and the start is
    clipped strictly inside); the objective is ``-LML / n``. The whole loop is one jitted
    ``lax.while_loop`` and the function can itself be called inside ``jit`` (a GPIS state of a
    fixed capacity does not recompile as ``n`` changes).

    Args:
        data: a :class:`jaxgpis.GPISState` (its valid rows are used via a mask), or a tuple
            ``(X, y)`` / ``(X, y, mask)`` with ``X`` ``(N, d)``, ``y`` ``(N,)``, ``mask``
            ``(N,)`` bool.
        init: starting parameters (and the kernel, which is not learned); default the state's
            parameters, or ``GPISParams()`` for raw data.
        optimizer: ``"lbfgs"`` (``optax.lbfgs`` with its zoom line search) or ``"adam"``.
        steps: maximum iterations; default 100 (lbfgs) or 300 (adam).
        learn_prior_mean: also learn the constant prior mean ``m`` (off by default: with 0/1
            labels it moves towards the label average and shifts the zero level set).
        bounds: ``{"length_scale": (lo, hi), "noise": (lo, hi), "prior_mean": (lo, hi) | None}``;
            missing keys take :data:`DEFAULT_BOUNDS`. In float32 the default noise floor is
            raised to ``1e-2`` (a smaller noise makes ``G`` too ill-conditioned).
        tol: stop when the gradient norm of ``-LML / n`` in ``u`` falls below it; default
            ``1e-6`` (float64) or ``1e-4`` (float32).
        learning_rate: Adam step size in ``u`` (ignored by L-BFGS).
        memory_size: L-BFGS memory.

    Returns:
        ``(params, result)``: the fitted :class:`GPISParams` (leaves in the data's dtype) and a
        :class:`FitResult`.

    Raises:
        ValueError: (eagerly) for an unknown optimizer, bad bounds, or malformed data.
    """
    if optimizer not in ("lbfgs", "adam"):
        raise ValueError(
            f"fit_hyperparameters: optimizer must be 'lbfgs' or 'adam', got {optimizer!r}"
        )
    prior = None
    if isinstance(data, GPISState):
        X, y, mask, coef, prior = data.X, data.y, valid_mask(data), data.coef, data.prior
        init = data.params if init is None else init
        if learn_prior_mean and prior is not None:
            raise ValueError(
                "fit_hyperparameters: learn_prior_mean learns the constant params.prior_mean, "
                "which a state with a prior mean function (state.prior) does not use"
            )
    else:
        if not isinstance(data, tuple | list) or len(data) not in (2, 3):
            raise ValueError(
                "fit_hyperparameters: data must be a GPISState, (X, y) or (X, y, mask)"
            )
        X = _float(data[0])
        y = jnp.asarray(data[1], X.dtype)
        mask = jnp.ones(X.shape[:1], bool) if len(data) == 2 else jnp.asarray(data[2], bool)
        init = GPISParams() if init is None else init
        coef = None
    if X.ndim != 2 or y.shape != X.shape[:1] or mask.shape != X.shape[:1]:
        raise ValueError(
            f"fit_hyperparameters: need X (N, d), y (N,), mask (N,); got {X.shape}, {y.shape}, "
            f"{mask.shape}"
        )
    dtype = X.dtype
    steps = (100 if optimizer == "lbfgs" else 300) if steps is None else int(steps)
    if steps < 0:
        raise ValueError(f"fit_hyperparameters: steps must be >= 0, got {steps}")
    if tol is None:
        tol = 1e-4 if dtype == jnp.float32 else 1e-6
    bl, bn, bm = _check_bounds(bounds, dtype)
    static = _Static(optimizer, bool(learn_prior_mean), bm is not None, int(memory_size))
    bm = bm or (0.0, 1.0)
    dy = _Dynamic(
        lo=jnp.asarray([math.log(bl[0]), math.log(bn[0]), bm[0]], dtype),
        hi=jnp.asarray([math.log(bl[1]), math.log(bn[1]), bm[1]], dtype),
        steps=jnp.asarray(steps, jnp.int32),
        tol=jnp.asarray(tol, dtype),
        learning_rate=jnp.asarray(learning_rate, dtype),
    )
    return _fit_jit(X, y, mask, init.cast(dtype), dy, static=static, coef=coef, prior=prior)


# ----------------------------------------------------------------------------------------------
# refactorisation


def _refit_impl(state: GPISState, params: GPISParams) -> GPISState:
    f = factorize(params, state.X, state.y, state.coef, valid_mask(state), state.prior)
    return state._replace(
        Lt=jnp.where(f.ok, f.Lt, state.Lt),
        w=jnp.where(f.ok, f.w, state.w),
        params=_select(f.ok, params, state.params),
        status=f.status,
        n_rejected=state.n_rejected + (~f.ok).astype(jnp.int32),
    )


def _select(ok: jax.Array, a: GPISParams, b: GPISParams) -> GPISParams:
    if a.kernel != b.kernel:  # a kernel switch (host-side only, see refit): no fallback
        return a
    return jax.tree.map(lambda u, v: jnp.where(ok, u, v), a, b)


_refit_jit = jax.jit(_refit_impl)


def refit(state: GPISState, params: GPISParams | None = None) -> GPISState:
    """Rebuild a GPIS state's factor under new hyperparameters (one Cholesky of the capacity).

    Keeps the data, capacity and layout (identity in the padding); jittable. On failure (a
    non-positive-definite ``G``, e.g. a tiny noise in float32) the state is returned unchanged
    except for ``status`` / ``n_rejected``; eager calls raise :class:`jaxgpis.GPISError`.

    Args:
        state: the GPIS.
        params: new hyperparameters; None keeps the state's own. A different kernel is
            allowed in eager calls only.

    Returns:
        The refactorised state with ``params`` in the state's dtype.
    """
    params = (state.params if params is None else params).cast(state.dtype)
    concrete = is_concrete(state, params)
    if not concrete and params.kernel != state.params.kernel:
        raise ValueError("refit: changing the kernel is host-side only (not inside jit)")
    if concrete:
        new = _refit_jit(state, params)
        if int(new.status) != Status.OK:
            raise GPISError(
                "refit: G is not numerically positive definite for these hyperparameters "
                "(increase the noise)",
                Status(int(new.status)),
            )
        return new
    return _refit_impl(state, params)


def refactorize(state: GPISState) -> GPISState:
    """Recompute the Cholesky factor and ``w`` from the stored data and the state's parameters.

    Discards the round-off accumulated by incremental :func:`jaxgpis.add` /
    :func:`jaxgpis.remove`; ``O(cap^3)``. Same as ``refit(state)``.
    """
    return refit(state, None)
