"""Streaming GPIS (jaxgpis.gpis.streaming): exactness of one cell, the sliding window, bounded
memory, counted drops, continuity across cell borders, accuracy on an analytic sphere.

References are independent of the streaming code: a dense NumPy posterior written in the tests
(``np_posterior``), :func:`jaxgpis.gpis.fit` on the data a cell should hold, and the sphere's
analytic signed distance. Few compilations: each stream layout is built once per dtype (module
fixtures) and every frame has the same size.
"""

import numpy as np
import pytest

import jaxgpis.gpis as g
from tests.conftest import TOL
from tests.test_gpis import np_posterior

P = g.GPISParams()
LO, HI = np.array([-0.5] * 3), np.array([0.5] * 3)
R = 0.3  # sphere radius; the 2 x 2 x 2 grid's borders cut through its centre
FRAME = 40  # every frame has this many samples (one compiled program per layout and dtype)
DTYPES = [np.float32, np.float64]


def sphere_points(n, seed=0):
    P_ = np.random.default_rng(seed).normal(size=(n, 3))
    return R * P_ / np.linalg.norm(P_, axis=1, keepdims=True)


def random_data(n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.4, 0.4, (n, 3)), (rng.random(n) < 0.4).astype(float)


def frames(X, y):
    for i in range(0, len(X), FRAME):
        yield X[i : i + FRAME], y[i : i + FRAME]


# ----------------------------------------------------------------------------------------------
# one cell: the exact model, and the sliding window


@pytest.mark.parametrize("dtype", DTYPES, ids=["f32", "f64"])
def test_one_cell_equals_exact_model_then_slides(dtype):
    cap = 2 * FRAME
    s = g.init_stream(P, LO, HI, 1, cap, dtype=dtype)
    X, y = random_data(12 * FRAME, seed=1)
    for Xf, yf in frames(X[:cap], y[:cap]):
        s = g.stream_add(s, Xf.astype(dtype), yf.astype(dtype))
    assert int(s.cells.n[0]) == cap and int(s.n_evicted) == 0
    rtol, atol = TOL[dtype]
    # the cell is the exact model of the same data: its factor is the dense Cholesky factor
    cell = g.cell_of(s, 0)
    assert cell.dtype == dtype
    G = np.diag(np.full(cap, 0.3**2)) + 1.0 / np.sqrt(
        ((X[:cap, None] - X[None, :cap]) ** 2).sum(-1) + 0.2**2
    )
    Lt_ref = np.linalg.cholesky(G).T
    np.testing.assert_allclose(cell.Lt, Lt_ref, rtol=rtol, atol=10 * atol)
    if dtype == np.float64:  # and jaxgpis.gpis.fit's state, to rounding
        exact = g.fit(P, X[:cap], y[:cap], capacity=cap)
        for a, b in ((cell.Lt, exact.Lt), (cell.w, exact.w), (cell.X, exact.X)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    Q = np.random.default_rng(2).uniform(-0.5, 0.5, (30, 3)).astype(dtype)
    mu_ref, var_ref = np_posterior(X[:cap], y[:cap], Q)
    mu, var = g.stream_predict(s, Q)
    assert mu.dtype == dtype and var.dtype == dtype
    np.testing.assert_allclose(mu, mu_ref, rtol=rtol, atol=atol)
    np.testing.assert_allclose(var, var_ref, rtol=rtol, atol=atol)
    np.testing.assert_allclose(g.stream_mean(s, Q), mu_ref, rtol=rtol, atol=atol)
    # memory is fixed: 10x more samples later, the same bytes, and the cell holds the newest
    nbytes = g.stream_bytes(s)
    for Xf, yf in frames(X[cap:], y[cap:]):
        s = g.stream_add(s, Xf.astype(dtype), yf.astype(dtype))
    assert g.stream_bytes(s) == nbytes
    assert int(s.n_seen) == len(X) and int(s.n_evicted) == len(X) - cap
    assert int(s.cells.n[0]) == cap and int(s.n_rejected) == 0
    last = slice(len(X) - cap, None)
    np.testing.assert_array_equal(s.cells.X[0], X[last].astype(dtype))
    mu_ref, var_ref = np_posterior(X[last], y[last], Q)
    mu, var = g.stream_predict(s, Q)
    # float32: the window is kept by cap^2 downdates of the factor, not one refactorisation
    tol = 10 if dtype == np.float32 else 1
    np.testing.assert_allclose(mu, mu_ref, rtol=tol * rtol, atol=tol * atol)
    np.testing.assert_allclose(var, var_ref, rtol=tol * rtol, atol=tol * atol)


def test_full_cell_drops_and_spacing_skips_are_counted():
    # the layout of the f64 test above (same compiled program: the rules are data)
    cap = 2 * FRAME
    s = g.init_stream(P, LO, HI, 1, cap, spacing=0.05, when_full="drop", dtype=np.float64)
    X, y = random_data(3 * FRAME, seed=3)
    X[1] = X[0] + 0.01  # within the spacing of X[0]: skipped
    for Xf, yf in frames(X, y):
        s = g.stream_add(s, Xf, yf)
    n = int(s.cells.n[0])
    assert n == cap
    assert int(s.n_skipped) >= 1 and int(s.n_evicted) == 0 and int(s.n_dropped_full) >= 1
    assert int(s.n_skipped) + int(s.n_dropped_full) + n == len(X)
    held = np.asarray(s.cells.X[0, :n])
    d = np.linalg.norm(held[:, None] - held[None], axis=-1) + np.eye(n)
    assert d.min() >= 0.05  # nothing closer than the spacing was kept


# ----------------------------------------------------------------------------------------------
# a 2 x 2 x 2 grid around a sphere


@pytest.fixture(scope="module", params=DTYPES, ids=["f32", "f64"])
def sphere_stream(request):
    dtype = request.param
    s = g.init_stream(P, LO, HI, 2, 160, overlap=0.25, dtype=dtype)
    X = sphere_points(10 * FRAME)
    y = np.zeros(len(X))
    # the last frame also carries 3 samples outside the box and one NaN: counted, not added
    X[-4:-1] = [[0.7, 0.0, 0.0], [0.0, -0.51, 0.0], [0.1, 0.1, 2.0]]
    X[-1] = [np.nan, 0.0, 0.0]
    for Xf, yf in frames(X, y):
        s = g.stream_add(s, Xf.astype(dtype), yf.astype(dtype))
    return s, X[:-4], dtype


def test_samples_outside_the_box_are_counted(sphere_stream):
    s, X, _ = sphere_stream
    assert int(s.n_outside) == 3 and int(s.n_nonfinite) == 1
    assert int(s.n_seen) == len(X) + 4 and int(s.n_rejected) == 0
    # every kept sample went to each cell whose overlapped box holds it, and nowhere else
    lo, hi = g.cell_boxes(s)
    expected = ((X[:, None] > lo[None]) & (X[:, None] < hi[None])).all(-1).sum(0)
    np.testing.assert_array_equal(np.asarray(s.cells.n), expected)
    assert np.all(expected < s.config.capacity)  # nothing forgotten in this test


def test_partition_of_unity(sphere_stream):
    s, _, dtype = sphere_stream
    Q = np.random.default_rng(4).uniform(-0.6, 0.6, (400, 3)).astype(dtype)
    W = np.asarray(g.partition_weights(s, Q))
    np.testing.assert_allclose(W.sum(1), 1.0, rtol=1e-6)
    assert W.min() >= 0.0
    lo, hi = g.cell_boxes(s)
    inside = ((Q[:, None] >= lo[None]) & (Q[:, None] <= hi[None])).all(-1)
    edge = ((Q[:, None] < lo[None]) | (Q[:, None] > hi[None])).any(-1)  # outside a box ...
    out_of_box = edge & (np.abs(Q) <= 0.5).all(-1)[:, None]  # ... and inside the stream's box
    assert np.all(W[out_of_box] == 0.0) and inside.any(1).all()


def test_mean_and_variance_continuous_across_borders(sphere_stream):
    s, _, dtype = sphere_stream
    rng = np.random.default_rng(5)
    # both sides of each border plane (x, y or z = 0) at distance 1e-6, and a dense line across
    base = rng.uniform(-0.35, 0.35, (20, 3))
    pairs = []
    for a in range(3):
        lo_side, hi_side = base.copy(), base.copy()
        lo_side[:, a], hi_side[:, a] = -0.5e-6, 0.5e-6
        pairs.append((lo_side, hi_side))
    A = np.concatenate([p[0] for p in pairs]).astype(dtype)
    B = np.concatenate([p[1] for p in pairs]).astype(dtype)
    t = np.linspace(-0.2, 0.2, 4001)
    line = np.stack([t, np.full_like(t, 0.05), np.full_like(t, R + 0.02)], -1).astype(dtype)
    mu, var = g.stream_predict(s, np.concatenate([A, B, line]))
    mu, var = np.asarray(mu, np.float64), np.asarray(var, np.float64)
    k = len(A)
    np.testing.assert_allclose(mu[:k], mu[k : 2 * k], atol=1e-5, rtol=0)
    np.testing.assert_allclose(var[:k], var[k : 2 * k], atol=1e-5, rtol=0)
    bound = []
    for f in (mu[2 * k :], var[2 * k :]):
        steps = np.abs(np.diff(f))
        bound.append(4 * np.median(steps) + 1e-6)
        assert steps.max() <= bound[-1]
    # the test can fail: the two cells on either side disagree at the border (a hard switch
    # between them would jump by more than the bound above)
    x0 = line[2000:2001].astype(np.float64)
    own = []
    for c in ((0, 1, 1), (1, 1, 1)):
        i = np.ravel_multi_index(c, (2, 2, 2))
        n = int(s.cells.n[i])
        own.append(np_posterior(s.cells.X[i, :n], s.cells.y[i, :n], x0)[0][0])
    assert abs(own[0] - own[1]) > 2 * bound[0]


def test_blended_sphere_against_the_analytic_sdf(sphere_stream):
    s, X, dtype = sphere_stream
    # |mean| is small at the data's surface (0.3 m sphere, prior 1 far away), and the zero level
    # set along rays from the centre lies within a few mm of the sphere
    surf = sphere_points(200, seed=6)
    dirs = sphere_points(60, seed=7) / R
    r = np.linspace(0.2, 0.4, 201)
    Q = (dirs[:, None, :] * r[None, :, None]).reshape(-1, 3)
    mu = np.asarray(g.stream_mean(s, np.concatenate([surf, Q]).astype(dtype)), np.float64)
    assert np.abs(mu[: len(surf)]).max() < 0.05
    mu = mu[len(surf) :].reshape(len(dirs), len(r))
    assert np.all(mu[:, 0] < 0) and np.all(mu[:, -1] > 0)
    i = np.argmax(mu > 0, axis=1)  # first positive sample along each ray
    j = np.arange(len(dirs))
    r0 = r[i - 1] - mu[j, i - 1] * (r[i] - r[i - 1]) / (mu[j, i] - mu[j, i - 1])
    sdf = r0 - R  # the analytic signed distance of the zero crossing
    assert np.abs(sdf).max() < 5e-3


def test_bad_arguments_name_themselves(sphere_stream):
    s, _, dtype = sphere_stream
    Q = sphere_points(8, seed=8).astype(dtype)
    with pytest.raises(ValueError, match="Xq"):
        g.stream_mean(s, Q[:, :2])
    with pytest.raises(ValueError, match="X_batch"):
        g.stream_add(s, Q[:, :2], np.zeros(8))
    with pytest.raises(ValueError, match="y_batch"):
        g.stream_add(s, Q, np.zeros(7))
    bad = [
        (dict(capacity=0), "capacity"),
        (dict(overlap=0.0), "overlap"),
        (dict(overlap=0.6), "overlap"),
        (dict(spacing=-1.0), "spacing"),
        (dict(when_full="newest"), "when_full"),
        (dict(cells_per_axis=(2, 2)), "cells_per_axis"),
        (dict(cells_per_axis=0), "cells_per_axis"),
        (dict(hi=[0.5, 0.5, -0.6]), "hi"),
        (dict(lo=[0.0, np.nan, 0.0]), "lo"),
    ]
    for kw, name in bad:
        args = dict(lo=LO, hi=HI, cells_per_axis=2, capacity=8) | kw
        with pytest.raises(ValueError, match=name):
            g.init_stream(P, **args)
