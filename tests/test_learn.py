"""Hyperparameter learning: LML against a dense reference, gradients, fitting, refit, jit."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgpis
from jaxgpis import learn
from jaxgpis.kernels import cross_covariance

LOG2PI = np.log(2 * np.pi)


def _gram_np(params, X):
    K = np.asarray(
        cross_covariance(
            params.kernel_fn,
            jnp.asarray(X, jnp.float64),
            jnp.asarray(X, jnp.float64),
            params.length_scale,
        )
    )
    return K + float(params.noise) ** 2 * np.eye(len(X))


def lml_np(params, X, y):
    """Dense float64 reference: slogdet + solve."""
    X = np.asarray(X, np.float64)
    r = np.asarray(y, np.float64) - float(params.prior_mean)
    G = _gram_np(params, X)
    sign, logdet = np.linalg.slogdet(G)
    assert sign > 0
    return -0.5 * r @ np.linalg.solve(G, r) - 0.5 * logdet - 0.5 * len(X) * LOG2PI


def lml_autodiff_ref(params, X, y):
    """The LML written plainly in JAX (autodiff through the Cholesky): a gradient reference."""
    G = cross_covariance(params.kernel_fn, X, X, params.length_scale)
    G = G + params.noise**2 * jnp.eye(X.shape[0], dtype=X.dtype)
    L = jnp.linalg.cholesky(G)
    a = jax.scipy.linalg.solve_triangular(L, y - params.prior_mean, lower=True)
    return -0.5 * a @ a - jnp.sum(jnp.log(jnp.diag(L))) - 0.5 * X.shape[0] * LOG2PI


def occupancy_data(n=60, seed=0):
    """GPIS-like data: contacts on a sphere (0) and free-space points outside it (1)."""
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    free = rng.uniform(size=n) < 0.3
    r = np.where(free, 0.15 + rng.uniform(0.03, 0.15, n), 0.15)
    return d * r[:, None], free.astype(np.float64)


def gp_sample(n, length_scale, noise, kernel, seed, mean=0.0):
    """Draw y ~ N(m, K + noise^2 I) at uniform points of the unit cube (float64 numpy)."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(0.0, 1.0, (n, 3))
    G = _gram_np(jaxgpis.GPISParams(length_scale, noise, mean, kernel), X)
    y = mean + np.linalg.cholesky(G) @ rng.standard_normal(n)
    return X, y


PARAMS = [
    jaxgpis.GPISParams(),
    jaxgpis.GPISParams(0.3, 0.1, 0.5, "se"),
    jaxgpis.GPISParams(0.25, 0.2, 0.8, "matern52"),
]


# ----------------------------------------------------------------------------------------------
# the likelihood


lml_jit = jax.jit(learn.log_marginal_likelihood)
lml_vg = jax.jit(jax.value_and_grad(learn.log_marginal_likelihood))
fit_jit = jax.jit(jaxgpis.fit, static_argnames="capacity")
predict_jit = jax.jit(jaxgpis.predict)


@pytest.mark.parametrize("params", PARAMS, ids=lambda p: p.kernel)
def test_lml_matches_dense_reference(params, dtype):
    X, y = occupancy_data()
    got = lml_jit(params.cast(dtype), X.astype(dtype), y.astype(dtype))
    assert got.dtype == dtype
    ref = lml_np(params, X.astype(dtype), y.astype(dtype))
    rtol = {np.float32: 1e-4, np.float64: 1e-10}[dtype]
    np.testing.assert_allclose(float(got), ref, rtol=rtol)


def test_mask_excludes_rows_exactly(dtype):
    """Masked rows (here interleaved, with junk and duplicate points) contribute nothing."""
    X, y = occupancy_data(50)
    rng = np.random.default_rng(1)
    mask = rng.uniform(size=50) < 0.6
    Xj = np.where(mask[:, None], X, 0.0).astype(dtype)  # junk rows: all at the origin
    yj = np.where(mask, y, 7.0).astype(dtype)
    p = jaxgpis.GPISParams(0.2, 0.3, 1.0, "imq").cast(dtype)
    masked, g_masked = lml_vg(p, Xj, yj, jnp.asarray(mask))
    sub, g_sub = lml_vg(p, X[mask].astype(dtype), y[mask].astype(dtype))
    rtol = {np.float32: 1e-5, np.float64: 1e-12}[dtype]
    np.testing.assert_allclose(float(masked), float(sub), rtol=rtol)
    for name in ("length_scale", "noise", "prior_mean"):
        np.testing.assert_allclose(
            float(getattr(g_masked, name)), float(getattr(g_sub, name)), rtol=10 * rtol, atol=1e-5
        )
    # an all-valid mask is the unmasked LML
    full = lml_jit(p, Xj, yj, jnp.ones(50, bool))
    np.testing.assert_allclose(float(full), float(lml_jit(p, Xj, yj)), rtol=rtol)


@pytest.mark.parametrize("params", PARAMS, ids=lambda p: p.kernel)
def test_lml_gradient_autodiff_and_fd(params):
    X, y = occupancy_data(40)
    X, y = jnp.asarray(X), jnp.asarray(y)
    p = params.cast(jnp.float64)
    _, g = lml_vg(p, X, y)
    g_ref = jax.jit(jax.grad(lml_autodiff_ref))(p, X, y)
    for name in ("length_scale", "noise", "prior_mean"):
        np.testing.assert_allclose(float(getattr(g, name)), float(getattr(g_ref, name)), rtol=1e-9)
        h = 1e-6 * max(1.0, abs(float(getattr(params, name))))
        hi = lml_np(_replace(params, name, getattr(params, name) + h), X, y)
        lo = lml_np(_replace(params, name, getattr(params, name) - h), X, y)
        np.testing.assert_allclose(float(getattr(g, name)), (hi - lo) / (2 * h), rtol=1e-5)
    # forward mode works too (the closed-form rule is a custom JVP)
    tangent = jax.tree.map(jnp.ones_like, p)
    _, jvp = jax.jit(
        lambda q, t: jax.jvp(lambda r: learn.log_marginal_likelihood(r, X, y), (q,), (t,))
    )(p, tangent)
    total = sum(float(getattr(g, k)) for k in ("length_scale", "noise", "prior_mean"))
    np.testing.assert_allclose(float(jvp), total, rtol=1e-9)


def _replace(params, name, value):
    return dataclasses.replace(params, **{name: float(value)})


def test_state_lml_from_factor(dtype):
    X, y = occupancy_data(70)
    state = fit_jit(jaxgpis.GPISParams(), X.astype(dtype), y.astype(dtype), capacity=128)
    from_factor = learn.state_log_marginal_likelihood(state)
    recomputed = jax.jit(learn.state_log_marginal_likelihood)(state, jaxgpis.GPISParams())
    ref = lml_np(jaxgpis.GPISParams(), X.astype(dtype), y.astype(dtype))
    rtol = {np.float32: 1e-4, np.float64: 1e-10}[dtype]
    np.testing.assert_allclose(float(from_factor), ref, rtol=rtol)
    np.testing.assert_allclose(float(recomputed), ref, rtol=rtol)
    # incremental updates keep the stored factor's LML exact
    state = jaxgpis.add(state, jnp.asarray([0.3, 0.0, 0.0], dtype), jnp.asarray(1.0, dtype))
    X2, y2 = np.vstack([X, [[0.3, 0.0, 0.0]]]), np.append(y, 1.0)
    np.testing.assert_allclose(
        float(learn.state_log_marginal_likelihood(state)),
        lml_np(jaxgpis.GPISParams(), X2.astype(dtype), y2),
        rtol=rtol,
    )


# ----------------------------------------------------------------------------------------------
# fitting


@pytest.fixture(scope="module")
def se_sample():
    return gp_sample(300, 0.3, 0.1, "se", seed=0)


# adam needs thousands of steps here (85 s in float64 on 2 cores): it runs with `dev.py test-slow`
@pytest.mark.parametrize("optimizer", ["lbfgs", pytest.param("adam", marks=pytest.mark.slow)])
def test_fit_recovers_known_hyperparameters(se_sample, optimizer, dtype):
    """n = 300 draws from a 3-D SE GP with l = 0.3, sigma = 0.1: recovered within 25 %."""
    X, y = se_sample
    init = jaxgpis.GPISParams(0.6, 0.4, 0.0, "se")
    kw = dict(learning_rate=0.1, tol=1e-4) if optimizer == "adam" else {}
    p, res = learn.fit_hyperparameters(
        (X.astype(dtype), y.astype(dtype)), init=init, optimizer=optimizer, **kw
    )
    assert p.length_scale.dtype == dtype and res.lml.dtype == dtype
    assert bool(res.converged), res
    assert abs(float(p.length_scale) / 0.3 - 1) < 0.25
    assert abs(float(p.noise) / 0.1 - 1) < 0.25
    assert float(res.lml) > float(res.initial_lml)
    # it is a maximum of the dense reference LML
    best = lml_np(p, X, y)
    for f in (0.97, 1.03):
        assert lml_np(_replace(p, "length_scale", float(p.length_scale) * f), X, y) < best
        assert lml_np(_replace(p, "noise", float(p.noise) * f), X, y) < best
    np.testing.assert_allclose(float(res.lml), best, rtol=1e-4 if dtype == np.float32 else 1e-9)


def test_fit_imq_and_prior_mean():
    """The paper's kernel, with the prior mean learned as well."""
    X, y = gp_sample(250, 0.2, 0.3, "imq", seed=1, mean=0.7)
    p, res = learn.fit_hyperparameters(
        (X, y), init=jaxgpis.GPISParams(0.4, 0.5, 0.0), learn_prior_mean=True
    )
    assert bool(res.converged)
    assert abs(float(p.length_scale) / 0.2 - 1) < 0.25
    assert abs(float(p.noise) / 0.3 - 1) < 0.25
    # the constant mean is poorly determined by one draw (its posterior sd is about 0.4 here):
    # check that it is the LML optimum rather than the true value
    _, g = lml_vg(p, jnp.asarray(X), jnp.asarray(y))
    assert abs(float(g.prior_mean)) < 1e-3


def test_fit_under_jit_on_state_and_refit(dtype):
    """The fit runs inside jit on a fixed-capacity state (mask), and equals the unpadded fit."""
    X, y = occupancy_data(90, seed=3)
    X, y = X.astype(dtype), y.astype(dtype)
    state = fit_jit(jaxgpis.GPISParams(), X, y, capacity=128)
    bounds = {"noise": (0.05, 10.0)}  # the free optimum interpolates (noise -> floor)

    @jax.jit
    def fit_and_refit(state):
        params, res = learn.fit_hyperparameters(state, bounds=bounds)
        return learn.refit(state, params), params, res

    new, p_jit, res = fit_and_refit(state)
    if dtype == np.float64:  # the masked buffer gives the fit of the unpadded data
        p_raw, _ = learn.fit_hyperparameters((X, y), bounds=bounds)
        np.testing.assert_allclose(float(p_jit.length_scale), float(p_raw.length_scale), rtol=1e-6)
        np.testing.assert_allclose(float(p_jit.noise), float(p_raw.noise), rtol=1e-6)
    assert int(new.status) == 0 and int(new.n) == 90 and new.Lt.dtype == dtype
    assert float(new.params.noise) == float(p_jit.noise)
    # refit == a fresh batch fit with the new parameters
    ref = fit_jit(p_jit, X, y, capacity=128)
    Xq = jnp.asarray(np.random.default_rng(0).uniform(-0.3, 0.3, (50, 3)), dtype)
    rtol, atol = {np.float32: (1e-3, 1e-3), np.float64: (1e-8, 1e-10)}[dtype]
    for a, b in zip(predict_jit(new, Xq), predict_jit(ref, Xq), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=rtol, atol=atol)
    np.testing.assert_array_equal(np.asarray(new.Lt[90:, 90:]), np.eye(38, dtype=dtype))
    np.testing.assert_array_equal(np.asarray(new.Lt[90:, :90]), 0.0)
    lml_state = float(learn.state_log_marginal_likelihood(new))
    assert lml_state == pytest.approx(float(res.lml), rel=1e-3 if dtype == np.float32 else 1e-9)


def test_bounds_and_validation():
    X, y = occupancy_data(90, seed=3)
    bounds = {"length_scale": (0.05, 0.1), "noise": (0.2, 0.25)}
    p, res = learn.fit_hyperparameters((X, y), bounds=bounds, steps=30)
    assert 0.05 <= float(p.length_scale) <= 0.1 and 0.2 <= float(p.noise) <= 0.25
    assert int(res.steps) <= 30
    with pytest.raises(ValueError, match="optimizer"):
        learn.fit_hyperparameters((X, y), optimizer="sgd")
    with pytest.raises(ValueError, match="bounds"):
        learn.fit_hyperparameters((X, y), bounds={"noise": (0.3, 0.1)})
    with pytest.raises(ValueError, match="unknown bounds"):
        learn.fit_hyperparameters((X, y), bounds={"amplitude": (0.3, 1.0)})


def test_refit_failure_reported():
    X, y = occupancy_data(60)
    X = np.vstack([X, X[:1]]).astype(np.float32)  # an exact duplicate: singular G without noise
    y = np.append(y, y[0]).astype(np.float32)
    state = fit_jit(jaxgpis.GPISParams(0.2, 0.3), X, y, capacity=128)
    bad = jaxgpis.GPISParams(0.2, 0.0)
    with pytest.raises(jaxgpis.GPISError):
        learn.refit(state, bad)
    out = jax.jit(learn.refit)(state, bad)
    assert int(out.status) != 0 and int(out.n_rejected) == 1
    np.testing.assert_array_equal(np.asarray(out.Lt), np.asarray(state.Lt))
    assert float(out.params.noise) == pytest.approx(0.3)
