"""The fused update + jets (gpis.add_with_jets) and the fused greedy step
(strategies.add_and_greedy): one solve over the factor for an add and the posterior's jets at the
new point.

Checked against a dense NumPy posterior written here (mean, variance, and their gradients by
central differences of the dense formulas), against ``gpis.add`` followed by ``gpis.point_jets``
/ ``greedy_direction``, for rejected observations, under ``lax.scan`` and ``vmap``, and in the
compiled HLO (no copy of the factor), in float32 and float64.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgpis as gp
from jaxgpis import gpis, priors, strategies
from tests.test_triangular import NATIVE, factor_copies

L_IMQ, NOISE = 0.2, 0.3  # the paper's kernel (eq. 7) and noise
_point_jets = jax.jit(gpis.point_jets)
TOL = {np.float32: 2e-4, np.float64: 1e-6}  # float64: the central differences (h = 1e-5)


def _imq(A, B, l=L_IMQ):
    d2 = ((A[:, None, :] - B[None, :, :]) ** 2).sum(-1)
    return 1.0 / np.sqrt(d2 + l**2)


def dense_posterior(X, y, x, m0=1.0):
    """(mean, variance) of the paper's GP (constant prior mean ``m0``) at ``x``: dense solves."""
    K = _imq(X, X) + NOISE**2 * np.eye(len(X))
    kx = _imq(X, x[None])[:, 0]
    mu = m0 + kx @ np.linalg.solve(K, y - m0)
    var = 1.0 / L_IMQ - kx @ np.linalg.solve(K, kx)
    return mu, var


def dense_jets(X, y, x, h=1e-5):
    mu, var = dense_posterior(X, y, x)
    g_mu, g_var = np.zeros(3), np.zeros(3)
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        (mp, vp), (mm, vm) = dense_posterior(X, y, x + e), dense_posterior(X, y, x - e)
        g_mu[a], g_var[a] = (mp - mm) / (2 * h), (vp - vm) / (2 * h)
    return mu, g_mu, var, g_var, g_mu / np.linalg.norm(g_mu)


def _data(n=24, seed=3):
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(n + 4, 3))
    P = 0.2 * P / np.linalg.norm(P, axis=1, keepdims=True)
    y = np.zeros(n + 4)
    y[::4] = 1.0  # a few free-space labels, so the mean is not flat
    P[::4] *= 1.6
    return P, y


def _close(a, ref, dtype, scale=1.0):
    a = np.asarray(a, np.float64)
    np.testing.assert_allclose(a, ref, rtol=0, atol=TOL[dtype] * max(scale, np.abs(ref).max()))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_add_with_jets_against_dense_posterior(dtype):
    """After adding (x, 0), the jets at x equal the dense posterior's (finite-difference
    gradients), and the state equals gpis.add's."""
    if dtype == np.float64 and not jax.config.jax_enable_x64:
        pytest.skip("float64 needs x64")
    P, y = _data()
    n = 24
    state = gp.fit(gp.GPISParams(), jnp.asarray(P[:n], dtype), jnp.asarray(y[:n], dtype), 32)
    for x in (P[n + 1], P[n + 2] * 0.9, P[2] + 0.01):  # new points, one near a data point
        new, jets = gpis.add_with_jets(state, jnp.asarray(x, dtype), jnp.asarray(0.0, dtype))
        assert int(new.n) == n + 1 and int(new.status) == gp.Status.OK
        X1 = np.vstack([P[:n], x[None]]).astype(np.float64)
        y1 = np.append(y[:n], 0.0)
        ref = dense_jets(X1, y1, np.asarray(x, np.float64))
        for a, r in zip(jets, ref, strict=True):
            assert a.dtype == dtype
            _close(a, r, dtype, scale=5.0 if dtype == np.float32 else 1.0)
        # a new data point: the variance there is the noise-limited one, well below the prior's
        assert float(jets.variance) < 0.5 * NOISE**2 * 10
        added = gp.add(state, jnp.asarray(x, dtype), jnp.asarray(0.0, dtype))
        np.testing.assert_array_equal(np.asarray(new.Lt), np.asarray(added.Lt))
        np.testing.assert_array_equal(np.asarray(new.w), np.asarray(added.w))
        for a, b in zip(jets, _point_jets(added, jnp.asarray(x, dtype)), strict=True):
            _close(a, np.asarray(b, np.float64), dtype)


def test_add_with_jets_other_models_match_add_then_jets():
    """A Matern kernel with a superquadric prior mean, and a model with gradient rows: the
    fused result equals gpis.add followed by gpis.point_jets (each tested against dense
    references elsewhere)."""
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    P, y = _data(seed=5)
    X, Y = jnp.asarray(P[:24], dtype), jnp.asarray(y[:24], dtype)
    matern = gp.GPISParams(length_scale=0.1, noise=0.1, kernel="matern52")
    sq = priors.PriorParams(
        center=jnp.zeros(3, dtype),
        rotation=jnp.eye(3, dtype=dtype),
        axes=jnp.asarray([0.2, 0.15, 0.1], dtype),
        eps=jnp.asarray([1.0, 1.0], dtype),
        slope=jnp.asarray(10.0, dtype),
        weight=jnp.asarray(1.0, dtype),
        m0=jnp.asarray(1.0, dtype),
        cost=jnp.asarray(0.0, dtype),
    )
    grad = gp.GPISParams(gradient_noise=1.0)
    with_normals = gp.init(grad, 128, dtype=dtype, gradients=True)
    for i in range(8):
        with_normals = gp.add_normal(with_normals, X[i], jnp.asarray([0.0, 0.0, 1.0], dtype))
    states = [gp.set_prior(gp.fit(matern, X, Y, 32), sq), with_normals]
    x = jnp.asarray(P[25], dtype)
    tol = 1e-9 if dtype == jnp.float64 else 2e-4

    @jax.jit
    def both(s, x):
        zero = jnp.zeros((), dtype)
        ref_state = gp.add(s, x, zero)
        return gpis.add_with_jets(s, x, zero), ref_state, gpis.point_jets(ref_state, x)

    for s in states:
        (new, jets), ref_state, ref = both(s, x)
        assert int(new.n) == int(s.n) + 1 == int(ref_state.n)
        for a, b in zip(jets, ref, strict=True):
            scale = max(1.0, float(jnp.abs(b).max()))
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=tol * scale)


def test_rejected_observation_leaves_the_model_and_gives_its_jets():
    """Under jit a NaN point or a full buffer is refused with a status; the buffers do not
    change and the jets are those of the unchanged model. Eagerly the same inputs raise."""
    dtype = jnp.float32
    P, y = _data()
    full = gp.fit(gp.GPISParams(), jnp.asarray(P[:24], dtype), jnp.asarray(y[:24], dtype), 24)
    roomy = gp.fit(gp.GPISParams(), jnp.asarray(P[:24], dtype), jnp.asarray(y[:24], dtype), 32)
    f = jax.jit(gpis.add_with_jets)
    x = jnp.asarray(P[25], dtype)
    for s, q, status in (
        (full, x, gp.Status.FULL),
        (roomy, jnp.asarray([jnp.nan, 0.0, 0.0], dtype), gp.Status.NONFINITE),
    ):
        new, jets = f(s, q, jnp.asarray(0.0, dtype))
        assert int(new.status) == status and int(new.n_rejected) == int(s.n_rejected) + 1
        assert int(new.n) == int(s.n)
        for a, b in zip(new, s, strict=True):
            if isinstance(a, jax.Array) and a.shape == s.Lt.shape:
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(new.w), np.asarray(s.w))
        if status == gp.Status.FULL:
            for a, b in zip(jets, _point_jets(s, q), strict=True):
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-5)
        else:  # a NaN query: NaN jets and a zero normal, as point_jets gives
            assert np.isnan(float(jets.mean)) and not np.any(np.asarray(jets.normal))
    with pytest.raises(gp.GPISError, match="add_with_jets"):
        gpis.add_with_jets(full, x, 0.0)
    with pytest.raises(gp.GPISError, match="add_with_jets"):
        gpis.add_with_jets(roomy, jnp.asarray([jnp.nan, 0.0, 0.0], dtype), 0.0)
    with pytest.raises(gp.GPISError, match="y must be a scalar"):
        gpis.add_with_jets(roomy, x, jnp.zeros(2))


def _loop(step_fn, state, xs):
    def body(s, x):
        s, d = step_fn(s, x)
        return s, d

    return jax.lax.scan(body, state, xs)


def test_add_and_greedy_equals_add_then_greedy_in_a_scan():
    """A chain of fused steps (the robot's loop) gives the directions and the final model of
    add followed by greedy_direction, in float32 (JAX's default) and under vmap over models."""
    dtype = jnp.float32
    P, y = _data(n=40, seed=9)
    state = gp.fit(gp.GPISParams(), jnp.asarray(P[:20], dtype), jnp.zeros(20, dtype), 64)
    xs = jnp.asarray(P[20:40], dtype)
    zero = jnp.zeros((), dtype)

    def apart(s, x):
        s = gp.add(s, x, zero)
        return s, strategies.greedy_direction(s, x)

    def fused(s, x):
        return strategies.add_and_greedy(s, x, zero)

    loop = jax.jit(_loop, static_argnums=0)
    (sa, da), (sf, df) = loop(apart, state, xs), loop(fused, state, xs)
    assert int(sf.n) == 40
    np.testing.assert_allclose(np.asarray(df), np.asarray(da), rtol=0, atol=2e-4)
    assert float(jnp.linalg.norm(df, axis=1).min()) > 0.039  # every step has length alpha
    np.testing.assert_allclose(np.asarray(sf.w), np.asarray(sa.w), rtol=0, atol=1e-5)
    # vmapped over two models (batched factors)
    other = gp.fit(gp.GPISParams(), jnp.asarray(P[::2][:20], dtype), jnp.zeros(20, dtype), 64)
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), state, other)
    _, dv = jax.jit(jax.vmap(fused, in_axes=(0, None)))(both, xs[0])
    _, da = jax.jit(jax.vmap(apart, in_axes=(0, None)))(both, xs[0])
    for i in range(2):
        d = da[i]
        np.testing.assert_allclose(np.asarray(dv[i]), np.asarray(d), rtol=0, atol=2e-4)


@pytest.mark.skipif(not NATIVE, reason="the XLA fallback solves the whole buffer")
def test_donated_add_and_greedy_does_not_copy_the_factor():
    cap = 48
    P, y = _data()
    state = gp.fit(gp.GPISParams(), jnp.asarray(P[:20]), jnp.zeros(20), cap)
    f = jax.jit(strategies.add_and_greedy, donate_argnums=0)
    hlo = f.lower(state, jnp.asarray(P[21]), 0.0).compile().as_text()
    assert factor_copies(hlo, cap) == []
