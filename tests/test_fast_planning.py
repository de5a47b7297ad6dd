"""The fast planning path against dense references: block variance (solve and explicit inverse),
float32 and landmark (low-rank) variance, planning meshes, vertex-value edge weights, edges.

Small sizes throughout (the default suite's time budget): a sphere of 150 contacts, meshes of
16-20 cells.
"""

import numpy as np
import pytest

import jaxgpis as gp
from jaxgpis import acquisition as A
from jaxgpis import strategies as S
from jaxgpis import surface
from jaxgpis.gpis import blocks
from tests.test_gpis import np_posterior

R = 0.2
BOUNDS = np.array([[-0.32] * 3, [0.32] * 3])


def cap_points(n, seed=0):
    P = np.random.default_rng(seed).normal(size=(n, 3))
    P = R * P / np.linalg.norm(P, axis=1, keepdims=True)
    return P[P[:, 2] > -0.1]  # one cap untouched: a clear variance gradient on the mesh


@pytest.fixture(scope="module")
def data():
    P = cap_points(150)
    return P, np.zeros(len(P))


@pytest.fixture(scope="module")
def state64(data):
    P, y = data
    return gp.fit(gp.GPISParams(), P, y, capacity=256)  # headroom: compact() drops it


@pytest.fixture(scope="module")
def queries():
    rng = np.random.default_rng(3)
    Q = rng.normal(size=(700, 3))
    return (R + rng.uniform(-0.03, 0.03, (700, 1))) * Q / np.linalg.norm(Q, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def var_ref(data, queries):
    P, y = data
    return np_posterior(P, y, queries)[1]


@pytest.mark.parametrize("ratio", [1.5, 1e9], ids=["inverse", "solve"])
def test_variance_exact_matches_dense_reference(state64, queries, var_ref, ratio, monkeypatch):
    monkeypatch.setattr(blocks, "INVERSE_RATIO", ratio)
    s = surface.compact(state64)
    assert s.capacity == 256 or s.capacity < state64.capacity
    # 700 points in blocks of 256: three blocks on the pool, the last one padded
    var = blocks.variance_exact(s, queries, block=256)
    np.testing.assert_allclose(var, var_ref, rtol=1e-8, atol=1e-12)
    # float32 evaluation of the float64 state (what planning meshes use): ranking accuracy
    v32 = surface.evaluate_variance(s, queries, dtype=np.float32)
    assert v32.dtype == np.float64
    np.testing.assert_allclose(v32, var_ref, rtol=0, atol=2e-4 * var_ref.max())


def test_variance_exact_float32_state(state64, queries, var_ref):
    # a float32 state (JAX's default dtype), as the cast a planner makes
    s32 = blocks.cast(surface.compact(state64), np.float32)
    var = blocks.variance_exact(s32, queries.astype(np.float32), block=256)
    assert var.dtype == np.float32
    np.testing.assert_allclose(var, var_ref, rtol=0, atol=2e-4 * var_ref.max())


def test_shrink_and_cast_keep_the_model(state64, queries):
    n = int(state64.n)
    assert 100 < n <= 128
    assert blocks.shrink(state64, 128).capacity == 128
    assert blocks.shrink(state64, 256) is state64  # less than 10 % to save: unchanged
    s = blocks.shrink(gp.ensure_capacity(state64, 1024), 128)
    assert s.capacity == 128 and int(s.n) == n
    Q = queries[:256]
    np.testing.assert_allclose(
        surface.evaluate_mean(s, Q), surface.evaluate_mean(state64, Q), rtol=1e-12
    )
    np.testing.assert_allclose(
        blocks.variance_exact(s, Q, block=256), blocks.variance_exact(state64, Q), rtol=1e-10
    )
    c = blocks.cast(s, np.float32)
    assert c.Lt.dtype == np.float32 and c.params.noise.dtype == np.float32
    assert c.n.dtype == s.n.dtype


@pytest.mark.parametrize("tol", [1e-5, 1e-7])
def test_variance_lowrank_matches_dense_reference(state64, queries, var_ref, tol):
    s = surface.compact(state64)
    var, info = blocks.variance_lowrank(s, queries, tol=tol, fallback=False)
    assert info.method == "lowrank" and 0 < info.rank < len(queries)
    k0 = 1.0 / 0.2  # the IMQ's prior variance 1 / l
    # measured: the error is about the largest residual (tol * k0); allow 10x
    err = np.abs(var - var_ref)
    assert err.max() <= 10 * tol * k0, (err.max(), info)
    # the landmark count grows as the tolerance shrinks: it interpolates, it does not copy
    if tol == 1e-7:
        _, coarse = blocks.variance_lowrank(s, queries, tol=1e-5, fallback=False)
        assert coarse.rank < info.rank


def test_variance_lowrank_evaluates_unresolved_queries_exactly(state64, queries, var_ref):
    # five landmarks cannot resolve the kernel: most queries keep a large residual and are
    # evaluated exactly; the landmarks themselves are exact by construction
    s = surface.compact(state64)
    var, info = blocks.variance_lowrank(s, queries, tol=1e-6, max_rank=5, fallback=False)
    assert info.rank == 5 and info.exact > len(queries) // 2
    np.testing.assert_allclose(var, var_ref, rtol=1e-8, atol=1e-12)


def test_variance_lowrank_falls_back_when_exact_is_cheaper(state64, queries, var_ref):
    var, info = blocks.variance_lowrank(surface.compact(state64), queries[:40], tol=1e-6)
    assert info.method == "exact"
    np.testing.assert_allclose(var, var_ref[:40], rtol=1e-8)


def test_variance_lowrank_bad_tolerance(state64, queries):
    for tol in (0.0, -1.0, float("nan"), 1.5):
        with pytest.raises(gp.GPISError, match="tol"):
            blocks.variance_lowrank(state64, queries[:10], tol=tol)


@pytest.fixture(scope="module")
def meshes(state64):
    exact = gp.extract_mesh(state64, BOUNDS, 20)
    plan = surface.planning_mesh(state64, BOUNDS, 20)
    return exact, plan


def test_planning_mesh_is_the_exact_mesh_within_float32(state64, data, meshes):
    exact, plan = meshes
    assert plan.vertices.dtype == np.float64 and plan.variance.dtype == np.float64
    assert len(plan.vertices) == len(exact.vertices) and np.array_equal(plan.faces, exact.faces)
    np.testing.assert_allclose(plan.vertices, exact.vertices, atol=1e-5)
    np.testing.assert_allclose(plan.normals, exact.normals, atol=1e-4)
    P, y = data
    ref = np_posterior(P, y, exact.vertices)[1]
    np.testing.assert_allclose(exact.variance, ref, rtol=1e-8)
    np.testing.assert_allclose(plan.variance, ref, atol=2e-4 * ref.max())
    # the landmark variance through extract_mesh
    low = gp.extract_mesh(state64, BOUNDS, 20, variance_tol=1e-7)
    np.testing.assert_allclose(low.variance, ref, atol=10 * 1e-7 / 0.2)


def test_vertex_weight_plan_is_equivalent_to_simpson(state64, meshes):
    exact, plan_mesh = meshes
    x0 = np.array([0.0, 0.0, R])
    simpson = S.global_path(state64, x0, exact, midpoints=True)
    fast = S.global_path(state64, x0, plan_mesh)
    assert fast.target == simpson.target and fast.start == simpson.start
    # the fast path costs, in the paper's Simpson weights, within 2 % of the Simpson optimum
    E = S.mesh_edges(exact.faces)
    V = exact.vertices
    a_m = S.acquisition_values(state64, 0.5 * (V[E[:, 0]] + V[E[:, 1]]), A.variance)
    w = S.edge_weights(V, E, exact.variance, a_m)
    W = {(int(i), int(j)): x for (i, j), x in zip(E, w, strict=True)}
    cost = sum(
        W[(min(a, b), max(a, b))]
        for a, b in zip(fast.vertices[:-1], fast.vertices[1:], strict=True)
    )
    assert simpson.cost <= cost <= 1.02 * simpson.cost


def test_mesh_edges_against_a_set_reference(meshes):
    faces = meshes[0].faces
    pairs = ((0, 1), (1, 2), (2, 0))
    ref = sorted({tuple(sorted((int(f[a]), int(f[b])))) for f in faces for a, b in pairs})
    np.testing.assert_array_equal(S.mesh_edges(faces), np.array(ref))
    assert S.mesh_edges(np.zeros((0, 3), np.int64)).shape == (0, 2)


def test_block_map_pads_and_keeps_order():
    calls = []

    def fn(P):
        calls.append(P.shape[0])
        return P[:, 0] * 2.0

    X = np.arange(1300, dtype=np.float64)[:, None]
    out = blocks.block_map(fn, X, block=512, pad_to=256)
    np.testing.assert_array_equal(out, 2.0 * X[:, 0])
    assert sorted(calls) == [512, 512, 512]  # 1300 = 2 x 512 + 276 -> padded to 512
    out = blocks.block_map(fn, X[:700], block=512, pad_to=256)
    assert sorted(calls[3:]) == [256, 512]
    assert blocks.block_map(fn, X[:0], block=512).shape == (0,)
