"""The capacity-independent triangular solves and Cholesky deletion (jaxgpis.gpis.triangular).

Every result is checked against a dense NumPy/SciPy reference computed in the test, for both
dtypes, for the native kernels (skipped where they cannot be built) and the XLA fallback; plus
jit / lax.scan / vmap, autodiff, the one-solve point jets of the greedy step, and the compiled
HLO of the donated updates (no copy of the factor).
"""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxgpis as gp
from jaxgpis import strategies
from jaxgpis.acquisition import variance as variance_acquisition
from jaxgpis.gpis import triangular as tri

NATIVE = tri.backend() == "native"
METHODS = [
    pytest.param("native", marks=pytest.mark.skipif(not NATIVE, reason="no native kernels")),
    "xla",
]
ATOL = {np.float32: 3e-4, np.float64: 1e-11}


def factor(n: int, cap: int, dtype, seed: int = 0):
    """``(Lt, L)``: a ``(cap, cap)`` upper factor with identity padding and its dense ``L``."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) / np.sqrt(max(n, 1))
    L = np.linalg.cholesky(A @ A.T + np.eye(n))
    Lt = np.eye(cap)
    Lt[:n, :n] = L.T
    return Lt.astype(dtype), L


def reference(L, b, n, upper):
    """Dense solve of the leading block, the identity below it."""
    b = np.asarray(b, np.float64)
    out = b.copy()
    if n:
        out[:n] = scipy.linalg.solve_triangular(L, b[:n], lower=True, trans="T" if upper else 0)
    return out


def close(x, ref, dtype, factor_=1.0):
    x = np.asarray(x, np.float64)
    scale = max(1.0, float(np.abs(ref).max()))
    np.testing.assert_allclose(x, ref, rtol=0, atol=factor_ * ATOL[dtype] * scale)


def solver(upper, method):
    f = tri.solve_upper if upper else tri.solve_lower
    return jax.jit(lambda Lt, b, n: f(Lt, b, n, method=method))


@pytest.mark.parametrize("method", METHODS)
def test_solves_match_dense_reference(dtype, method):
    """n = 0, 1, fewer than one of the forward kernel's 12-column sweeps, one or more sweeps
    with leftover columns and rows (vector tails in both dtypes), and n = cap; a vector, a few
    columns and the widest block the kernel takes in one pass (16), and more than that (BLAS
    trsm)."""
    cap = 61
    rng = np.random.default_rng(1)
    fns = {up: solver(up, method) for up in (False, True)}
    for n in (0, 1, 6, 17, 24, 43, cap):
        Lt, L = factor(n, cap, dtype, seed=n)
        for up, f in fns.items():
            for shape in ((cap,), (cap, 3), (cap, 16), (cap, 20)):
                b = rng.normal(size=shape).astype(dtype)
                x = f(jnp.asarray(Lt), jnp.asarray(b), n)
                assert x.dtype == dtype and x.shape == b.shape
                close(x, reference(L, b, n, up), dtype)


def test_solve_reads_only_the_leading_block():
    """Garbage beyond n (NaN in the padding of the factor) never reaches rows < n."""
    if not NATIVE:
        pytest.skip("the XLA fallback solves the whole buffer")
    n, cap = 9, 16
    Lt, L = factor(n, cap, np.float64)
    Lt[n:, :] = np.nan
    Lt[:, n:] = np.nan
    b = np.random.default_rng(2).normal(size=cap)
    x = np.asarray(jax.jit(tri.solve_lower)(jnp.asarray(Lt), jnp.asarray(b), n))
    close(x, reference(L, b, n, False), np.float64)


@pytest.mark.parametrize("method", METHODS)
def test_solves_in_scan_and_vmap(method):
    """lax.scan over n, vmap over right-hand sides (one shared factor: folded into columns),
    over states (batched factors and n), and nested vmaps."""
    dtype, cap = np.float64, 12
    rng = np.random.default_rng(3)
    Ls = [factor(n, cap, dtype, seed=10 + n) for n in (5, 11, 12)]
    Lts = jnp.asarray(np.stack([a for a, _ in Ls]))
    ns = jnp.asarray([5, 11, 12], jnp.int32)
    B = rng.normal(size=(3, 4, cap)).astype(dtype)

    def f(Lt, b, n):
        return tri.solve_lower(Lt, b, n, method=method)

    # scan over states (factor, n) and right-hand sides
    def body(c, xs):
        Lt, b, n = xs
        return c, f(Lt, b, n)

    _, xs = jax.jit(lambda xs: jax.lax.scan(body, 0, xs))((Lts, jnp.asarray(B[:, 1]), ns))
    for s in range(3):
        close(xs[s], reference(Ls[s][1], B[s, 1], int(ns[s]), False), dtype)

    shared = jax.jit(jax.vmap(f, in_axes=(None, 0, None)))(Lts[1], jnp.asarray(B[0]), ns[1])
    for j in range(4):
        close(shared[j], reference(Ls[1][1], B[0, j], 11, False), dtype)
    states = jax.jit(jax.vmap(f))(Lts, jnp.asarray(B[:, 0]), ns)
    nested = jax.jit(jax.vmap(jax.vmap(f, in_axes=(None, 0, None))))(Lts, jnp.asarray(B), ns)
    for s in range(3):
        close(states[s], reference(Ls[s][1], B[s, 0], int(ns[s]), False), dtype)
        for j in range(4):
            close(nested[s, j], reference(Ls[s][1], B[s, j], int(ns[s]), False), dtype)


@pytest.mark.parametrize("method", METHODS)
def test_solve_derivatives(method):
    """Reverse and forward mode in b (exact: the solve is linear) and in Lt (finite
    differences), against the dense formulas."""
    dtype, n, cap = np.float64, 7, 10
    Lt, L = factor(n, cap, dtype, seed=4)
    rng = np.random.default_rng(5)
    b, c = rng.normal(size=cap), rng.normal(size=cap)
    Ltj, bj = jnp.asarray(Lt), jnp.asarray(b)

    def loss(Lt, b):
        return jnp.dot(jnp.asarray(c), tri.solve_lower(Lt, b, n, method=method))

    g_b = jax.jit(jax.grad(loss, argnums=1))(Ltj, bj)
    ref = c.copy()
    ref[:n] = scipy.linalg.solve_triangular(L, c[:n], lower=True, trans="T")
    close(g_b, ref, dtype)
    t = rng.normal(size=cap)
    jvp = jax.jit(
        lambda b, t: jax.jvp(lambda b: tri.solve_lower(Ltj, b, n, method=method), (b,), (t,))
    )
    close(jvp(bj, jnp.asarray(t))[1], reference(L, t, n, False), dtype)
    g_L = np.asarray(jax.jit(jax.grad(loss))(Ltj, bj))
    loss_ = jax.jit(loss)
    eps = 1e-6
    for i, j in ((0, 0), (1, 4), (6, 6), (2, 5)):
        d = np.zeros_like(Lt)
        d[i, j] = eps
        fd = (loss_(Ltj + d, bj) - loss_(Ltj - d, bj)) / (2 * eps)
        np.testing.assert_allclose(g_L[i, j], fd, rtol=1e-6, atol=1e-8)


def delete_reference(L, r, i):
    """Factor and ``w`` of G = L L^T without observation i, computed from scratch."""
    n = L.shape[0]
    keep = [k for k in range(n) if k != i]
    G = (L @ L.T)[np.ix_(keep, keep)]
    L2 = np.linalg.cholesky(G) if keep else np.zeros((0, 0))
    w2 = scipy.linalg.solve_triangular(L2, r[keep], lower=True) if keep else np.zeros(0)
    return L2, w2


@pytest.mark.parametrize("method", METHODS)
def test_cholesky_delete_matches_refactorisation(dtype, method):
    """Every position (first, middle, last), n = 1, n = cap, an index outside [0, n) (no
    change), and under vmap (batched states; batched indices of one factor)."""
    cap = 13
    f = jax.jit(lambda Lt, w, n, i: tri.cholesky_delete(Lt, w, n, i, method=method))
    rng = np.random.default_rng(6)
    for n, i in ((1, 0), (6, 0), (6, 3), (6, 5), (cap, 4), (6, 6), (6, -1)):
        Lt, L = factor(n, cap, dtype, seed=20 + n)
        r = rng.normal(size=n)
        w = np.zeros(cap, dtype)
        w[:n] = scipy.linalg.solve_triangular(L, r, lower=True)
        Lo, wo = f(jnp.asarray(Lt), jnp.asarray(w), n, i)
        if not 0 <= i < n:
            np.testing.assert_array_equal(np.asarray(Lo), Lt)
            np.testing.assert_array_equal(np.asarray(wo), w)
            continue
        L2, w2 = delete_reference(L, r, i)
        expect = np.eye(cap)
        expect[: n - 1, : n - 1] = L2.T
        wexp = np.zeros(cap)
        wexp[: n - 1] = w2
        close(Lo, expect, dtype, 10)
        close(wo, wexp, dtype, 10)
    if dtype != np.float64:
        return
    # vmap: two states deleting different rows, and one factor with two indices
    Lt, L = factor(8, cap, dtype, seed=30)
    r = rng.normal(size=8)
    w = np.zeros(cap, dtype)
    w[:8] = scipy.linalg.solve_triangular(L, r, lower=True)
    Lts, ws = jnp.stack([jnp.asarray(Lt)] * 2), jnp.stack([jnp.asarray(w)] * 2)
    idx = jnp.asarray([0, 5], jnp.int32)
    g = jax.jit(jax.vmap(lambda Lt, w, i: tri.cholesky_delete(Lt, w, 8, i, method=method)))
    h = jax.jit(jax.vmap(lambda i: tri.cholesky_delete(Lt, w, 8, i, method=method)))
    for Lo, wo in (g(Lts, ws, idx), h(idx)):
        for k, i in enumerate((0, 5)):
            L2, w2 = delete_reference(L, r, i)
            close(np.asarray(Lo[k])[:7, :7], L2.T, dtype, 10)
            close(np.asarray(wo[k])[:7], w2, dtype, 10)


def _jets_and_references(s, x):
    ref = (
        gp.mean(s, x),
        gp.mean_grad(s, x),
        gp.variance(s, x),
        gp.variance_grad(s, x),
        gp.gpis.normal_or_zero(s, x),  # the jets' normal is zero where gpis.normal is undefined
    )
    fast = strategies.greedy_direction(s, x)
    generic = strategies.greedy_direction(s, x, lambda s, x: variance_acquisition(s, x))
    return gp.gpis.point_jets(s, x), ref, fast, generic


def test_point_jets_and_greedy_match_autodiff(dtype, tol):
    """The one-solve mean/variance/gradients/normal equal the autodiff of gpis.mean/variance
    and gpis.normal_or_zero; the default greedy step (which uses them) equals the generic path. At a
    point near the data, on a data point, and on an empty model (the prior)."""
    rtol, atol = tol
    P = np.random.default_rng(7).normal(size=(30, 3))
    P = 0.25 * P / np.linalg.norm(P, axis=1, keepdims=True)
    state = gp.fit(gp.GPISParams(), jnp.asarray(P[:25], dtype), jnp.zeros(25, dtype), capacity=32)
    empty = gp.init(gp.GPISParams(), 32, dtype=dtype)
    f = jax.jit(_jets_and_references)  # one compilation: both states have the same shapes
    moved = 0.0
    for s, x in ((state, P[27] * 1.1), (state, P[3]), (empty, P[0])):
        jets, ref, fast, generic = f(s, jnp.asarray(x, dtype))
        for a, b in zip(jets, ref, strict=True):
            assert a.dtype == dtype
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=rtol, atol=atol)
        np.testing.assert_allclose(np.asarray(fast), np.asarray(generic), rtol=rtol, atol=atol)
        moved = max(moved, float(jnp.abs(fast).max()))
    assert moved > 0


# ----------------------------------------------------------------------------------------------
# appending columns (the new rows of L an update writes)


def _columns_reference(Lt, block, start, ok):
    out = np.array(Lt, copy=True)
    if ok:
        out[:, start : start + block.shape[1]] = block
    return out


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_set_columns_matches_a_dense_write(dtype, method):
    """Columns [start, start + k) written where ok (bit for bit: a copy), untouched where not;
    under jit, vmap over states (each its own factor), nested vmap and a shared factor."""
    cap, rng = 10, np.random.default_rng(21)
    f = jax.jit(lambda L, b, s, o: tri.set_columns(L, b, s, o, method=method))
    for n, k in ((0, 1), (4, 1), (6, 3), (9, 1), (7, 3)):
        Lt, _ = factor(n, cap, dtype, seed=n)
        block = np.zeros((cap, k), dtype)
        block[: n + k] = rng.normal(size=(n + k, k))
        for j in range(k):  # zero below the diagonal, as an update's block is
            block[n + j + 1 :, j] = 0
        for ok in (True, False):
            got = np.asarray(f(jnp.asarray(Lt), jnp.asarray(block), n, ok))
            np.testing.assert_array_equal(got, _columns_reference(Lt, block, n, ok))
    Lts = np.stack([factor(n, cap, dtype, seed=n)[0] for n in (3, 5, 8)])
    blocks = np.zeros((3, cap, 1), dtype)
    for s, n in enumerate((3, 5, 8)):
        blocks[s, : n + 1, 0] = rng.normal(size=n + 1)
    starts, oks = jnp.asarray([3, 5, 8], jnp.int32), jnp.asarray([True, False, True])
    got = np.asarray(jax.jit(jax.vmap(f))(Lts, blocks, starts, oks))
    for s in range(3):
        ref = _columns_reference(Lts[s], blocks[s], int(starts[s]), bool(oks[s]))
        np.testing.assert_array_equal(got[s], ref)
    nested = jax.jit(jax.vmap(jax.vmap(f)))(
        Lts[None].repeat(2, 0),
        blocks[None].repeat(2, 0),
        starts[None].repeat(2, 0),
        oks[None].repeat(2, 0),
    )
    np.testing.assert_array_equal(np.asarray(nested)[1], got)
    blocks[:, 6:] = 0  # zero below the diagonal of column 5
    shared = np.asarray(jax.jit(jax.vmap(f, in_axes=(None, 0, None, 0)))(Lts[1], blocks, 5, oks))
    for s in range(3):
        ref = _columns_reference(Lts[1], blocks[s], 5, bool(oks[s]))
        np.testing.assert_array_equal(shared[s], ref)


@pytest.mark.parametrize("method", METHODS)
def test_set_columns_derivatives(method):
    """Forward and reverse mode in Lt and block against the dense write's (a selection)."""
    cap, n = 8, 4
    Lt, _ = factor(n, cap, np.float64)
    block = np.zeros((cap, 2))
    block[: n + 2] = np.random.default_rng(4).normal(size=(n + 2, 2))
    block[n + 1, 0] = 0
    W = np.random.default_rng(5).normal(size=(cap, cap))

    def loss(L, b, ok):
        return jnp.sum(jnp.asarray(W) * tri.set_columns(L, b, n, ok, method=method) ** 2)

    for ok in (True, False):
        gL, gb = jax.grad(loss, argnums=(0, 1))(jnp.asarray(Lt), jnp.asarray(block), ok)
        out = _columns_reference(Lt, block, n, ok)
        mask = np.zeros((cap, cap), bool)
        if ok:
            mask[:, n : n + 2] = True
        np.testing.assert_allclose(np.asarray(gL), np.where(mask, 0, 2 * W * out), atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(gb), (2 * W * out)[:, n : n + 2] if ok else 0 * block, atol=1e-12
        )


def test_set_columns_refuses_bad_shapes():
    with pytest.raises(ValueError, match="block"):
        tri.set_columns(jnp.eye(4), jnp.zeros((3, 1)), 0, True)
    with pytest.raises(ValueError, match="scalars"):
        tri.set_columns(jnp.eye(4), jnp.zeros((4, 1)), jnp.zeros(2, jnp.int32), True)


def test_native_add_touches_no_row_below_the_new_one():
    """The native write leaves rows > n of the buffer as they were: garbage (NaN) planted below
    the new row of L stays there, while the XLA write would overwrite it with the block's zeros
    (so the native add reads and writes only the n + 1 entries above the diagonal)."""
    if not NATIVE:
        pytest.skip("no native kernels")
    cap, n = 12, 5
    Lt, _ = factor(n, cap, np.float64)
    Lt[n + 2 :, n] = np.nan
    block = np.zeros((cap, 1))
    block[: n + 1, 0] = 1.0
    got = np.asarray(jax.jit(tri.set_columns)(jnp.asarray(Lt), jnp.asarray(block), n, True))
    assert np.isnan(got[n + 2 :, n]).all()
    np.testing.assert_array_equal(got[: n + 1, n], 1.0)


# the compiled updates: no copy of the (cap, cap) factor, which is updated in place

_INSTR = re.compile(r"=\s*(?P<type>\w+)\[(?P<dims>[\d,]*)\]\{[^}]*\}\s+(?P<op>[\w-]+)\(")


def factor_copies(hlo: str, cap: int) -> list[str]:
    """copy / transpose instructions whose result is a (cap, cap) array (fusion bodies too)."""
    hits = []
    for line in hlo.splitlines():
        m = _INSTR.search(line)
        if m and m.group("dims") == f"{cap},{cap}" and m.group("op") in ("copy", "transpose"):
            hits.append(line.strip()[:160])
    return hits


@pytest.mark.skipif(not NATIVE, reason="the XLA fallback solves the whole buffer")
def test_donated_add_and_remove_do_not_copy_the_factor():
    cap = 48
    P = np.random.default_rng(8).normal(size=(20, 3)) * 0.2
    state = gp.fit(gp.GPISParams(), jnp.asarray(P[:10]), jnp.zeros(10), capacity=cap)
    x, y = jnp.asarray(P[11]), jnp.asarray(0.0)
    cases = {
        "add": (gp.add, (state, x, y)),
        "remove": (gp.remove, (state, jnp.int32(3))),
        "add_many": (gp.add_many, (state, jnp.asarray(P[12:15]), jnp.zeros(3))),
    }
    for name, (f, args) in cases.items():
        hlo = jax.jit(f, donate_argnums=0).lower(*args).compile().as_text()
        assert factor_copies(hlo, cap) == [], name
        # the module header aliases output 2 (the factor Lt) to parameter 2: in place
        header = hlo.splitlines()[0]
        assert re.search(r"\{2\}: \(2, \{\}, may-alias\)", header), (name, header[:300])
        assert "jaxgpis_" in hlo, name  # the native kernels, not XLA's full-buffer solve


@pytest.mark.skipif(not NATIVE, reason="no native kernels to build")
def test_caches_off_does_not_build_into_the_working_directory(tmp_path):
    """``JAXGPIS_CACHE_DIR=off`` (the suite's setting: no data caches) must not be taken as a
    folder name: the kernels were once built into ``./off`` of the working directory."""
    import os
    import subprocess
    import sys

    code = (
        "import jax.numpy as jnp; from jaxgpis.gpis import triangular as t; "
        "print(t.backend(), float(t.solve_lower(jnp.eye(4), jnp.ones(4), 4)[0]))"
    )
    env = {**os.environ, "JAXGPIS_CACHE_DIR": "off", "JAX_PLATFORMS": "cpu"}
    p = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split() == ["native", "1.0"]
    assert not (tmp_path / "off").exists()


@pytest.mark.skipif(not NATIVE, reason="the XLA fallback solves the whole buffer")
def test_vmapped_donated_add_updates_each_factor_in_place():
    """A batch of states (the explorers' vmap): the add's solve and column write run on the
    (B, cap, cap) factors in place, and each member equals its own unbatched add."""
    cap, B = 40, 3
    P = np.random.default_rng(9).normal(size=(20, 3)) * 0.2
    states = [
        gp.fit(gp.GPISParams(), jnp.asarray(P[:k]), jnp.zeros(k), capacity=cap) for k in (6, 8, 10)
    ]
    S = jax.tree.map(lambda *a: jnp.stack(a), *states)
    X = jnp.asarray(P[12 : 12 + B])
    f = jax.jit(jax.vmap(gp.add), donate_argnums=0)
    hlo = f.lower(S, X, jnp.zeros(B)).compile().as_text()
    copies = [
        line
        for line in hlo.splitlines()
        if (m := _INSTR.search(line))
        and m.group("dims") == f"{B},{cap},{cap}"
        and m.group("op") in ("copy", "transpose")
    ]
    assert copies == []
    out = f(S, X, jnp.zeros(B))
    for b, s in enumerate(states):
        ref = gp.add(s, X[b], 0.0)
        np.testing.assert_allclose(np.asarray(out.Lt[b]), np.asarray(ref.Lt), rtol=0, atol=1e-12)
        assert int(out.n[b]) == int(ref.n)
