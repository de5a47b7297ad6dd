"""Kernels and the covariance of linear functionals against closed forms written here.

The references are plain numpy in float64; the library runs in float32 and float64 with
dtype-keyed tolerances.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgpis import kernels

L = 0.2

# Relative tolerances of finite-difference references (central differences, h = 1e-4 in
# float64), keyed by the dtype the library runs in.
FD_TOL = {np.float32: 2e-3, np.float64: 1e-5}


def np_radial(name, d2, l):
    """Closed forms ``k(r^2)``: IMQ (eq. 7), squared exponential, Matern-5/2, multiscale."""
    if name == "multiscale":
        big = 3.0 * l
        return np_radial("matern52", d2, l) + big / np.sqrt(d2 + big**2)
    if name == "imq":
        return 1.0 / np.sqrt(d2 + l**2)
    if name == "se":
        return np.exp(-0.5 * d2 / l**2)
    s = np.sqrt(5.0 * d2) / l
    return (1.0 + s + s**2 / 3.0) * np.exp(-s)


def np_k(name, x1, x2, l=L):
    return np_radial(name, np.sum((np.asarray(x1) - np.asarray(x2)) ** 2), l)


def fd_joint(name, x1, x2, h=1e-4):
    """``(d+1, d+1)`` joint covariance of ``(f, grad f)`` by central differences of ``np_k``."""
    d = len(x1)
    E = np.eye(d) * h
    J = np.empty((d + 1, d + 1))
    J[0, 0] = np_k(name, x1, x2)
    for b in range(d):
        J[0, 1 + b] = (np_k(name, x1, x2 + E[b]) - np_k(name, x1, x2 - E[b])) / (2 * h)
        J[1 + b, 0] = (np_k(name, x1 + E[b], x2) - np_k(name, x1 - E[b], x2)) / (2 * h)
    for a in range(d):
        for b in range(d):
            J[1 + a, 1 + b] = (
                np_k(name, x1 + E[a], x2 + E[b])
                - np_k(name, x1 + E[a], x2 - E[b])
                - np_k(name, x1 - E[a], x2 + E[b])
                + np_k(name, x1 - E[a], x2 - E[b])
            ) / (4 * h * h)
    return J


# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kernel", [kernels.imq, kernels.squared_exponential, kernels.matern52, kernels.multiscale]
)
def test_kernel_radial_fast_path_matches_pairwise_definition(kernel):
    rng = np.random.default_rng(9)
    A, B = rng.normal(size=(7, 3)), rng.normal(size=(5, 3))
    K = np.asarray(kernels.cross_covariance(kernel, jnp.asarray(A), jnp.asarray(B), 0.3))
    ref = np.array([[float(kernel(jnp.asarray(a), jnp.asarray(b), 0.3)) for b in B] for a in A])
    np.testing.assert_allclose(K, ref, rtol=1e-12)
    g = jax.grad(kernel)(jnp.zeros(3), jnp.zeros(3), 0.3)
    assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.parametrize("name", ["imq", "se", "matern52", "multiscale"])
def test_kernel_values_match_closed_forms(name, dtype, tol):
    rtol, atol = tol
    rng = np.random.default_rng(3)
    A, B = rng.uniform(-0.3, 0.3, (6, 3)), rng.uniform(-0.3, 0.3, (5, 3))
    B[0] = A[0]  # one coincident pair: k(x, x) = 1 / l (IMQ) or 1
    d2 = ((A[:, None] - B[None]) ** 2).sum(-1)
    want = np_radial(name, d2, L)
    k = kernels.get_kernel(name)
    Aj, Bj, l = jnp.asarray(A, dtype), jnp.asarray(B, dtype), jnp.asarray(L, dtype)
    K = kernels.cross_covariance(k, Aj, Bj, l)  # radial fast path
    pair = np.array([[float(k(a, b, l)) for b in Bj] for a in Aj])  # definition of two points
    vec = kernels.kernel_vector(k, Aj[0], Bj, l)
    assert K.dtype == dtype and vec.dtype == dtype
    np.testing.assert_allclose(np.asarray(K), want, rtol=rtol, atol=atol)
    np.testing.assert_allclose(pair, want, rtol=rtol, atol=atol)
    np.testing.assert_allclose(np.asarray(vec), want[0], rtol=rtol, atol=atol)
    assert want[0, 0] == pytest.approx({"imq": 1.0 / L, "multiscale": 2.0}.get(name, 1.0))


@pytest.mark.parametrize("name", ["imq", "se", "matern52", "multiscale"])
def test_functional_covariance_entries_match_finite_differences(name, dtype):
    """Each entry of the joint covariance of ``(f, grad f)``: value, first and mixed second
    derivatives, against central differences of the closed-form kernel."""
    rng = np.random.default_rng(4)
    P1, P2 = rng.uniform(-0.3, 0.3, (3, 3)), rng.uniform(-0.3, 0.3, (3, 3))
    k = kernels.get_kernel(name)
    I4 = jnp.eye(4, dtype=dtype)
    for x1, x2 in zip(P1, P2, strict=True):
        X1 = jnp.broadcast_to(jnp.asarray(x1, dtype), (4, 3))
        X2 = jnp.broadcast_to(jnp.asarray(x2, dtype), (4, 3))
        J = kernels.functional_covariance(k, X1, I4, X2, I4, jnp.asarray(L, dtype))
        assert J.dtype == dtype
        want = fd_joint(name, x1, x2)
        scale = np.abs(want).max()
        np.testing.assert_allclose(
            np.asarray(J), want, rtol=FD_TOL[dtype], atol=FD_TOL[dtype] * scale
        )
        # values only on one side: the first column/row of the joint covariance
        Jv = kernels.functional_covariance(k, X1, I4, X2[:1], None, jnp.asarray(L, dtype))
        np.testing.assert_allclose(
            np.asarray(Jv)[:, 0], np.asarray(J)[:, 0], rtol=1e-5, atol=1e-6 * scale
        )


@pytest.mark.parametrize("name", ["imq", "se", "matern52", "multiscale"])
def test_functional_covariance_at_coincident_points_closed_form(name, dtype, tol):
    """At ``x1 = x2``: ``cov(f, df) = 0`` and ``cov(grad f, grad f) = -2 phi'(0) I``."""
    rtol, atol = tol
    minus_2dphi0 = {
        "imq": L**-3,
        "se": L**-2,
        "matern52": 5.0 / (3.0 * L**2),
        "multiscale": 5.0 / (3.0 * L**2) + (3.0 * L) ** -2,
    }[name]
    x = jnp.broadcast_to(jnp.asarray([0.1, -0.2, 0.05], dtype), (4, 3))
    I4 = jnp.eye(4, dtype=dtype)
    J = np.asarray(
        kernels.functional_covariance(kernels.get_kernel(name), x, I4, x, I4, jnp.asarray(L, dtype))
    )
    want = np.zeros((4, 4))
    want[0, 0] = {"imq": 1.0 / L, "multiscale": 2.0}.get(name, 1.0)
    want[1:, 1:] = minus_2dphi0 * np.eye(3)
    np.testing.assert_allclose(J, want, rtol=rtol, atol=atol * minus_2dphi0)


@pytest.mark.parametrize("kernel", ["imq", "se", "matern52"])
def test_functional_covariance_matches_finite_differences_of_the_kernel(kernel):
    rng = np.random.default_rng(1)
    X1, X2 = rng.uniform(-0.3, 0.3, (5, 3)), rng.uniform(-0.3, 0.3, (4, 3))
    C1, C2 = rng.normal(size=(5, 4)), rng.normal(size=(4, 4))
    k = kernels.get_kernel(kernel)
    got = np.asarray(kernels.functional_covariance(k, X1, C1, X2, C2, L))

    def kv(a, b):
        return float(k(jnp.asarray(a), jnp.asarray(b), L))

    h = 1e-4
    want = np.empty_like(got)
    for i in range(5):
        for j in range(4):
            a1, v1, a2, v2 = C1[i, 0], C1[i, 1:], C2[j, 0], C2[j, 1:]
            x1, x2 = X1[i], X2[j]
            d1 = (kv(x1 + h * v1, x2) - kv(x1 - h * v1, x2)) / (2 * h)
            d2 = (kv(x1, x2 + h * v2) - kv(x1, x2 - h * v2)) / (2 * h)
            d12 = (
                kv(x1 + h * v1, x2 + h * v2)
                - kv(x1 + h * v1, x2 - h * v2)
                - kv(x1 - h * v1, x2 + h * v2)
                + kv(x1 - h * v1, x2 - h * v2)
            ) / (4 * h * h)
            want[i, j] = a1 * a2 * kv(x1, x2) + a1 * d2 + a2 * d1 + d12
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5 * np.abs(want).max())
    # a user kernel without a radial profile takes the nested-jvp path: same numbers
    plain = lambda a, b, l: k(a, b, l)  # noqa: E731  (no .radial attribute)
    got2 = np.asarray(kernels.functional_covariance(plain, X1, C1, X2, C2, L))
    np.testing.assert_allclose(got2, got, rtol=1e-10, atol=1e-12)
