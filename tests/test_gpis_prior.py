"""GPIS with a prior mean function (``state.prior``) against dense numpy references.

The reference here is independent of the library: the superquadric prior is re-implemented in
numpy (squares, not ``abs``, so its gradient is exact by complex-step differentiation), the
joint value/derivative covariance of the IMQ kernel is written out, and the posterior is
``m(xq) + k_q^T G^{-1} (y - m_rows)`` by ``np.linalg.solve``.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgpis as gp
from jaxgpis import learn, priors
from jaxgpis.surface import evaluate_normals

L, SN, SG = 0.2, 0.3, 0.1

mean, predict = jax.jit(gp.mean), jax.jit(gp.predict)
mean_grad, normal, mean_hessian = (
    jax.jit(gp.mean_grad),
    jax.jit(gp.normal),
    jax.jit(gp.mean_hessian),
)
add_jit = jax.jit(gp.add)
set_prior_jit = jax.jit(gp.set_prior)

# ---------------------------------------------------------------------------------------------
# reference


def make_prior(dtype=np.float64, center=(0.02, -0.01, 0.03), eps=(0.5, 0.7), weight=0.9):
    R = np.asarray(priors.rotation_from_vector(jnp.asarray([0.3, -0.2, 0.5], jnp.float64)))
    return priors.PriorParams(
        center=np.asarray(center, dtype),
        rotation=R.astype(dtype),
        axes=np.asarray([0.15, 0.2, 0.12], dtype),
        eps=np.asarray(eps, dtype),
        slope=np.asarray(8.0, dtype),
        weight=np.asarray(weight, dtype),
        m0=np.asarray(1.0, dtype),
        cost=np.asarray(0.0, dtype),
    )


def np_prior(p, x):
    """m(x) of the superquadric prior (module docstring of jaxgpis.priors); complex-safe."""
    c, R, a, (e1, e2) = (np.asarray(v, np.float64) for v in (p.center, p.rotation, p.axes, p.eps))
    q = (x - c) @ R
    s = (q / a) ** 2
    f = ((s[0] ** (1 / e2) + s[1] ** (1 / e2)) ** (e2 / e1) + s[2] ** (1 / e1)) ** (e1 / 2)
    d = np.sqrt(np.sum(q * q)) * (1 - 1 / f)
    w, m0, sl = float(p.weight), float(p.m0), float(p.slope)
    return w * np.tanh(sl * d) + (1 - w) * m0


def np_prior_grad(p, x, h=1e-20):
    """grad m(x) by complex-step differentiation (exact to round-off)."""
    return np.array([np_prior(p, x + 1j * h * e).imag / h for e in np.eye(3)])


def np_prior_rows(p, X, C=None):
    if C is None:
        return np.array([np_prior(p, x) for x in X])
    return np.array(
        [c[0] * np_prior(p, x) + c[1:] @ np_prior_grad(p, x) for x, c in zip(X, C, strict=True)]
    )


def imq_joint(x1, x2):
    """[[k, dk/dx2], [dk/dx1, d2k/dx1 dx2^T]] of the IMQ kernel ``(|x1 - x2|^2 + l^2)^-1/2``."""
    r = x1 - x2
    q = r @ r + L**2
    J = np.empty((4, 4))
    J[0, 0] = q**-0.5
    J[0, 1:] = r * q**-1.5
    J[1:, 0] = -r * q**-1.5
    J[1:, 1:] = np.eye(3) * q**-1.5 - 3.0 * np.outer(r, r) * q**-2.5
    return J


def np_posterior(p, X, y, Q, C=None):
    """Mean ``m(q) + k_q^T G^-1 (y - m_rows)`` and variance at ``Q`` (dense, float64)."""
    X, y, Q = (np.asarray(a, np.float64) for a in (X, y, Q))
    C = np.tile([1.0, 0, 0, 0], (len(X), 1)) if C is None else np.asarray(C, np.float64)
    n = len(X)
    G = np.array([[C[i] @ imq_joint(X[i], X[j]) @ C[j] for j in range(n)] for i in range(n)])
    G += np.diag(C[:, 0] ** 2 * SN**2 + (C[:, 1:] ** 2).sum(1) * SG**2)
    Kq = np.array([[C[i] @ imq_joint(X[i], q)[:, 0] for i in range(n)] for q in Q])
    r = y - np_prior_rows(p, X, C)
    mu = np.array([np_prior(p, q) for q in Q]) + Kq @ np.linalg.solve(G, r)
    var = 1.0 / L - np.einsum("ij,ji->i", Kq, np.linalg.solve(G, Kq.T))
    return mu, var, G, r


def data(n, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-0.35, 0.35, size=(n, 3))
    y = (rng.random(n) < 0.4).astype(float)
    return X, y


def queries(k=12, seed=1):
    return np.random.default_rng(seed).uniform(-0.4, 0.4, size=(k, 3))


def tree_equal(a, b):
    for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))


# ---------------------------------------------------------------------------------------------


def test_fit_with_prior_matches_dense_reference(dtype, tol):
    X, y = data(40)
    Q = queries()
    p = make_prior(dtype)
    s = gp.fit(gp.GPISParams(), X.astype(dtype), y.astype(dtype), prior=p)
    assert s.dtype == dtype and s.prior.axes.dtype == dtype
    mu_ref, var_ref, _, _ = np_posterior(p, X.astype(dtype), y, Q.astype(dtype))
    mu, var = predict(s, Q.astype(dtype))
    rtol, atol = tol
    np.testing.assert_allclose(mu, mu_ref, rtol=rtol, atol=atol)
    np.testing.assert_allclose(var, var_ref, rtol=rtol, atol=atol)
    mu1 = jax.vmap(mean, (None, 0))(s, Q.astype(dtype))
    np.testing.assert_allclose(mu1, mu_ref, rtol=rtol, atol=atol)
    # the prior does not change the variance
    _, var0 = predict(gp.fit(gp.GPISParams(), X.astype(dtype), y.astype(dtype)), Q.astype(dtype))
    np.testing.assert_allclose(var, var0, rtol=rtol, atol=atol)
    # and it matters: the means differ from the constant prior's
    assert np.max(np.abs(np.asarray(mu_ref) - predict(gp.fit(gp.GPISParams(), X, y), Q)[0])) > 0.1


def test_incremental_adds_and_remove_equal_fit():
    X, y = data(30)
    Q = queries()
    p = make_prior()
    ref = gp.fit(gp.GPISParams(), X, y, capacity=40, prior=p)
    s = gp.init(gp.GPISParams(), 40, prior=p)
    for x, c in zip(X[:20], y[:20], strict=True):
        s = add_jit(s, x, c)
    assert int(s.status) == 0
    s = gp.add_many(s, X[20:], y[20:])
    np.testing.assert_allclose(s.w, ref.w, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(predict(s, Q)[0], predict(ref, Q)[0], rtol=1e-10, atol=1e-12)
    # inside a lax.scan (fixed pytree structure: the state starts with its prior)
    s0 = gp.init(gp.GPISParams(), 40, prior=p)
    s_scan, _ = jax.lax.scan(lambda st, xy: (gp.add(st, *xy), None), s0, (X, y))
    np.testing.assert_allclose(s_scan.w, ref.w, rtol=1e-10, atol=1e-12)
    # remove = fit without that row (w's update uses the prior of the shifted rows)
    r = gp.remove(s, 7)
    keep = np.arange(30) != 7
    ref2 = gp.fit(gp.GPISParams(), X[keep], y[keep], capacity=40, prior=p)
    np.testing.assert_allclose(r.w, ref2.w, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(predict(r, Q)[0], predict(ref2, Q)[0], rtol=1e-9, atol=1e-11)


def test_set_prior_equals_fresh_fit(dtype, tol):
    X, y = data(35)
    X, y = X.astype(dtype), y.astype(dtype)
    Q = queries().astype(dtype)
    p = make_prior(dtype)
    s = gp.fit(gp.GPISParams(), X, y)
    s1 = gp.set_prior(s, p)
    ref = gp.fit(gp.GPISParams(), X, y, prior=p)
    rtol, atol = tol
    np.testing.assert_allclose(s1.w, ref.w, rtol=rtol, atol=atol)
    np.testing.assert_allclose(predict(s1, Q)[0], predict(ref, Q)[0], rtol=rtol, atol=atol)
    np.testing.assert_array_equal(s1.Lt, s.Lt)  # the factor is untouched
    # a second prior replaces the first (not stacked on it)
    p2 = make_prior(dtype, center=(0.0, 0.05, 0.0), eps=(1.0, 1.0), weight=0.7)
    s2 = gp.set_prior(s1, p2)
    ref2 = gp.fit(gp.GPISParams(), X, y, prior=p2)
    np.testing.assert_allclose(predict(s2, Q)[0], predict(ref2, Q)[0], rtol=rtol, atol=atol)
    # and None goes back to the paper's constant prior
    s0 = gp.set_prior(s2, None)
    assert s0.prior is None
    np.testing.assert_allclose(predict(s0, Q)[0], predict(s, Q)[0], rtol=rtol, atol=atol)


def test_gradient_rows_with_prior_match_dense_reference(dtype, tol):
    rng = np.random.default_rng(3)
    P = rng.uniform(-0.3, 0.3, size=(8, 3))
    vals = (np.arange(8) % 3 == 0).astype(float)
    nrm = rng.normal(size=(3, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    g = rng.normal(size=3)
    p = make_prior(dtype)
    s = gp.init(gp.GPISParams(), 40, gradients=True, dtype=dtype, prior=p)
    s = gp.add_many(s, P.astype(dtype), vals.astype(dtype))
    for k in range(3):  # tangent normals at three contacts, with their value rows
        s = gp.add_normal(s, P[k].astype(dtype), nrm[k].astype(dtype), value=0.0)
    s = gp.add_gradient(s, P[5].astype(dtype), g.astype(dtype))  # a full gradient
    assert int(s.n) == 8 + 3 * 3 + 3
    n = int(s.n)
    X, C, y = (np.asarray(a, np.float64)[:n] for a in (s.X, s.coef, s.y))
    # the rows the library built are what was asked for: check the tangent rows independently
    for k in range(3):
        rows = C[8 + 3 * k + 1 : 8 + 3 * k + 3, 1:]
        np.testing.assert_allclose(rows @ nrm[k], 0.0, atol=10 * tol[1])
    Q = queries(10).astype(dtype)
    mu_ref, var_ref, _, _ = np_posterior(p, X, y, Q, C)
    mu, var = predict(s, Q)
    rtol, atol = tol
    np.testing.assert_allclose(mu, mu_ref, rtol=rtol, atol=atol)
    np.testing.assert_allclose(var, var_ref, rtol=rtol, atol=atol)
    # the same rows through fit(coef=..., prior=...) and through set_prior
    f = gp.fit(gp.GPISParams(), X.astype(dtype), y.astype(dtype), coef=C.astype(dtype), prior=p)
    np.testing.assert_allclose(predict(f, Q)[0], mu_ref, rtol=rtol, atol=atol)
    s_none = gp.set_prior(s, None)
    np.testing.assert_allclose(predict(gp.set_prior(s_none, p), Q)[0], mu_ref, rtol=rtol, atol=atol)


def test_mean_grad_normal_hessian_vs_finite_differences():
    X, y = data(30)
    p = make_prior()
    s = gp.fit(gp.GPISParams(), X, y, prior=p)
    sg = gp.enable_gradients(s)
    h = 1e-5
    for x in queries(5, seed=4):
        fd = np.array([(mean(s, x + h * e) - mean(s, x - h * e)) / (2 * h) for e in np.eye(3)])
        g = np.asarray(mean_grad(s, x))
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(normal(s, x), g / np.linalg.norm(g), rtol=1e-12, atol=1e-14)
        H = np.asarray(mean_hessian(s, x))
        fdH = np.array(
            [(mean_grad(s, x + h * e) - mean_grad(s, x - h * e)) / (2 * h) for e in np.eye(3)]
        )
        np.testing.assert_allclose(H, fdH, rtol=1e-5, atol=1e-6)
    # the chunked mesh normals (radial fast path; autodiff path with a coef buffer) agree
    Qn = queries(20, seed=5)
    ref = np.stack([np.asarray(normal(s, q)) for q in Qn])
    np.testing.assert_allclose(evaluate_normals(s, Qn), ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(evaluate_normals(sg, Qn), ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(gp.evaluate_mean(s, Qn), predict(s, Qn)[0], rtol=1e-12, atol=1e-13)


def test_constant_prior_is_exactly_the_paper_model():
    X, y = data(25)
    Q = queries()
    cp = priors.constant_prior(1.0, np.float64)
    a = gp.fit(gp.GPISParams(), X, y, capacity=40)
    b = gp.fit(gp.GPISParams(), X, y, capacity=40, prior=cp)
    tree_equal((a.Lt, a.w, a.X, a.y), (b.Lt, b.w, b.X, b.y))
    tree_equal(predict(a, Q), predict(b, Q))
    for q in Q[:3]:
        tree_equal((mean(a, q), mean_grad(a, q)), (mean(b, q), mean_grad(b, q)))
    tree_equal(gp.evaluate_mean(a, Q), gp.evaluate_mean(b, Q))
    # the chunked normals compile to a different fusion with the (zero) prior gradient: 1 ulp
    np.testing.assert_allclose(evaluate_normals(a, Q), evaluate_normals(b, Q), rtol=0, atol=1e-15)
    # incremental values and gradient rows
    ia = gp.init(gp.GPISParams(), 40, gradients=True)
    ib = gp.init(gp.GPISParams(), 40, gradients=True, prior=cp)
    for x, c in zip(X[:5], y[:5], strict=True):
        ia, ib = add_jit(ia, x, c), add_jit(ib, x, c)
    ia = gp.add_normal(ia, X[0], np.array([0.0, 0.6, 0.8]), value=0.0)
    ib = gp.add_normal(ib, X[0], np.array([0.0, 0.6, 0.8]), value=0.0)
    ia, ib = gp.remove(ia, 1), gp.remove(ib, 1)
    tree_equal((ia.Lt, ia.w), (ib.Lt, ib.w))
    tree_equal(predict(ia, Q), predict(ib, Q))
    # set_prior with the constant prior changes nothing but round-off of the one solve
    np.testing.assert_allclose(gp.set_prior(a, cp).w, a.w, rtol=1e-13, atol=1e-15)


def test_prior_none_is_the_default_and_keeps_the_pytree():
    X, y = data(10)
    s = gp.fit(gp.GPISParams(), X, y)
    assert s.prior is None and gp.init(gp.GPISParams(), 8).prior is None
    assert gp.add(s, X[0] + 0.01, 1.0).prior is None
    tree_equal(gp.fit(gp.GPISParams(), X, y, prior=None), s)
    # None is an empty subtree: the leaves are those of the paper's model
    assert len(jax.tree.leaves(s)) == len(jax.tree.leaves(s._replace(prior=None)))
    # new status codes are appended: the existing ones keep their numbers
    assert [int(c) for c in gp.Status][:6] == [0, 1, 2, 3, 4, 5] and gp.Status.BAD_PRIOR == 5


def test_mesh_with_few_points_is_the_priors_zero_set():
    axes = np.array([0.15, 0.1, 0.08])
    p = priors.PriorParams(
        center=np.zeros(3),
        rotation=np.eye(3),
        axes=axes,
        eps=np.ones(2),
        slope=np.asarray(10.0),
        weight=np.asarray(1.0),
        m0=np.asarray(1.0),
        cost=np.asarray(0.0),
    )
    # two free-space points far outside: the residual there is ~0, so mu ~ m inside the box
    Xf = np.array([[1.2, 0.0, 0.0], [0.0, -1.2, 0.3]])
    s = gp.fit(gp.GPISParams(), Xf, np.ones(2), prior=p)
    res = 40
    bounds = np.array([[-0.25] * 3, [0.25] * 3])
    cell = 0.5 / res
    mesh = gp.extract_mesh(s, bounds, res)
    assert not mesh.is_empty
    V = mesh.vertices
    r = np.linalg.norm(V, axis=1)
    f = np.linalg.norm(V / axes, axis=1)
    d = r * (1 - 1 / f)  # radial distance to the ellipsoid
    assert np.max(np.abs(d)) < cell
    n_true = V / axes**2
    n_true /= np.linalg.norm(n_true, axis=1, keepdims=True)
    assert np.min(np.sum(mesh.normals * n_true, axis=1)) > 0.98
    # the mesh is the zero set of m + residual (mu at the vertices ~ 0 within a cell's slope)
    assert np.max(np.abs(gp.evaluate_mean(s, V))) < 10 * cell
    # without the prior there is no surface at all in this box
    assert gp.extract_mesh(gp.set_prior(s, None), bounds, res, with_variance=False).is_empty


def test_jit_and_vmap_of_set_prior():
    X, y = data(20)
    Q = queries(6)
    s = gp.fit(gp.GPISParams(), X, y, prior=priors.constant_prior(1.0, np.float64))
    p = make_prior()
    ref = gp.set_prior(s, p)
    out = set_prior_jit(s, jax.tree.map(jnp.asarray, p))
    np.testing.assert_allclose(out.w, ref.w, rtol=1e-12, atol=1e-14)
    assert int(out.status) == 0
    # also from a state without a prior (the structure changes once)
    out0 = set_prior_jit(gp.set_prior(s, None), jax.tree.map(jnp.asarray, p))
    np.testing.assert_allclose(out0.w, ref.w, rtol=1e-12, atol=1e-14)
    # vmap over a batch of priors
    centers = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, -0.02], [0.0, -0.04, 0.03]])
    batch = [make_prior(center=c) for c in centers]
    stacked = jax.tree.map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *batch)
    states = jax.vmap(gp.set_prior, (None, 0))(s, stacked)
    mus = jax.vmap(predict, (0, None))(states, Q)[0]
    for i, pi in enumerate(batch):
        np.testing.assert_allclose(mus[i], predict(gp.set_prior(s, pi), Q)[0], rtol=1e-12)


def test_bad_prior_is_refused():
    X, y = data(12)
    s = gp.fit(gp.GPISParams(), X, y, prior=make_prior())
    bad = make_prior()._replace(center=np.array([0.0, np.nan, 0.0]))
    with pytest.raises(gp.GPISError, match=r"set_prior: prior\.center") as e:
        gp.set_prior(s, bad)
    assert e.value.status == gp.Status.BAD_PRIOR
    with pytest.raises(gp.GPISError, match=r"fit: prior\.axes"):
        gp.fit(gp.GPISParams(), X, y, prior=make_prior()._replace(axes=np.full(3, np.inf)))
    with pytest.raises(gp.GPISError, match=r"init: prior\.slope"):
        gp.init(gp.GPISParams(), 8, prior=make_prior()._replace(slope=np.asarray(np.nan)))
    with pytest.raises(gp.GPISError, match="PriorParams"):
        gp.set_prior(s, {"center": np.zeros(3)})
    with pytest.raises(gp.GPISError, match="3-D"):
        gp.init(gp.GPISParams(), 8, dim=2, prior=make_prior())
    with pytest.raises(gp.GPISError, match=r"prior\.axes must have shape"):
        gp.set_prior(s, make_prior()._replace(axes=np.ones(2)))
    # a failed fit's diagnostic cost (inf) is not a bad prior
    gp.set_prior(s, make_prior()._replace(cost=np.asarray(np.inf)))
    # under jit: the model is unchanged and status says why
    out = set_prior_jit(s, jax.tree.map(jnp.asarray, bad))
    assert int(out.status) == gp.Status.BAD_PRIOR and int(out.n_rejected) == 1
    tree_equal((out.w, out.prior, out.Lt), (s.w, s.prior, s.Lt))
    s0 = gp.set_prior(s, None)
    out0 = set_prior_jit(s0, jax.tree.map(jnp.asarray, bad))
    assert int(out0.status) == gp.Status.BAD_PRIOR
    np.testing.assert_array_equal(out0.w, s0.w)
    tree_equal(out0.prior, priors.constant_prior(1.0, np.float64))
    f = jax.jit(lambda X, y, p: gp.fit(gp.GPISParams(), X, y, capacity=16, prior=p))(
        X, y, jax.tree.map(jnp.asarray, bad)
    )
    assert int(f.status) == gp.Status.BAD_PRIOR and int(f.n) == 0
    assert np.all(np.isfinite(predict(f, queries(3))[0]))


def test_lml_refit_and_hyperparameters_use_the_prior_residual():
    X, y = data(25)
    p = make_prior()
    s = gp.fit(gp.GPISParams(), X, y, prior=p)
    _, _, G, r = np_posterior(p, X, y, X[:1])
    sign, logdet = np.linalg.slogdet(G)
    ref = -0.5 * r @ np.linalg.solve(G, r) - 0.5 * logdet - 0.5 * len(X) * np.log(2 * np.pi)
    np.testing.assert_allclose(learn.state_log_marginal_likelihood(s), ref, rtol=1e-10)
    np.testing.assert_allclose(learn.state_log_marginal_likelihood(s, s.params), ref, rtol=1e-10)
    np.testing.assert_allclose(
        learn.log_marginal_likelihood(s.params, X, y, prior=p), ref, rtol=1e-10
    )
    # refactorize keeps the prior and the model
    rf = learn.refactorize(s)
    np.testing.assert_allclose(rf.w, s.w, rtol=1e-10, atol=1e-12)
    params, info = learn.fit_hyperparameters(s, steps=5, bounds={"noise": (0.05, 10.0)})
    assert np.isfinite(float(info.lml)) and float(info.lml) >= float(info.initial_lml) - 1e-9
    new = learn.refit(s, params)
    ref_new = gp.fit(params, X, y, prior=p)
    np.testing.assert_allclose(predict(new, X[:5])[0], predict(ref_new, X[:5])[0], rtol=1e-9)
    with pytest.raises(ValueError, match="learn_prior_mean"):
        learn.fit_hyperparameters(s, steps=2, learn_prior_mean=True)
