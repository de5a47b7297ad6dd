"""Ill-conditioning is caught (issue 14): with a tiny noise and near-duplicate points the model is
either accurate against an extended-precision (mpmath) reference, or the update is rejected with
``status = BAD_PIVOT`` -- never a wrong mean with status OK. Both float32 and float64.

The reference is the exact GP mean of the data the model accepted (the stored, rounded points),
computed with 40 significant digits. The accuracy asked of an accepted model is the one the pivot
tolerance ``pivot_rtol = eps^(2/3)`` is there to give: about ``eps^(1/3)`` of the targets' scale
(0/1 labels), i.e. ``1e-4`` in float64 and ``1e-2`` in float32 (docs/architecture.md, "Numerical
limits"). With the former ``100 eps`` the float64 add case below was wrong by 1.5e-3 (18 % of
the mean at the query) with status OK.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgpis as gp
from jaxgpis.gpis import Status, pivot_rtol

mp = pytest.importorskip("mpmath")

ACCURACY = {np.float64: 1e-4, np.float32: 1e-2}


def mp_mean(X, y, length_scale, noise, m, Q, dps=40):
    """Exact IMQ GP mean at ``Q`` (mpmath, ``dps`` digits) of data ``X, y``."""
    mp.mp.dps = dps
    Xm = [[mp.mpf(v) for v in r] for r in np.asarray(X, np.float64).tolist()]
    l2 = mp.mpf(float(length_scale)) ** 2

    def k(a, b):
        return 1 / mp.sqrt(sum((ai - bi) ** 2 for ai, bi in zip(a, b, strict=True)) + l2)

    n = len(Xm)
    G = mp.matrix(n, n)
    for i in range(n):
        for j in range(i, n):
            G[i, j] = G[j, i] = k(Xm[i], Xm[j])
        G[i, i] += mp.mpf(float(noise)) ** 2
    b = mp.cholesky_solve(G, mp.matrix([mp.mpf(float(v)) - mp.mpf(m) for v in y]))
    Qm = [[mp.mpf(v) for v in q] for q in np.asarray(Q, np.float64).tolist()]
    return np.asarray([float(mp.mpf(m) + sum(k(q, Xm[i]) * b[i] for i in range(n))) for q in Qm])


def cluster_data(seed, k, delta, dtype):
    """Contacts on a sphere (0), free points outside (1), and ``k`` near-duplicates of one
    contact within ``delta``; query points near the cluster, outside and at the centre."""
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(20, 3))
    P = 0.15 * P / np.linalg.norm(P, axis=1, keepdims=True)
    F = rng.normal(size=(6, 3))
    F = 0.3 * F / np.linalg.norm(F, axis=1, keepdims=True)
    C = P[0] + delta * rng.normal(size=(k, 3))
    X = np.vstack([P, F, C]).astype(dtype)
    y = np.r_[np.zeros(20), np.ones(6), np.zeros(k)].astype(dtype)
    Q = np.vstack([P[0] + [0.01, 0, 0], P[0] * 1.3, [0, 0, 0], P[1] * 0.9]).astype(dtype)
    return X, y, Q


_fit = jax.jit(gp.fit, static_argnums=3)
_add = jax.jit(gp.add)
_predict = jax.jit(gp.predict)


def accepted_model(params, X, y, mode, dtype):
    """(state, indices of the accepted points) after a batch fit or one add per point."""
    if mode == "fit":
        s = _fit(params, X, y, 64)
        return s, np.arange(len(X)) if int(s.status) == Status.OK else np.arange(0)
    s, keep = gp.init(params, 64, dtype=dtype), []
    for i, (x, c) in enumerate(zip(X, y, strict=True)):
        s = _add(s, jnp.asarray(x), jnp.asarray(c))
        if int(s.status) == Status.OK:
            keep.append(i)
        else:
            assert int(s.status) == Status.BAD_PIVOT
    return s, np.asarray(keep, int)


CASES = [
    # (noise, near-duplicates, their spread, seed): the tiny noise, and the paper's
    (1e-8, 10, 1e-7, 0),
    (1e-8, 10, 1e-5, 2),
    (0.0, 10, 3e-8, 3),
    (0.3, 10, 1e-7, 0),
]


@pytest.mark.parametrize("mode", ["fit", "add"])
@pytest.mark.parametrize(("noise", "k", "delta", "seed"), CASES)
def test_tiny_noise_near_duplicates_accurate_or_flagged(dtype, mode, noise, k, delta, seed):
    X, y, Q = cluster_data(seed, k, delta, dtype)
    s, keep = accepted_model(gp.GPISParams(noise=noise), X, y, mode, dtype)
    if noise >= 0.1:  # the paper's noise: nothing to flag, everything accepted
        assert len(keep) == len(X)
    else:  # the near-duplicates cannot all be kept: the update says so
        assert len(keep) < len(X)
        if mode == "fit":
            assert int(s.status) == Status.BAD_PIVOT and int(s.n) == 0
    if len(keep) == 0:
        return
    assert int(s.n) == len(keep)
    mu = np.asarray(_predict(s, jnp.asarray(Q))[0], np.float64)
    ref = mp_mean(X[keep], y[keep], 0.2, float(s.params.noise), 1.0, Q)
    err = np.abs(mu - ref)
    assert np.all(err <= ACCURACY[dtype]), (err, ref)


def test_pivot_tolerance_is_the_documented_one():
    for dt in (np.float32, np.float64):
        assert pivot_rtol(dt) == pytest.approx(np.finfo(dt).eps ** (2 / 3))
    # the paper's noise floor sigma^2 / G_ii is far above it even in float32
    assert 0.3**2 / (1 / 0.2) > 100 * pivot_rtol(np.float32)
