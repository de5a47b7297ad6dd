"""Bad input: a clear error at the boundary, a status flag inside jit, never a corrupted state."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgpis as gp


@pytest.fixture
def state():
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.3, 0.3, size=(10, 3))
    return gp.fit(gp.GPISParams(), X, np.zeros(10), capacity=12)


def assert_same_buffers(a, b):
    for name in ("X", "y", "Lt", "w", "n"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)))


@pytest.mark.parametrize(
    "x,y",
    [
        ([np.nan, 0.0, 0.0], 0.0),
        ([0.0, np.inf, 0.0], 0.0),
        ([0.0, 0.0, 0.0], np.nan),
    ],
)
def test_nonfinite_observation(state, x, y):
    with pytest.raises(gp.GPISError, match="NaN or inf"):
        gp.add(state, jnp.asarray(x), y)
    out = jax.jit(gp.add)(state, jnp.asarray(x), jnp.asarray(y))
    assert int(out.status) == gp.Status.NONFINITE
    assert int(out.n_rejected) == 1
    assert_same_buffers(out, state)


@pytest.mark.parametrize("x", [np.zeros(2), np.zeros((1, 3)), np.zeros(4)])
def test_wrong_shapes(state, x):
    with pytest.raises(gp.GPISError, match="shape"):
        gp.add(state, x, 0.0)
    with pytest.raises(gp.GPISError, match="shape"):
        jax.jit(gp.add)(state, jnp.asarray(x), 0.0)


def test_wrong_target_shape_and_dtype(state):
    with pytest.raises(gp.GPISError, match="scalar"):
        gp.add(state, np.zeros(3), np.zeros(2))
    with pytest.raises(gp.GPISError, match="real"):
        gp.add(state, np.array(["a", "b", "c"]), 0.0)
    with pytest.raises(gp.GPISError, match="shape"):
        gp.fit(gp.GPISParams(), np.zeros((4, 3)), np.zeros(3))


def test_empty_data():
    with pytest.raises(gp.GPISError, match="no data"):
        gp.fit(gp.GPISParams(), np.zeros((0, 3)), np.zeros(0))
    with pytest.raises(gp.GPISError, match="capacity"):
        gp.init(gp.GPISParams(), capacity=0)


def test_full_buffer(state):
    s = gp.add(state, jnp.array([0.5, 0.5, 0.5]), 1.0)
    s = gp.add(s, jnp.array([-0.5, 0.5, 0.5]), 1.0)
    assert int(s.n) == s.capacity
    with pytest.raises(gp.GPISError, match="full"):
        gp.add(s, jnp.array([0.5, -0.5, 0.5]), 1.0)
    out = jax.jit(gp.add)(s, jnp.array([0.5, -0.5, 0.5]), 1.0)
    assert int(out.status) == gp.Status.FULL
    assert_same_buffers(out, s)
    with pytest.raises(gp.GPISError, match="full"):
        gp.add_many(state, np.ones((3, 3)), np.ones(3))
    out = jax.jit(gp.add_many)(state, jnp.ones((3, 3)) * jnp.arange(3.0)[:, None], jnp.ones(3))
    assert int(out.status) == gp.Status.FULL
    assert_same_buffers(out, state)


def test_duplicate_point_with_tiny_noise_is_a_bad_pivot():
    X = np.random.default_rng(1).uniform(-0.3, 0.3, size=(5, 3))
    s = gp.fit(gp.GPISParams(noise=1e-9), X, np.zeros(5), capacity=8)
    with pytest.raises(gp.GPISError, match="pivot"):
        gp.add(s, X[2], 0.0)
    out = jax.jit(gp.add)(s, jnp.asarray(X[2]), 0.0)
    assert int(out.status) == gp.Status.BAD_PIVOT
    assert_same_buffers(out, s)
    with pytest.raises(gp.GPISError, match="pivot"):
        gp.add_many(s, X[:2] + 1e-12, np.zeros(2))
    with pytest.raises(gp.GPISError, match="pivot"):
        gp.fit(gp.GPISParams(noise=0.0), np.vstack([X, X[:1]]), np.zeros(6))
    # inside jit, fit reports the failure as data and returns an empty model, not NaN
    bad = jax.jit(lambda X, y: gp.fit(gp.GPISParams(noise=0.0), X, y))(
        np.vstack([X, X[:1]]), np.zeros(6)
    )
    assert int(bad.status) == gp.Status.BAD_PIVOT and int(bad.n) == 0
    assert np.isfinite(float(gp.mean(bad, jnp.zeros(3))))


def test_remove_bad_index(state):
    with pytest.raises(gp.GPISError, match="outside"):
        gp.remove(state, 10)
    with pytest.raises(gp.GPISError, match="outside"):
        gp.remove(state, -1)
    out = jax.jit(gp.remove)(state, 11)
    assert int(out.status) == gp.Status.BAD_INDEX
    assert_same_buffers(out, state)


def test_bad_params():
    with pytest.raises(gp.GPISError, match="length_scale"):
        gp.GPISParams(length_scale=0.0)
    with pytest.raises(gp.GPISError, match="noise"):
        gp.GPISParams(noise=-1.0)
    with pytest.raises(ValueError, match="unknown kernel"):
        gp.GPISParams(kernel="gaussian-ish")


def test_nan_data_in_fit():
    X = np.zeros((3, 3))
    X[1, 1] = np.nan
    with pytest.raises(gp.GPISError, match="NaN"):
        gp.fit(gp.GPISParams(), X, np.zeros(3))


def test_normal_far_from_data_is_undefined_nan_or_zero():
    # no data: the gradient vanishes, so the normal is undefined (NaN, documented) and
    # normal_or_zero gives the zeros that the projecting consumers use
    s = gp.init(gp.GPISParams(), capacity=4)
    n = gp.normal(s, jnp.array([1.0, 2.0, 3.0]))
    assert np.all(np.isnan(np.asarray(n)))
    np.testing.assert_array_equal(np.asarray(gp.gpis.normal_or_zero(s, jnp.ones(3))), 0.0)
