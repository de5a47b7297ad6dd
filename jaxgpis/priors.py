"""Geometric prior means for the GPIS: a superquadric fitted to the contacts.

The paper's GP (eq. 2) has a constant prior mean ``m = 1``: far from the data the model says
"free space". Where the probe never went (the middle of a box's top face) the zero level set is
then decided by the heavy tails of the kernel summing the contacts around it, and it bulges up
to 13 cm above the true face. A prior mean that already has the rough shape of the object fixes
that: the GP only models the residual ``y - m(x)``, so eq. 2 becomes

    mu_F(x) = m(x) + kappa(x)^T G^{-1} (Y - m(X)),

and where there are no data, ``mu_F`` falls back to the fitted shape instead of to ``1``.

The shape is a superquadric (Barr 1981) in a rotated, shifted body frame ``q = R^T (x - c)``
with semi-axes ``a`` and exponents ``(e1, e2)`` (``e = 1``: ellipsoid, ``e -> 0``: box). Its
inside-outside function, made homogeneous of degree one,

    f(q) = [ (|q1/a1|^(2/e2) + |q2/a2|^(2/e2))^(e2/e1) + |q3/a3|^(2/e1) ]^(e1/2),

gives the radial distance ``d(q) = |q| (1 - 1/f(q))`` (Jaklic et al. 2000): the signed distance,
along the ray from the centre, to the surface ``f = 1``; outside it is never less than the true
Euclidean distance. The prior mean saturates it like the labels (contact 0, free 1):

    m(x) = w tanh(s d(q)) + (1 - w) m0,

with slope ``s`` (1/m) and a blend weight ``w`` (``w = 0`` is the paper's constant ``m0``).
Everything is written in log space, so small exponents do not overflow in float32, and it is
differentiable everywhere (the GP normal eq. 5 is the autodiff gradient of prior + residual).

:func:`fit_prior` fits the superquadric with a fixed number of Levenberg-Marquardt steps
(jittable, fixed-capacity arrays with a mask): contacts should have ``d = 0`` (Cauchy-weighted,
so a few stray points do not drag the fit), free-space points should not be inside (a hinge),
and weak regularisers keep thin or partly seen objects from degenerating: log-axes towards the
principal extents of the contacts and an upper bound on them, exponents towards 1.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from jaxgpis.numerics import float_dtype, is_concrete, pad_rows

__all__ = [
    "PriorParams",
    "constant_prior",
    "fit_prior",
    "prior_mean",
    "prior_mean_batch",
    "prior_mean_rows",
    "radial_distance",
    "rotation_from_vector",
    "shape_function",
]

#: exponent range of the fit (convex superquadrics between a box and an ellipsoid)
EPS_RANGE = (0.1, 1.0)
_N_THETA = 11  # centre 3, rotation vector 3, log axes 3, exponents 2


class PriorParams(NamedTuple):
    """A superquadric prior mean (a pytree of arrays; batch it with ``vmap``).

    Attributes:
        center: ``(3,)`` centre ``c`` (world frame).
        rotation: ``(3, 3)`` rotation ``R``, columns are the body axes in the world frame.
        axes: ``(3,)`` semi-axes ``a`` (m), positive.
        eps: ``(2,)`` exponents ``(e1, e2)``: ``e1`` shapes the body-z profile, ``e2`` the
            cross-section in the body xy-plane.
        slope: ``()`` slope ``s`` (1/m) of ``tanh(s d)`` at the surface.
        weight: ``()`` blend ``w`` between the shape (1) and the constant ``m0`` (0).
        m0: ``()`` the constant prior mean (the paper's ``m = 1``).
        cost: ``()`` final robust fit cost per contact (m^2), for diagnostics.
    """

    center: Array
    rotation: Array
    axes: Array
    eps: Array
    slope: Array
    weight: Array
    m0: Array
    cost: Array


def constant_prior(m0: float = 1.0, dtype=None) -> PriorParams:
    """The paper's constant prior mean ``m0`` as :class:`PriorParams` (``weight = 0``)."""
    dt = float_dtype(m0) if dtype is None else dtype
    z = jnp.zeros((), dt)
    return PriorParams(
        center=jnp.zeros(3, dt),
        rotation=jnp.eye(3, dtype=dt),
        axes=jnp.full(3, 0.1, dt),
        eps=jnp.ones(2, dt),
        slope=jnp.asarray(10.0, dt),
        weight=z,
        m0=jnp.asarray(m0, dt),
        cost=z,
    )


def shape_function(axes: Array, eps: Array, q: Array) -> Array:
    """``log f(q)`` of the degree-one superquadric function (body frame). ``(3,) -> ()``.

    ``f = 1`` on the surface, ``f(t q) = t f(q)``. Squares are floored at a tiny value so the
    log and its gradient stay finite at the centre and on the coordinate planes.
    """
    tiny = jnp.asarray(jnp.finfo(q.dtype).tiny ** 0.25, q.dtype)
    s = jnp.log((q / axes) ** 2 + tiny)  # log |q_i / a_i|^2
    e1, e2 = eps[0], eps[1]
    xy = jnp.logaddexp(s[0] / e2, s[1] / e2) * (e2 / e1)
    return 0.5 * e1 * jnp.logaddexp(xy, s[2] / e1)


def radial_distance(params: PriorParams, x: ArrayLike) -> Array:
    """Signed radial distance ``d = |q| (1 - 1/f(q))`` (m) from ``x`` to the superquadric.

    Negative inside. ``(3,) -> ()``.
    """
    x = jnp.asarray(x)
    q = (x - params.center) @ params.rotation
    log_f = shape_function(params.axes, params.eps, q)
    tiny = jnp.asarray(jnp.finfo(q.dtype).tiny ** 0.25, q.dtype)
    log_r = 0.5 * jnp.log(jnp.sum(q * q) + tiny)
    return jnp.exp(log_r) - jnp.exp(log_r - log_f)


def prior_mean(params: PriorParams, x: ArrayLike) -> Array:
    """Prior mean ``m(x) = w tanh(s d(x)) + (1 - w) m0`` at one point. ``(3,) -> ()``.

    Jittable and differentiable; with ``weight = 0`` it is the constant ``m0`` exactly.
    """
    d = radial_distance(params, x)
    w = params.weight
    return w * jnp.tanh(params.slope * d) + (1 - w) * params.m0


def prior_mean_batch(params: PriorParams, X: ArrayLike) -> Array:
    """:func:`prior_mean` at many points. ``(n, 3) -> (n,)``."""
    return jax.vmap(prior_mean, (None, 0))(params, jnp.asarray(X))


def prior_mean_rows(params: PriorParams, X: ArrayLike, coef: ArrayLike | None = None) -> Array:
    """Prior means of GP observation rows: ``m(x_i)``, or ``a_i m(x_i) + v_i . grad m(x_i)``.

    The prior of a row observing the linear functional ``a f(x) + v . grad f(x)`` (a GPIS
    state's ``coef``) is that functional of ``m``; the directional derivative is one ``jvp``.

    Args:
        params: the prior.
        X: ``(n, 3)`` points.
        coef: optional ``(n, 4)`` rows ``(a, v)``; None for values (``(1, 0, 0, 0)``).

    Returns:
        ``(n,)`` prior means of the rows.
    """
    X = jnp.asarray(X)
    if coef is None:
        return prior_mean_batch(params, X)
    coef = jnp.asarray(coef, X.dtype)

    def row(x, c):
        m, dm = jax.jvp(lambda z: prior_mean(params, z), (x,), (c[1:],))
        return c[0] * m + dm

    return jax.vmap(row)(X, coef)


def rotation_from_vector(w: Array) -> Array:
    """Rodrigues' formula ``exp([w]_x)`` with a Taylor branch near ``w = 0``. ``(3,) -> (3, 3)``."""
    t2 = jnp.sum(w * w)
    small = t2 < 1e-8
    t2s = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(t2s)
    a = jnp.where(small, 1 - t2 / 6, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24, (1 - jnp.cos(t)) / t2s)
    K = jnp.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]], dtype=w.dtype)
    return jnp.eye(3, dtype=w.dtype) + a * K + b * (K @ K)


def _unpack(theta: Array, R0: Array, dtype) -> tuple[Array, Array, Array, Array]:
    lo, hi = EPS_RANGE
    center = theta[0:3]
    R = R0 @ rotation_from_vector(theta[3:6])
    axes = jnp.exp(theta[6:9])
    eps = lo + (hi - lo) * jax.nn.sigmoid(theta[9:11])
    return center, R, axes, eps


def _pca_frame(X: Array, w: Array, unit: Array = 1.0) -> tuple[Array, Array, Array]:
    """Weighted mean, principal axes (columns, right-handed) and ``sqrt(3 var)`` extents, each
    at least ``unit`` mm (``unit``: the fit's length unit, 1 at the default scale)."""
    sw = jnp.maximum(jnp.sum(w), 1)
    mu = jnp.sum(w[:, None] * X, 0) / sw
    D = X - mu
    C = (w[:, None] * D).T @ D / sw
    evals, evecs = jnp.linalg.eigh(C + 1e-12 * unit**2 * jnp.eye(3, dtype=X.dtype))
    evecs = evecs.at[:, 2].multiply(jnp.sign(jnp.linalg.det(evecs)))
    return mu, evecs, jnp.sqrt(3 * jnp.maximum(evals, 0)) + 1e-3 * unit


def fit_prior(
    X: ArrayLike,
    mask: ArrayLike | None = None,
    free: ArrayLike | None = None,
    free_mask: ArrayLike | None = None,
    *,
    slope: float = 10.0,
    m0: float = 1.0,
    iters: int = 40,
    ellipsoid: bool = False,
    scale: float = 0.02,
    free_weight: float = 1.0,
    axes_weight: float = 0.01,
    eps_weight: float = 0.01,
    max_axes_factor: float = 1.5,
) -> PriorParams:
    """Fits a superquadric prior mean to contact points (Levenberg-Marquardt, jittable).

    The objective (per contact, masked) is

        sum_i rho(d(x_i)) + free_weight sum_j relu(-d(z_j))^2
        + n (axes_weight |log a - log a0|^2 + eps_weight |e - 1|^2 + 100 |relu(log a/amax)|^2)

    with the Cauchy loss ``rho`` of scale ``scale`` (m), done by re-weighting in every step;
    ``a0`` are the principal extents of the contacts and ``amax = max_axes_factor`` times
    their largest half-spread. It starts from that principal frame (so the body axes follow
    the object's, not the world's) and takes ``iters`` damped Gauss-Newton steps, each accepted
    only if it lowers the cost. Static arguments: ``iters``, ``ellipsoid`` (keep ``e = 1``).

    Args:
        X: ``(n, 3)`` contact points (label 0).
        mask: ``(n,)`` bool, which rows of ``X`` are valid (all by default); lets a
            fixed-capacity buffer be fitted without recompiling.
        free: ``(k, 3)`` free-space points (label 1), optional.
        free_mask: ``(k,)`` bool validity of ``free``.
        slope: ``s`` of the returned prior (1/m).
        m0: the constant the prior saturates to far out (the paper's 1).
        iters: LM steps (static).
        ellipsoid: fit an ellipsoid only (exponents fixed at 1).
        scale: Cauchy scale (m) of the contact residuals.
        free_weight: weight of the free-space hinge.
        axes_weight, eps_weight: ridge weights per contact (see above).
        max_axes_factor: soft upper bound on the semi-axes, relative to the contacts' spread.

    Returns:
        :class:`PriorParams` with ``weight = 1`` where the fit is finite, else the constant
        prior (``weight = 0``), and the final cost per contact in ``cost``.

    Raises:
        ValueError: (eagerly) on wrongly shaped or non-finite inputs or fewer than 4 contacts.
    """
    X = jnp.asarray(X)
    dt = float_dtype(X)
    X = X.astype(dt)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"X must have shape (n, 3), got {X.shape}")
    mask = jnp.ones(X.shape[0], bool) if mask is None else jnp.asarray(mask, bool)
    if free is None:
        free = jnp.zeros((1, 3), dt)
        free_mask = jnp.zeros(1, bool)
    free = jnp.asarray(free, dt)
    if free.ndim != 2 or free.shape[1] != 3:
        raise ValueError(f"free must have shape (k, 3), got {free.shape}")
    free_mask = jnp.ones(free.shape[0], bool) if free_mask is None else jnp.asarray(free_mask, bool)
    if mask.shape != X.shape[:1] or free_mask.shape != free.shape[:1]:
        raise ValueError("mask / free_mask must match the number of rows of X / free")
    if is_concrete(X, mask, free, free_mask):
        n_valid = int(np.sum(np.asarray(mask)))
        if n_valid < 4:
            raise ValueError(f"fit_prior needs at least 4 contacts, got {n_valid}")
        if not (np.all(np.isfinite(np.asarray(X)[np.asarray(mask)]))):
            raise ValueError("contact points must be finite")
        if not np.all(np.isfinite(np.asarray(free)[np.asarray(free_mask)])):
            raise ValueError("free-space points must be finite")
        # eager calls: pad to a power-of-two number of rows (masked), so that fits of growing
        # data compile once per bucket instead of once per size (the fit is 2-3 s to compile)
        X, mask = _bucketed(X, mask)
        free, free_mask = _bucketed(free, free_mask)
    hyper = jnp.asarray(
        [slope, m0, scale, free_weight, axes_weight, eps_weight, max_axes_factor], dt
    )
    return _fit_jit(X, mask, free, free_mask, hyper, iters=iters, ellipsoid=ellipsoid)


def _bucketed(P: jax.Array, mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Concrete ``(P, mask)`` for the jitted fit: the masked rows set to the first valid one
    (finite: the masked sums would turn a NaN into NaN times 0) and padded to
    ``max(16, 2^k)`` rows (:func:`~jaxgpis.numerics.pad_rows`), on the host."""
    m = np.asarray(mask, bool)
    Q = np.asarray(P)
    if m.any() and not m.all():
        Q = np.where(m[:, None], Q, Q[np.flatnonzero(m)[0]])
    rows, valid = pad_rows(Q, 16, m)
    return jnp.asarray(rows), jnp.asarray(valid)


def _fit_impl(X, mask, free, free_mask, hyper, *, iters: int, ellipsoid: bool) -> PriorParams:
    dt = X.dtype
    slope, m0, scale, free_w, axes_w, eps_w, amax_f = (hyper[i] for i in range(7))
    w = mask.astype(dt)
    wf = free_mask.astype(dt)
    n = jnp.maximum(jnp.sum(w), 1)
    # the fit's own lengths (floors, damping) in units of its Cauchy scale: exactly the
    # defaults' at 2 cm, and scaled with it, so a scaled object gets the scaled fit
    unit = scale / 0.02
    mu, R0, a0 = _pca_frame(X, w, unit)
    spread = jnp.max(jnp.where(mask[:, None], jnp.abs((X - mu) @ R0), 0), axis=0)
    log_amax = jnp.log(amax_f * jnp.maximum(spread, 1e-2 * unit))
    free_dims = jnp.ones(_N_THETA, dt).at[9:11].set(0.0 if ellipsoid else 1.0)

    def dist(theta, x):
        c, R, axes, eps = _unpack(theta, R0, dt)
        p = PriorParams(c, R, axes, eps, slope, jnp.ones((), dt), m0, jnp.zeros((), dt))
        return radial_distance(p, x)

    def residuals(theta, rw):
        dc = jax.vmap(dist, (None, 0))(theta, X) * jnp.sqrt(rw * w)
        df = jax.nn.relu(-jax.vmap(dist, (None, 0))(theta, free)) * jnp.sqrt(free_w * wf)
        _, _, _, eps = _unpack(theta, R0, dt)
        la = theta[6:9]
        reg = jnp.sqrt(n) * jnp.concatenate(
            [
                jnp.sqrt(axes_w) * scale * (la - jnp.log(a0)),
                jnp.sqrt(eps_w) * scale * (eps - 1) * (0 if ellipsoid else 1),
                10 * scale * jax.nn.relu(la - log_amax),
            ]
        )
        return jnp.concatenate([dc, df, reg])

    def robust_w(theta):
        d = jax.vmap(dist, (None, 0))(theta, X)
        return 1 / (1 + (d / scale) ** 2)

    def cost(theta):
        d = jax.vmap(dist, (None, 0))(theta, X)
        rho = 0.5 * scale**2 * jnp.log1p((d / scale) ** 2) * w
        r = residuals(theta, jnp.zeros_like(d))  # free and regulariser rows only
        return jnp.sum(rho) + 0.5 * jnp.sum(r**2)

    def step(_, carry):
        theta, lam, c_old = carry
        rw = robust_w(theta)
        r = residuals(theta, rw)
        J = jax.jacfwd(residuals)(theta, rw) * free_dims
        A = J.T @ J
        g = J.T @ r
        A = A + lam * (jnp.diag(jnp.diag(A)) + 1e-9 * unit**2 * jnp.eye(_N_THETA, dtype=dt))
        A = A + jnp.diag(1 - free_dims)
        delta = -jnp.linalg.solve(A, g) * free_dims
        theta_new = theta + delta
        c_new = cost(theta_new)
        ok = jnp.isfinite(c_new) & (c_new < c_old)
        theta = jnp.where(ok, theta_new, theta)
        lam = jnp.clip(jnp.where(ok, lam * 0.3, lam * 10), 1e-6, 1e6)
        return theta, lam, jnp.where(ok, c_new, c_old)

    def solve(theta0):
        carry = (theta0, jnp.asarray(1e-2, dt), cost(theta0))
        theta, _, c = jax.lax.fori_loop(0, iters, step, carry)
        return theta, jnp.where(jnp.isfinite(c), c, jnp.inf)

    # multi-start: the principal frame is ambiguous when two extents are equal (a square box:
    # any rotation about its axis), so also start 45 degrees off about each principal axis, and
    # from a rounded (e = 0.9) and a boxy (e = 0.3) profile; keep the lowest cost
    lo, hi = EPS_RANGE
    logit = lambda e: float(np.log((e - lo) / (hi - e)))  # noqa: E731
    e_starts = [20.0] if ellipsoid else [logit(0.9), logit(0.3)]
    rots = np.vstack([np.zeros(3), 0.25 * np.pi * np.eye(3)])
    starts = jnp.asarray(
        [np.r_[np.zeros(3), r, np.zeros(3), e, e] for r in rots for e in e_starts], dt
    )
    starts = starts.at[:, 0:3].set(mu).at[:, 6:9].set(jnp.log(a0))
    thetas, costs = jax.vmap(solve)(starts)
    best = jnp.argmin(costs)
    theta, c = thetas[best], costs[best]
    center, R, axes, eps = _unpack(theta, R0, dt)
    good = jnp.all(jnp.isfinite(theta)) & jnp.isfinite(c)
    return PriorParams(
        center=jnp.where(good, center, 0),
        rotation=jnp.where(good, R, jnp.eye(3, dtype=dt)),
        axes=jnp.where(good, axes, 0.1),
        eps=jnp.where(good, eps, 1),
        slope=slope,
        weight=jnp.where(good, 1, 0).astype(dt),
        m0=m0,
        cost=c / n,
    )


_fit_jit = jax.jit(_fit_impl, static_argnames=("iters", "ellipsoid"))
