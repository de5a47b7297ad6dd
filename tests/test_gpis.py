"""GPIS core against a dense numpy reference (np.linalg.solve of the full system)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgpis as gp

# ---------------------------------------------------------------------------------------------
# independent reference, written here in plain numpy


def np_kernel(name, A, B, l):
    d2 = ((A[:, None, :] - B[None, :, :]) ** 2).sum(-1)
    if name == "imq":
        return 1.0 / np.sqrt(d2 + l**2)
    if name == "se":
        return np.exp(-0.5 * d2 / l**2)
    r = np.sqrt(d2)
    s = np.sqrt(5.0) * r / l
    return (1 + s + s**2 / 3) * np.exp(-s)


def np_posterior(X, y, Q, kernel="imq", l=0.2, sn=0.3, m=1.0):
    X, y, Q = (np.asarray(a, np.float64) for a in (X, y, Q))
    G = np_kernel(kernel, X, X, l) + sn**2 * np.eye(len(X))
    Kq = np_kernel(kernel, Q, X, l)
    mu = m + Kq @ np.linalg.solve(G, y - m)
    kqq = np.diag(np_kernel(kernel, Q, Q, l))
    var = kqq - np.einsum("ij,ji->i", Kq, np.linalg.solve(G, Kq.T))
    return mu, var


def np_grads_imq(X, y, x, l=0.2, sn=0.3, m=1.0):
    """Analytic eq. 4 and eq. 6 for the IMQ kernel: dk/dx = -(x - x_i) (|x - x_i|^2 + l^2)^-3/2."""
    G = np_kernel("imq", X, X, l) + sn**2 * np.eye(len(X))
    diff = x[None, :] - X
    k = 1.0 / np.sqrt((diff**2).sum(-1) + l**2)
    dk = -diff * (k**3)[:, None]  # (n, 3) = d kappa / dx
    b = np.linalg.solve(G, y - m)
    g_mu = dk.T @ b  # eq. 4
    g_var = 0.0 - 2.0 * dk.T @ np.linalg.solve(G, k)  # eq. 6, d k(x,x)/dx = 0
    return g_mu, g_var


def data(n, seed=0, dim=3):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-0.4, 0.4, size=(n, dim))
    y = (rng.random(n) < 0.4).astype(float)
    return X, y


# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kernel", ["imq", "se", "matern52"])
def test_fit_mean_variance_match_dense_reference(kernel, dtype, tol):
    X, y = data(60)
    Q = np.random.default_rng(1).uniform(-0.5, 0.5, size=(25, 3))
    params = gp.GPISParams(kernel=kernel)
    state = gp.fit(params, X.astype(dtype), y.astype(dtype), capacity=80)
    assert state.dtype == dtype
    mu_ref, var_ref = np_posterior(X, y, Q, kernel)
    Qd = jnp.asarray(Q, dtype)
    mu = jax.vmap(lambda q: gp.mean(state, q))(Qd)
    var = jax.vmap(lambda q: gp.variance(state, q))(Qd)
    mu_b, var_b = gp.predict(state, Qd)
    rtol, atol = tol
    for a, r in [(mu, mu_ref), (mu_b, mu_ref), (var, var_ref), (var_b, var_ref)]:
        assert a.dtype == dtype
        np.testing.assert_allclose(np.asarray(a), r, rtol=rtol, atol=atol * 10)


def test_empty_state_is_the_prior():
    state = gp.init(gp.GPISParams(), capacity=8)
    x = jnp.array([0.1, 0.2, 0.3])
    assert float(gp.mean(state, x)) == pytest.approx(1.0)
    assert float(gp.variance(state, x)) == pytest.approx(1 / 0.2)


def test_incremental_adds_and_removes_match_batch(dtype, tol):
    """>= 500 random adds with removes mixed in, against a batch fit of the surviving data."""
    rng = np.random.default_rng(3)
    params = gp.GPISParams()
    state = gp.init(params, capacity=640, dtype=dtype)
    add = jax.jit(gp.add, donate_argnums=0)
    remove = jax.jit(gp.remove, donate_argnums=0)
    kept_X, kept_y = [], []
    for step in range(560):
        x = rng.uniform(-0.5, 0.5, size=3)
        c = float(rng.random() < 0.5)
        state = add(state, jnp.asarray(x, dtype), jnp.asarray(c, dtype))
        kept_X.append(x)
        kept_y.append(c)
        if step % 7 == 6:
            i = int(rng.integers(0, len(kept_X)))
            state = remove(state, jnp.int32(i))
            kept_X.pop(i)
            kept_y.pop(i)
    assert int(state.status) == gp.Status.OK and int(state.n_rejected) == 0
    assert int(state.n) == len(kept_X) >= 480
    Xk, yk = np.array(kept_X), np.array(kept_y)
    np.testing.assert_allclose(np.asarray(state.X[: len(Xk)]), Xk, rtol=1e-6)
    Q = rng.uniform(-0.5, 0.5, size=(20, 3))
    mu_ref, var_ref = np_posterior(Xk, yk, Q)
    mu, var = gp.predict(state, jnp.asarray(Q, dtype))
    # float32 accumulates rounding over ~600 updates: looser but still tight bounds
    rtol, atol = (2e-2, 5e-3) if dtype == np.float32 else (1e-7, 1e-8)
    np.testing.assert_allclose(np.asarray(mu), mu_ref, rtol=rtol, atol=atol)
    np.testing.assert_allclose(np.asarray(var), var_ref, rtol=rtol, atol=atol)
    # the factor itself equals the batch Cholesky factor
    batch = gp.fit(params, Xk.astype(dtype), yk.astype(dtype), capacity=640)
    n = len(Xk)
    np.testing.assert_allclose(
        np.asarray(state.Lt[:n, :n]), np.asarray(batch.Lt[:n, :n]), rtol=rtol, atol=atol
    )


def test_add_many_matches_batch(dtype, tol):
    X, y = data(50, seed=5)
    params = gp.GPISParams()
    state = gp.fit(params, X[:20].astype(dtype), y[:20].astype(dtype), capacity=64)
    state = gp.add_many(state, X[20:36].astype(dtype), y[20:36].astype(dtype))
    state = jax.jit(gp.add_many)(state, X[36:].astype(dtype), y[36:].astype(dtype))
    assert int(state.n) == 50 and int(state.status) == 0
    Q = np.random.default_rng(6).uniform(-0.5, 0.5, size=(10, 3))
    mu_ref, var_ref = np_posterior(X, y, Q)
    mu, var = gp.predict(state, jnp.asarray(Q, dtype))
    rtol, atol = tol
    np.testing.assert_allclose(np.asarray(mu), mu_ref, rtol=rtol, atol=atol * 10)
    np.testing.assert_allclose(np.asarray(var), var_ref, rtol=rtol, atol=atol * 10)


def test_remove_oldest_keeps_a_sliding_window():
    X, y = data(30, seed=7)
    state = gp.fit(gp.GPISParams(), X[:10], y[:10], capacity=16)
    for i in range(10, 30):
        state = gp.remove(state, 0)
        state = gp.add(state, X[i], y[i])
    Q = X[:5] + 0.01
    mu_ref, var_ref = np_posterior(X[20:], y[20:], Q)
    mu, var = gp.predict(state, jnp.asarray(Q))
    np.testing.assert_allclose(np.asarray(mu), mu_ref, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(var), var_ref, rtol=1e-8)


def test_gradients_match_analytic_formulas_and_finite_differences(dtype):
    X, y = data(40, seed=8)
    state = gp.fit(gp.GPISParams(), X.astype(dtype), y.astype(dtype))
    x = np.array([0.05, -0.1, 0.2])
    g_mu_ref, g_var_ref = np_grads_imq(X, y, x)
    xd = jnp.asarray(x, dtype)
    g_mu = np.asarray(gp.mean_grad(state, xd))
    g_var = np.asarray(gp.variance_grad(state, xd))
    rtol = 2e-3 if dtype == np.float32 else 1e-8
    np.testing.assert_allclose(g_mu, g_mu_ref, rtol=rtol, atol=rtol * np.abs(g_mu_ref).max())
    np.testing.assert_allclose(g_var, g_var_ref, rtol=rtol, atol=rtol * np.abs(g_var_ref).max())
    n = np.asarray(gp.normal(state, xd))
    np.testing.assert_allclose(n, g_mu_ref / np.linalg.norm(g_mu_ref), rtol=rtol, atol=rtol)
    if dtype == np.float64:
        # central finite differences of the numpy reference, and the Hessian of the mean
        h = 1e-5
        fd_mu = np.array(
            [
                (np_posterior(X, y, [x + h * e])[0] - np_posterior(X, y, [x - h * e])[0])[0]
                / (2 * h)
                for e in np.eye(3)
            ]
        )
        np.testing.assert_allclose(g_mu, fd_mu, rtol=1e-6)
        H = np.asarray(gp.mean_hessian(state, xd))
        fd_H = np.stack(
            [
                (np_grads_imq(X, y, x + h * e)[0] - np_grads_imq(X, y, x - h * e)[0]) / (2 * h)
                for e in np.eye(3)
            ],
            1,
        )
        np.testing.assert_allclose(H, fd_H, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(H, H.T, atol=1e-10)


def test_user_kernel_callable():
    def rational_quadratic(x1, x2, l):
        return 1.0 / (1.0 + jnp.sum((x1 - x2) ** 2) / (2 * l**2)) ** 2

    X, y = data(20, seed=10)
    state = gp.fit(gp.GPISParams(kernel=rational_quadratic, noise=0.1), X, y)
    d2 = ((X[:, None] - X[None]) ** 2).sum(-1)
    G = 1 / (1 + d2 / (2 * 0.04)) ** 2 + 0.01 * np.eye(20)
    q = np.array([0.1, 0.0, -0.1])
    kq = 1 / (1 + ((q - X) ** 2).sum(-1) / 0.08) ** 2
    assert float(gp.mean(state, jnp.asarray(q))) == pytest.approx(
        1 + kq @ np.linalg.solve(G, y - 1), rel=1e-9
    )


def test_jit_and_vmap_of_fit_over_length_scales():
    X, y = data(30, seed=11)
    ls = jnp.array([0.1, 0.2, 0.4])
    q = jnp.array([0.0, 0.1, 0.0])

    def mean_at(l):
        s = gp.fit(gp.GPISParams(length_scale=l), X, y, capacity=32)
        return gp.mean(s, q), gp.variance(s, q)

    mus, vars_ = jax.jit(jax.vmap(mean_at))(ls)
    for l, mu, v in zip([0.1, 0.2, 0.4], mus, vars_, strict=True):
        mu_ref, var_ref = np_posterior(X, y, [np.asarray(q)], l=l)
        assert float(mu) == pytest.approx(mu_ref[0], rel=1e-9)
        assert float(v) == pytest.approx(var_ref[0], rel=1e-9)
    # vmap of add over a batch of states equals adding one by one
    states = jax.vmap(lambda l: gp.fit(gp.GPISParams(length_scale=l), X, y, capacity=32))(ls)
    xs = jnp.asarray(np.random.default_rng(0).uniform(-0.3, 0.3, size=(3, 3)))
    batched = jax.vmap(gp.add)(states, xs, jnp.zeros(3))
    for i, l in enumerate([0.1, 0.2, 0.4]):
        one = gp.add(gp.fit(gp.GPISParams(length_scale=l), X, y, capacity=32), xs[i], 0.0)
        np.testing.assert_allclose(np.asarray(batched.Lt[i]), np.asarray(one.Lt), atol=1e-12)


def test_grad_through_fit_wrt_length_scale_matches_finite_difference():
    X, y = data(25, seed=12)
    q = jnp.array([0.05, 0.05, 0.05])
    f = lambda l: gp.mean(gp.fit(gp.GPISParams(length_scale=l), X, y, capacity=32), q)
    g = float(jax.grad(f)(0.25))
    h = 1e-6
    fd = (np_posterior(X, y, [q], l=0.25 + h)[0] - np_posterior(X, y, [q], l=0.25 - h)[0]) / (2 * h)
    assert g == pytest.approx(fd[0], rel=1e-5)


def test_ensure_capacity_grows_geometrically_and_keeps_the_model():
    X, y = data(20, seed=13)
    s = gp.fit(gp.GPISParams(), X, y, capacity=20)
    s2 = gp.ensure_capacity(s, 21)
    assert s2.capacity >= 40 and s2.capacity % 128 == 0
    q = jnp.array([0.1, 0.1, 0.1])
    assert float(gp.mean(s2, q)) == pytest.approx(float(gp.mean(s, q)), rel=1e-12)
    s2 = gp.add(s2, X[0] + 0.05, 1.0)
    assert int(s2.n) == 21
    assert gp.ensure_capacity(s2, 30) is s2
