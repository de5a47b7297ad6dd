"""Gradient (surface-normal) observations against a dense numpy reference of the joint
(value + derivative) covariance, written here independently of the library's closed form."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgpis as gp
from jaxgpis import learn

L, SN, SG, M = 0.2, 0.3, 0.1, 1.0

# jitted once per module: eager op-by-op evaluation would compile every primitive separately
mean, variance, predict = jax.jit(gp.mean), jax.jit(gp.variance), jax.jit(gp.predict)
mean_grad, variance_grad, normal = (
    jax.jit(gp.mean_grad),
    jax.jit(gp.variance_grad),
    jax.jit(gp.normal),
)

# ---------------------------------------------------------------------------------------------
# reference: explicit (d+1) x (d+1) joint covariance blocks of (f, grad f) for the IMQ kernel


def imq_joint(x1, x2, l=L):
    """J = [[k, dk/dx2], [dk/dx1, d2k/dx1 dx2^T]] for k = (|x1 - x2|^2 + l^2)^-1/2."""
    r = x1 - x2
    q = r @ r + l**2
    k = q**-0.5
    J = np.empty((4, 4))
    J[0, 0] = k
    J[0, 1:] = r * q**-1.5  # d/dx2
    J[1:, 0] = -r * q**-1.5  # d/dx1
    J[1:, 1:] = np.eye(3) * q**-1.5 - 3.0 * np.outer(r, r) * q**-2.5
    return J


def ref_gram(X, C):
    n = len(X)
    G = np.array([[C[i] @ imq_joint(X[i], X[j]) @ C[j] for j in range(n)] for i in range(n)])
    noise = C[:, 0] ** 2 * SN**2 + (C[:, 1:] ** 2).sum(1) * SG**2
    return G + np.diag(noise)


def ref_posterior(X, C, y, x):
    """Mean and variance of f(x) given linear observations (dense solve)."""
    G = ref_gram(X, C)
    kx = np.array([C[i] @ imq_joint(X[i], x)[:, 0] for i in range(len(X))])
    r = y - M * C[:, 0]
    mu = M + kx @ np.linalg.solve(G, r)
    var = imq_joint(x, x)[0, 0] - kx @ np.linalg.solve(G, kx)
    return mu, var


def fd_grad(f, x, h=1e-5):
    return np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(len(x))])


def mixed_data(seed=0):
    """Values, full gradients and tangent-only rows at random points: X (n, 3), C (n, 4), y."""
    rng = np.random.default_rng(seed)
    P = rng.uniform(-0.3, 0.3, size=(8, 3))
    X, C, y = [], [], []
    for i, p in enumerate(P):
        X.append(p)
        C.append([1, 0, 0, 0])
        y.append(float(i % 3 == 0))
    for p in P[:3]:  # full gradient at three of them
        g = rng.normal(size=3)
        for k in range(3):
            X.append(p)
            C.append(np.eye(4)[k + 1])
            y.append(g[k])
    v = rng.normal(size=3)  # one directional derivative of a non-unit direction
    X.append(P[5])
    C.append([0, *v])
    y.append(0.3)
    return np.array(X), np.array(C, float), np.array(y)


# ---------------------------------------------------------------------------------------------


def _incremental(X, C, y, dtype=np.float64, capacity=40):
    """Build the same data through add_many / add_gradient / add_observations."""
    s = gp.init(gp.GPISParams(), capacity, gradients=True, dtype=dtype)
    s = gp.add_many(s, X[:8].astype(dtype), y[:8].astype(dtype))
    for k in range(3):
        s = gp.add_gradient(s, X[8 + 3 * k].astype(dtype), y[8 + 3 * k : 11 + 3 * k].astype(dtype))
    s = gp.add_observations(s, X[17:].astype(dtype), C[17:].astype(dtype), y[17:].astype(dtype))
    return s


def test_mean_variance_and_gradients_against_dense_joint_reference(dtype, tol):
    X, C, y = mixed_data()
    s = _incremental(X, C, y, dtype)
    assert int(s.n) == len(X) and int(s.status) == 0
    rtol, atol = tol
    rng = np.random.default_rng(2)
    Q = np.concatenate([rng.uniform(-0.35, 0.35, (5, 3)), X[[0, 8]]])  # includes data points
    for x in Q:
        mu, var = ref_posterior(X, C, y, x)
        xq = jnp.asarray(x, dtype)
        np.testing.assert_allclose(float(mean(s, xq)), mu, rtol=rtol, atol=atol * 10)
        np.testing.assert_allclose(float(variance(s, xq)), var, rtol=rtol, atol=atol * 50)
        g_mu = fd_grad(lambda p: ref_posterior(X, C, y, p)[0], x)
        g_var = fd_grad(lambda p: ref_posterior(X, C, y, p)[1], x)
        np.testing.assert_allclose(
            np.asarray(mean_grad(s, xq)),
            g_mu,
            rtol=max(rtol, 1e-6),
            atol=(1e-6 if dtype == np.float64 else 1e-2) * np.abs(g_mu).max(),
        )
        np.testing.assert_allclose(
            np.asarray(variance_grad(s, xq)),
            g_var,
            rtol=max(rtol, 1e-6),
            atol=1e-7 if dtype == np.float64 else 2e-2 * max(1.0, np.abs(g_var).max()),
        )
    # batch predict agrees with the single-point functions
    mu_b, var_b = predict(s, jnp.asarray(Q, dtype))
    mu_r = np.array([ref_posterior(X, C, y, x)[0] for x in Q])
    np.testing.assert_allclose(np.asarray(mu_b), mu_r, rtol=rtol, atol=atol * 10)


def test_incremental_equals_batch_fit_and_remove_equals_refit():
    X, C, y = mixed_data(3)
    s = _incremental(X, C, y)
    b = gp.fit(gp.GPISParams(), X, y, capacity=40, coef=C)
    Q = jnp.asarray(np.random.default_rng(4).uniform(-0.3, 0.3, (20, 3)))
    for a, c in zip(predict(s, Q), predict(b, Q), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(c), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(s.Lt), np.asarray(b.Lt), atol=1e-12)
    # deleting a derivative row and a value row: same as fitting without them
    r = gp.remove(gp.remove(s, 9), 2)
    keep = np.array([i for i in range(len(X)) if i not in (2, 9)])
    b2 = gp.fit(gp.GPISParams(), X[keep], y[keep], capacity=40, coef=C[keep])
    for a, c in zip(predict(r, Q), predict(b2, Q), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(c), rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(r.coef[: int(r.n)]), C[keep])


def test_value_only_model_is_unchanged_by_enable_gradients():
    X, _, y = mixed_data()
    s = gp.fit(gp.GPISParams(), X[:8], y[:8], capacity=16)
    e = gp.enable_gradients(s)
    assert s.coef is None and e.has_gradients
    Q = jnp.asarray(np.random.default_rng(5).uniform(-0.3, 0.3, (10, 3)))
    for a, c in zip(predict(s, Q), predict(e, Q), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(c), rtol=1e-12, atol=1e-14)
    # values added afterwards to both agree too (the value path of a gradient state)
    s2, e2 = gp.add(s, X[8], 0.0), gp.add(e, X[8], 0.0)
    np.testing.assert_allclose(
        np.asarray(predict(s2, Q)[0]), np.asarray(predict(e2, Q)[0]), rtol=1e-12
    )


def test_normal_observations_set_the_model_normal():
    # a few contacts on the unit-ish sphere of radius 0.2 plus their normals
    rng = np.random.default_rng(6)
    P = rng.normal(size=(6, 3))
    N = P / np.linalg.norm(P, axis=1, keepdims=True)
    P = 0.2 * N
    params = gp.GPISParams(gradient_noise=1e-3)
    tan = gp.init(params, 64, gradients=True)
    mag = gp.init(params, 64, gradients=True)
    for p, n in zip(P, N, strict=True):
        tan = gp.add_normal(tan, p, n, value=0.0)  # 1 + 2 rows
        mag = gp.add_normal(mag, p, n, magnitude=4.0, value=0.0)  # 1 + 3 rows
    assert int(tan.n) == 18 and int(mag.n) == 24
    for p, n in zip(P, N, strict=True):
        g_t = np.asarray(mean_grad(tan, jnp.asarray(p)))
        g_m = np.asarray(mean_grad(mag, jnp.asarray(p)))
        # tangential derivatives vanish (to the tiny noise) while the value is 0
        assert np.linalg.norm(g_t - (g_t @ n) * n) < 1e-2 * max(abs(g_t @ n), 1e-3) + 1e-3
        np.testing.assert_allclose(g_m, 4.0 * n, atol=0.05)
        assert abs(float(mean(tan, jnp.asarray(p)))) < 1e-2
    # the tangent basis is orthonormal and orthogonal to the normal (also for n_0 < 0)
    for n in np.concatenate([N, -N, np.eye(3), -np.eye(3)]):
        T = np.asarray(gp.gpis.tangent_basis(jnp.asarray(n)))
        np.testing.assert_allclose(T @ T.T, np.eye(2), atol=1e-12)
        np.testing.assert_allclose(T @ n, 0.0, atol=1e-12)


def test_lml_and_refit_with_gradient_rows_against_dense_reference():
    X, C, y = mixed_data(7)
    s = _incremental(X, C, y)
    G = ref_gram(X, C)
    r = y - M * C[:, 0]
    sign, logdet = np.linalg.slogdet(G)
    want = -0.5 * r @ np.linalg.solve(G, r) - 0.5 * logdet - 0.5 * len(X) * np.log(2 * np.pi)
    np.testing.assert_allclose(float(learn.state_log_marginal_likelihood(s)), want, rtol=1e-9)
    np.testing.assert_allclose(
        float(learn.state_log_marginal_likelihood(s, s.params)), want, rtol=1e-9
    )
    # refit under new hyperparameters keeps the gradient rows: equals a fresh batch fit
    p2 = gp.GPISParams(length_scale=0.3, noise=0.2, gradient_noise=0.05)
    a = learn.refit(s, p2)
    b = gp.fit(p2, X, y, capacity=40, coef=C)
    Q = jnp.asarray(np.random.default_rng(8).uniform(-0.3, 0.3, (10, 3)))
    np.testing.assert_allclose(
        np.asarray(predict(a, Q)[0]), np.asarray(predict(b, Q)[0]), rtol=1e-9
    )
    # the gradient noise survives hyperparameter fitting (it is not one of the fitted leaves)
    fitted, _ = learn.fit_hyperparameters(s, optimizer="adam", steps=2)
    assert float(fitted.gradient_noise) == pytest.approx(SG)


def test_mesh_normals_use_the_gradient_rows():
    X, C, y = mixed_data()
    s = gp.compact(_incremental(X, C, y))
    P = np.random.default_rng(9).uniform(-0.3, 0.3, (7, 3))
    got = gp.evaluate_normals(s, P)
    want = np.stack([np.asarray(normal(s, jnp.asarray(p))) for p in P])
    np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-10)


# ---------------------------------------------------------------------------------------------
# bad input


def test_gradient_rows_on_a_value_only_state_inside_jit_raise_a_clear_error():
    s = gp.init(gp.GPISParams(), 16)
    with pytest.raises(gp.GPISError, match="enable_gradients"):
        jax.jit(gp.add_gradient)(s, jnp.zeros(3), jnp.ones(3))
    # eagerly the state is converted on the fly
    e = gp.add_gradient(s, jnp.zeros(3), jnp.ones(3))
    assert e.has_gradients and int(e.n) == 3


def test_bad_gradient_observations_are_rejected_without_touching_the_state():
    s = gp.add_normal(gp.init(gp.GPISParams(), 7, gradients=True), jnp.zeros(3), [0, 0, 1.0])
    with pytest.raises(gp.GPISError, match="NaN"):
        gp.add_gradient(s, jnp.zeros(3), jnp.array([np.nan, 0, 0]))
    with pytest.raises(gp.GPISError, match="non-zero"):
        gp.add_normal(s, jnp.ones(3), jnp.zeros(3))
    with pytest.raises(gp.GPISError, match="shape"):
        gp.add_gradient(s, jnp.zeros(3), jnp.ones(2))
    with pytest.raises(gp.GPISError, match="full"):
        gp.add_gradient(gp.add_gradient(s, jnp.ones(3), jnp.ones(3)), 2 * jnp.ones(3), jnp.ones(3))
    # inside jit: status flags, every buffer unchanged
    add_g = jax.jit(gp.add_gradient)
    add_n = jax.jit(gp.add_normal)
    cases = [
        (add_g(s, jnp.zeros(3), jnp.array([np.nan, 0, 0])), gp.Status.NONFINITE),
        (add_n(s, jnp.ones(3), jnp.zeros(3)), gp.Status.NONFINITE),
        (add_g(add_g(s, jnp.ones(3), jnp.ones(3)), 2 * jnp.ones(3), jnp.ones(3)), gp.Status.FULL),
    ]
    for out, status in cases:
        assert int(out.status) == status
        ref = s if status != gp.Status.FULL else add_g(s, jnp.ones(3), jnp.ones(3))
        for name in ("X", "y", "Lt", "w", "n", "coef"):
            np.testing.assert_array_equal(np.asarray(getattr(out, name)), getattr(ref, name))
        assert np.isfinite(float(mean(out, jnp.full(3, 0.1))))
