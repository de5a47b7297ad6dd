"""Covariance kernels as pure functions of two points.

Every kernel has the signature ``k(x1, x2, length_scale) -> scalar`` for single points ``x1, x2`` of
shape ``(d,)``. Batched evaluation is done with ``jax.vmap`` (see :func:`cross_covariance`), and
derivatives with ``jax.grad``, so a user-supplied kernel only needs to follow the same signature and
be twice differentiable (the GPIS needs the mean's gradient and Hessian, and the variance gradient).

The default is the inverse-multiquadric kernel of the paper (eq. 7), which has no amplitude
parameter: ``k(x, x) = 1 / l``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxgpis.numerics import safe_sqrt

Kernel = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]


def _sqdist(x1: jax.Array, x2: jax.Array) -> jax.Array:
    d = x1 - x2
    return jnp.dot(d, d)


def imq(x1: jax.Array, x2: jax.Array, length_scale: jax.Array) -> jax.Array:
    """Inverse-multiquadric kernel, eq. 7: ``(||x1 - x2||^2 + l^2)^(-1/2)``.

    Args:
        x1: ``(d,)`` point.
        x2: ``(d,)`` point.
        length_scale: scalar ``l > 0``.

    Returns:
        Scalar covariance; ``k(x, x) = 1 / l``.
    """
    return jax.lax.rsqrt(_sqdist(x1, x2) + length_scale**2)


def squared_exponential(x1: jax.Array, x2: jax.Array, length_scale: jax.Array) -> jax.Array:
    """Squared-exponential kernel ``exp(-||x1 - x2||^2 / (2 l^2))`` (unit amplitude).

    Args:
        x1: ``(d,)`` point.
        x2: ``(d,)`` point.
        length_scale: scalar ``l > 0``.

    Returns:
        Scalar covariance; ``k(x, x) = 1``.
    """
    return jnp.exp(-0.5 * _sqdist(x1, x2) / length_scale**2)


def matern52(x1: jax.Array, x2: jax.Array, length_scale: jax.Array) -> jax.Array:
    """Matérn-5/2 kernel ``(1 + s + s^2/3) exp(-s)`` with ``s = sqrt(5) ||x1 - x2|| / l``.

    The distance uses a safe square root, so gradients are finite (and exact: zero) at
    ``x1 == x2``. Second derivatives exactly at coincident points are not exact (a measure-zero
    set).

    Args:
        x1: ``(d,)`` point.
        x2: ``(d,)`` point.
        length_scale: scalar ``l > 0``.

    Returns:
        Scalar covariance; ``k(x, x) = 1``.
    """
    d2 = _sqdist(x1, x2)
    r = safe_sqrt(d2)
    s = jnp.sqrt(5.0).astype(r.dtype) * r / length_scale
    return (1.0 + s + 5.0 * d2 / (3.0 * length_scale**2)) * jnp.exp(-s)


# Radial profiles k(r^2, l) of the built-in kernels: batched evaluation computes squared distances
# once per axis and applies the profile elementwise, which vectorises far better than a vmap over
# (point, point) pairs with a length-3 inner reduction (about 10x faster on CPU).
imq.radial = lambda d2, l: jax.lax.rsqrt(d2 + l**2)
squared_exponential.radial = lambda d2, l: jnp.exp(-0.5 * d2 / l**2)


def _matern52_radial(d2, l):
    r = safe_sqrt(d2)
    s = jnp.sqrt(5.0).astype(r.dtype) * r / l
    return (1.0 + s + 5.0 * d2 / (3.0 * l**2)) * jnp.exp(-s)


matern52.radial = _matern52_radial


def _matern52_jets(d2, l):
    # closed forms in s = r^2 (autodiff of the profile would give 0 * inf at r = 0):
    # phi' = -(a^2 / 6)(1 + a r) e^{-a r}, phi'' = (a^4 / 12) e^{-a r}, a = sqrt(5) / l
    r = safe_sqrt(d2)
    a = jnp.sqrt(5.0).astype(r.dtype) / l
    e = jnp.exp(-a * r)
    phi = (1.0 + a * r + a**2 * d2 / 3.0) * e
    return phi, -(a**2 / 6.0) * (1.0 + a * r) * e, (a**4 / 12.0) * e


matern52.radial_jets = _matern52_jets

#: the long-range part of :func:`multiscale`: an IMQ of length ``MULTISCALE_RATIO * l``
MULTISCALE_RATIO = 3.0


def multiscale(x1: jax.Array, x2: jax.Array, length_scale: jax.Array) -> jax.Array:
    """Two length scales in one kernel: Matérn-5/2 at ``l`` plus an IMQ at ``L = 3 l``,
    scaled to unit amplitude: ``k = matern52(r; l) + L / sqrt(r^2 + L^2)``.

    The short part resolves edges and holes near the data; the heavy-tailed long part (the
    paper's kernel, eq. 7) keeps a closed, consistent inside and outside between distant
    contacts, where a short kernel alone falls back to its prior mean everywhere (an object of
    thin shells around the touched patches). ``k(x, x) = 2``.

    Args:
        x1: ``(d,)`` point.
        x2: ``(d,)`` point.
        length_scale: scalar ``l > 0`` of the short part.

    Returns:
        Scalar covariance.
    """
    L = MULTISCALE_RATIO * length_scale
    return matern52(x1, x2, length_scale) + L * imq(x1, x2, L)


def _multiscale_radial(d2, l):
    L = MULTISCALE_RATIO * l
    return _matern52_radial(d2, l) + L * jax.lax.rsqrt(d2 + L**2)


def _multiscale_jets(d2, l):
    L = MULTISCALE_RATIO * l
    phi, d1, dd = _matern52_jets(d2, l)
    u = jax.lax.rsqrt(d2 + L**2)  # (s + L^2)^(-1/2): phi = L u, phi' = -L u^3 / 2, ...
    return phi + L * u, d1 - 0.5 * L * u**3, dd + 0.75 * L * u**5


multiscale.radial = _multiscale_radial
multiscale.radial_jets = _multiscale_jets

KERNELS: dict[str, Kernel] = {
    "imq": imq,
    "se": squared_exponential,
    "squared_exponential": squared_exponential,
    "matern52": matern52,
    "multiscale": multiscale,
}


def get_kernel(kernel: str | Kernel) -> Kernel:
    """Resolve a kernel name (``"imq"``, ``"se"``, ``"matern52"``) or pass a callable through.

    Raises:
        ValueError: for an unknown name or a non-callable.
    """
    if callable(kernel):
        return kernel
    if isinstance(kernel, str) and kernel in KERNELS:
        return KERNELS[kernel]
    raise ValueError(f"unknown kernel {kernel!r}; use one of {sorted(KERNELS)} or a callable")


def cross_covariance(
    kernel: Kernel, X1: jax.Array, X2: jax.Array, length_scale: jax.Array
) -> jax.Array:
    """Covariance matrix ``K[i, j] = k(X1[i], X2[j])``.

    Args:
        kernel: a kernel function of two points.
        X1: ``(n1, d)`` points.
        X2: ``(n2, d)`` points.
        length_scale: scalar.

    Returns:
        ``(n1, n2)`` matrix.
    """
    radial = getattr(kernel, "radial", None)
    if radial is not None:
        return radial(pairwise_sqdist(X1, X2), length_scale)
    row = jax.vmap(kernel, in_axes=(None, 0, None))
    return jax.vmap(row, in_axes=(0, None, None))(X1, X2, length_scale)


def pairwise_sqdist(X1: jax.Array, X2: jax.Array) -> jax.Array:
    """Squared distances ``(n1, n2)``, accumulated axis by axis (exact, no cancellation)."""
    d2 = jnp.zeros((X1.shape[0], X2.shape[0]), jnp.result_type(X1, X2))
    for a in range(X1.shape[-1]):
        d2 = d2 + (X1[:, a, None] - X2[None, :, a]) ** 2
    return d2


def kernel_vector(kernel: Kernel, x: jax.Array, X: jax.Array, length_scale: jax.Array) -> jax.Array:
    """``(k(x, X[i]))_i`` for one ``(d,)`` point against ``(n, d)`` points."""
    radial = getattr(kernel, "radial", None)
    if radial is not None:
        d2 = jnp.zeros(X.shape[:1], jnp.result_type(x, X))
        for a in range(X.shape[-1]):
            d2 = d2 + (x[a] - X[:, a]) ** 2
        return radial(d2, length_scale)
    return jax.vmap(kernel, in_axes=(None, 0, None))(x, X, length_scale)


# ----------------------------------------------------------------------------------------------
# linear functionals: values and directional derivatives (gradient observations)


def radial_jets(kernel: Kernel):
    """``(phi, phi', phi'')`` of a radial kernel as functions of ``(s = r^2, l)``, or None.

    Uses the kernel's ``radial_jets`` attribute if it has one (Matern-5/2 does: its profile is
    not smooth in ``s`` at 0 under autodiff), else nested forward-mode autodiff of ``radial``.
    """
    jets = getattr(kernel, "radial_jets", None)
    if jets is not None:
        return jets
    radial = getattr(kernel, "radial", None)
    if radial is None:
        return None

    def by_autodiff(s, l):
        one = jnp.ones_like(s)
        first = lambda t: jax.jvp(lambda u: radial(u, l), (t,), (one,))  # noqa: E731
        (phi, d1), (_, d2) = jax.jvp(first, (s,), (one,))
        return phi, d1, d2

    return by_autodiff


def functional_covariance(
    kernel: Kernel,
    X1: jax.Array,
    C1: jax.Array | None,
    X2: jax.Array,
    C2: jax.Array | None,
    length_scale: jax.Array,
) -> jax.Array:
    """Covariance of linear observations ``a f(x) + v . grad f(x)`` of a GP with kernel ``k``.

    Row ``i`` of a coefficient matrix ``C = [a | v]`` (shape ``(n, d + 1)``) describes the
    functional ``L_i f = a_i f(x_i) + v_i . grad f(x_i)``: ``(1, 0)`` is a value, ``(0, e_k)`` the
    k-th partial derivative. The covariance is ``c_i^T J(x_i, x_j) c_j`` with the joint
    covariance ``J = [[k, d_2 k], [d_1 k, d_1 d_2^T k]]`` of ``(f, grad f)``. For a radial
    kernel ``k = phi(|x - x'|^2)`` with ``r = x_i - x_j`` this is::

        a_i a_j phi - 2 phi' (a_i r.v_j - a_j r.v_i + v_i.v_j) - 4 phi'' (r.v_i)(r.v_j)

    (closed form, matrix products only); any other kernel goes through nested ``jax.jvp`` per
    pair. ``C = None`` means all rows are values (then this equals :func:`cross_covariance`).

    Args:
        kernel: kernel of two points.
        X1: ``(n1, d)`` points.
        C1: ``(n1, d + 1)`` coefficients or None.
        X2: ``(n2, d)`` points.
        C2: ``(n2, d + 1)`` coefficients or None.
        length_scale: scalar.

    Returns:
        ``(n1, n2)`` covariance matrix.
    """
    if C1 is None and C2 is None:
        return cross_covariance(kernel, X1, X2, length_scale)
    jets = radial_jets(kernel)
    if jets is None:
        return _functional_autodiff(kernel, X1, C1, X2, C2, length_scale)
    dt = jnp.result_type(X1, X2)
    shape = (X1.shape[0], X2.shape[0])
    d2 = jnp.zeros(shape, dt)
    rv1 = jnp.zeros(shape, dt)  # r . v_i  (r = x_i - x_j, v_i from C1)
    rv2 = jnp.zeros(shape, dt)  # r . v_j
    for a in range(X1.shape[-1]):
        diff = X1[:, a, None] - X2[None, :, a]
        d2 = d2 + diff**2
        if C1 is not None:
            rv1 = rv1 + diff * C1[:, 1 + a, None]
        if C2 is not None:
            rv2 = rv2 + diff * C2[None, :, 1 + a]
    phi, dphi, ddphi = jets(d2, length_scale)
    a1 = 1.0 if C1 is None else C1[:, 0, None]
    a2 = 1.0 if C2 is None else C2[None, :, 0]
    lin = jnp.zeros(shape, dt)
    if C2 is not None:
        lin = lin + a1 * rv2
    if C1 is not None:
        lin = lin - a2 * rv1
    cov = a1 * a2 * phi
    if C1 is not None and C2 is not None:
        lin = lin + C1[:, 1:] @ C2[:, 1:].T
        cov = cov - 4.0 * ddphi * rv1 * rv2
    return cov - 2.0 * dphi * lin


def _functional_autodiff(kernel, X1, C1, X2, C2, length_scale):
    d = X1.shape[-1]
    dt = jnp.result_type(X1, X2)
    e0 = jnp.zeros((d + 1,), dt).at[0].set(1.0)
    C1 = jnp.broadcast_to(e0, (X1.shape[0], d + 1)) if C1 is None else C1
    C2 = jnp.broadcast_to(e0, (X2.shape[0], d + 1)) if C2 is None else C2

    def pair(x1, c1, x2, c2):
        zero, one = jnp.zeros((), dt), jnp.ones((), dt)

        def along1(t1):
            def along2(t2):
                return kernel(x1 + t1 * c1[1:], x2 + t2 * c2[1:], length_scale)

            return jax.jvp(along2, (zero,), (one,))

        (k, k2), (k1, k12) = jax.jvp(along1, (zero,), (one,))
        return c1[0] * c2[0] * k + c1[0] * k2 + c2[0] * k1 + k12

    row = jax.vmap(pair, in_axes=(None, None, 0, 0))
    return jax.vmap(row, in_axes=(0, 0, None, None))(X1, C1, X2, C2)
