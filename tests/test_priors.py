"""Tests for jaxgpis.priors against formulas written here, analytic shapes and finite diffs."""

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxgpis import priors
from jaxgpis.priors import PriorParams, constant_prior, fit_prior, prior_mean, prior_mean_batch

ROT = Rotation.from_euler("xyz", [0.3, -0.5, 0.8]).as_matrix()


def make_params(dtype, eps=(0.6, 0.8), weight=0.7):
    return PriorParams(
        center=jnp.asarray([0.1, -0.05, 0.2], dtype),
        rotation=jnp.asarray(ROT, dtype),
        axes=jnp.asarray([0.2, 0.1, 0.15], dtype),
        eps=jnp.asarray(eps, dtype),
        slope=jnp.asarray(10.0, dtype),
        weight=jnp.asarray(weight, dtype),
        m0=jnp.asarray(1.0, dtype),
        cost=jnp.zeros((), dtype),
    )


def reference_mean(x, c, R, a, eps, s, w, m0):
    """Superquadric prior mean written out in float64 numpy, directly from the formula."""
    q = R.T @ (np.asarray(x, float) - c)
    e1, e2 = eps
    F = (np.abs(q[0] / a[0]) ** (2 / e2) + np.abs(q[1] / a[1]) ** (2 / e2)) ** (e2 / e1)
    F += np.abs(q[2] / a[2]) ** (2 / e1)
    f = F ** (e1 / 2)
    d = np.linalg.norm(q) * (1 - 1 / f)
    return w * np.tanh(s * d) + (1 - w) * m0


def test_prior_mean_matches_formula(dtype, tol):
    rtol, atol = tol
    p = make_params(dtype)
    X = np.random.default_rng(0).uniform(-0.4, 0.6, size=(64, 3))
    got = np.asarray(prior_mean_batch(p, jnp.asarray(X, dtype)))
    assert got.dtype == dtype
    ref = [
        reference_mean(x, [0.1, -0.05, 0.2], ROT, [0.2, 0.1, 0.15], (0.6, 0.8), 10, 0.7, 1)
        for x in X
    ]
    np.testing.assert_allclose(got, ref, rtol=rtol, atol=10 * atol)


def test_radial_distance_of_sphere_is_exact(dtype, tol):
    rtol, atol = tol
    p = make_params(dtype, eps=(1.0, 1.0))._replace(axes=jnp.full(3, 0.2, dtype))
    X = np.random.default_rng(1).normal(size=(32, 3)) * 0.3
    d = np.asarray(jax.vmap(priors.radial_distance, (None, 0))(p, jnp.asarray(X, dtype)))
    ref = np.linalg.norm(X - [0.1, -0.05, 0.2], axis=1) - 0.2
    np.testing.assert_allclose(d, ref, rtol=rtol, atol=10 * atol)


def test_constant_prior_is_exactly_m0(dtype):
    p = constant_prior(1.0, dtype)
    X = jnp.asarray(np.random.default_rng(2).normal(size=(10, 3)), dtype)
    np.testing.assert_array_equal(np.asarray(prior_mean_batch(p, X)), np.ones(10, dtype))
    g = jax.vmap(jax.grad(prior_mean, argnums=1), (None, 0))(p, X)
    np.testing.assert_array_equal(np.asarray(g), 0)


def test_grad_matches_finite_differences():
    p = make_params(np.float64)
    rng = np.random.default_rng(3)
    h = 1e-6
    for x in rng.uniform(-0.3, 0.5, size=(8, 3)):
        g = np.asarray(jax.grad(prior_mean, argnums=1)(p, jnp.asarray(x)))
        fd = [
            (float(prior_mean(p, x + h * e)) - float(prior_mean(p, x - h * e))) / (2 * h)
            for e in np.eye(3)
        ]
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-7)


def test_finite_at_centre_and_on_axes_float32():
    p = make_params(np.float32, eps=(0.1, 0.1), weight=1.0)
    c = np.asarray(p.center)
    R = np.asarray(p.rotation)
    pts = [c, c + 0.3 * R[:, 0], c + 0.05 * R[:, 2], c + 5.0 * R[:, 1]]
    for x in pts:
        x = jnp.asarray(x, jnp.float32)
        v, g = jax.value_and_grad(prior_mean, argnums=1)(p, x)
        assert np.isfinite(float(v)) and np.all(np.isfinite(np.asarray(g)))
    assert float(prior_mean(p, jnp.asarray(c, jnp.float32))) == pytest.approx(-1, abs=1e-3)
    assert float(prior_mean(p, jnp.asarray(c + 5.0 * R[:, 1], jnp.float32))) == pytest.approx(1)


def test_jit_and_vmap_agree_with_eager():
    p = make_params(np.float64)
    X = jnp.asarray(np.random.default_rng(4).normal(size=(6, 3)) * 0.3)
    eager = np.array([float(prior_mean(p, x)) for x in X])
    np.testing.assert_allclose(np.asarray(jax.jit(prior_mean_batch)(p, X)), eager, rtol=1e-12)
    batched = jax.vmap(prior_mean, (0, None))(jax.tree.map(lambda a: jnp.stack([a, a]), p), X[0])
    np.testing.assert_allclose(np.asarray(batched), eager[0], rtol=1e-12)


def test_rotation_from_vector_matches_scipy(dtype, tol):
    rtol, atol = tol
    for w in ([0.3, -0.2, 0.9], [1e-6, 0, 0], [0, 0, 0]):
        R = np.asarray(priors.rotation_from_vector(jnp.asarray(w, dtype)))
        np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), rtol=rtol, atol=atol)


def ellipsoid_samples(n, axes, R, c, seed=0):
    u = np.random.default_rng(seed).normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return (u * axes) @ R.T + c


@pytest.mark.parametrize("ellipsoid", [True, False])
def test_fit_recovers_ellipsoid_axes(dtype, ellipsoid):
    axes = np.array([0.25, 0.12, 0.07])
    c = np.array([0.05, -0.1, 0.3])
    X = ellipsoid_samples(300, axes, ROT, c)
    p = fit_prior(jnp.asarray(X, dtype), ellipsoid=ellipsoid)
    assert p.axes.dtype == dtype and float(p.weight) == 1
    got = np.asarray(p.axes, float)
    R = np.asarray(p.rotation, float)
    # match body axes to the true ones by direction, then compare the lengths
    order = np.argmax(np.abs(R.T @ ROT), axis=1)
    rel = 2e-2 if dtype == np.float32 else 5e-3
    np.testing.assert_allclose(got, axes[order], rtol=rel)
    np.testing.assert_allclose(np.asarray(p.center, float), c, atol=rel * 0.25)
    np.testing.assert_allclose(np.asarray(p.eps, float), 1, atol=0.05)
    d = jax.vmap(priors.radial_distance, (None, 0))(p, jnp.asarray(X, dtype))
    assert float(jnp.max(jnp.abs(d))) < rel * 0.25


def test_fit_box_gives_flat_exponents_and_half_sizes():
    from jaxgpis.shapes import Box

    half = np.array([0.25, 0.25, 0.125])
    X = Box(size=tuple(2 * half)).sample_surface(400, 0)
    p = fit_prior(X)
    R = np.asarray(p.rotation)
    order = np.argmax(np.abs(R.T), axis=1)  # world axis of each body axis
    np.testing.assert_allclose(np.asarray(p.axes), half[order], rtol=0.03)
    assert np.all(np.asarray(p.eps) < 0.2)
    # the prior alone puts the middle of the top face (never "seen" as special) on the surface
    assert abs(float(priors.radial_distance(p, jnp.array([0.0, 0.0, 0.125])))) < 5e-3


def test_fit_mask_ignores_padding_and_free_hinge_pushes_out():
    X = ellipsoid_samples(120, np.array([0.2, 0.1, 0.1]), np.eye(3), np.zeros(3))
    pad = np.vstack([X, np.full((8, 3), 9.0)])
    mask = np.r_[np.ones(120, bool), np.zeros(8, bool)]
    a = fit_prior(X, ellipsoid=True)
    b = fit_prior(pad, mask, ellipsoid=True)
    np.testing.assert_allclose(np.asarray(b.axes), np.asarray(a.axes), rtol=1e-6)
    # only one side seen: contacts on the cap x > 0.1; free points where the far side would be
    cap = X[X[:, 0] > 0.1]
    free = np.array([[-0.15, 0.0, 0.0], [-0.12, 0.02, 0.0], [-0.12, 0.0, 0.02]])
    p = fit_prior(cap, free=free)
    d = jax.vmap(priors.radial_distance, (None, 0))(p, jnp.asarray(free))
    assert np.all(np.asarray(d) >= -2e-3)


def test_eager_fits_of_growing_data_compile_once_per_bucket():
    """Eager fits pad to a power-of-two number of rows (masked): 100, 110 and 120 contacts
    are one program (128 rows), and the padded fit is the fit of the data (the same axes as
    the 120 points with 8 masked far-away rows of the test above)."""
    X = ellipsoid_samples(120, np.array([0.2, 0.1, 0.1]), np.eye(3), np.zeros(3), seed=3)
    logger = logging.getLogger("jax")
    seen = []
    handler = logging.Handler()
    handler.emit = lambda record: seen.append(record.getMessage())
    logger.addHandler(handler)
    try:
        with jax.log_compiles(True):
            fits = [fit_prior(X[:n], ellipsoid=True, iters=12) for n in (100, 110, 120)]
    finally:
        logger.removeHandler(handler)
    fit_compiles = [m for m in seen if m.startswith("Compiling") and "_fit_impl" in m]
    assert len(fit_compiles) == 1, fit_compiles
    pad = np.vstack([X, np.full((8, 3), 9.0)])
    ref = fit_prior(pad, np.arange(128) < 120, ellipsoid=True, iters=12)
    np.testing.assert_allclose(np.asarray(fits[2].axes), np.asarray(ref.axes), rtol=1e-6)
    assert not np.allclose(np.asarray(fits[0].axes), np.asarray(fits[2].axes), rtol=1e-9)


def test_fit_is_jittable_with_fixed_capacity():
    X = ellipsoid_samples(64, np.array([0.2, 0.1, 0.15]), ROT, np.zeros(3))
    mask = np.arange(64) < 50
    jitted = jax.jit(lambda X, m: fit_prior(X, m, iters=20))(jnp.asarray(X), jnp.asarray(mask))
    eager = fit_prior(X, mask, iters=20)
    np.testing.assert_allclose(np.asarray(jitted.axes), np.asarray(eager.axes), rtol=1e-8)


def test_bad_input_raises():
    with pytest.raises(ValueError, match="at least 4"):
        fit_prior(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="shape"):
        fit_prior(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="finite"):
        fit_prior(np.full((10, 3), np.nan))
