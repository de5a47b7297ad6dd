"""Acquisition functions and strategies: finite differences, tangency, Dijkstra optimality."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.sparse.csgraph import shortest_path

import jaxgpis as gp
from jaxgpis import acquisition as A
from jaxgpis import strategies as S


@pytest.fixture(scope="module")
def sphere_state():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(80, 3))
    P = 0.2 * P / np.linalg.norm(P, axis=1, keepdims=True)
    P = P[P[:, 2] > -0.05]  # one cap untouched: a clear variance gradient
    return gp.fit(gp.GPISParams(), P, np.zeros(len(P)))


def fd_grad(f, x, h=1e-6):
    x = np.asarray(x, float)
    return np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(len(x))])


@pytest.mark.parametrize(
    "make",
    [
        lambda: A.variance,
        lambda: A.normal_finding([0.0, -1.0, 0.1]),
        lambda: A.penalized(A.variance, A.height_limit(0.05, c=100.0)),
        lambda: A.penalized(
            A.normal_finding([1.0, 0.0, 0.0]), A.box_limit([-1, -1, 0.0], [1, 1, 1])
        ),
    ],
    ids=["variance", "normal_finding", "variance+height", "normal+box"],
)
def test_acquisition_gradients_match_finite_differences(sphere_state, make):
    a = make()
    x = np.array([0.03, -0.12, -0.02])
    g = np.asarray(jax.grad(a, argnums=1)(sphere_state, jnp.asarray(x)))
    fd = fd_grad(lambda z: float(a(sphere_state, jnp.asarray(z))), x)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


def test_height_limit_is_eq32():
    P = A.height_limit(0.56, c=100.0)
    assert float(P(jnp.array([0.0, 0.0, 0.6]))) == 0.0
    assert float(P(jnp.array([0.0, 0.0, 0.5]))) == pytest.approx(-100 * 0.06**2)
    # C^1 at the limit: the one-sided slopes agree (both zero)
    g = jax.grad(P)
    assert float(g(jnp.array([0.0, 0.0, 0.56 - 1e-9]))[2]) == pytest.approx(0.0, abs=1e-6)


def test_normal_finding_range_and_value(sphere_state):
    a = A.normal_finding([0.0, 0.0, 2.0])  # not unit length on purpose
    x = jnp.array([0.0, 0.0, 0.2])
    assert float(a(sphere_state, x)) == pytest.approx(1.0, abs=1e-3)
    assert float(a(sphere_state, -x)) < -0.9
    with pytest.raises(ValueError):
        A.normal_finding([0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    "acq", [A.variance, A.normal_finding([1.0, 0.2, 0.0])], ids=["variance", "normal"]
)
def test_greedy_direction_is_tangent_of_length_alpha_and_ascends(sphere_state, acq):
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.normal(size=3)
        x = jnp.asarray(0.2 * x / np.linalg.norm(x))
        d = S.greedy_direction(sphere_state, x, acq, alpha=0.04)
        n = gp.normal(sphere_state, x)
        assert float(jnp.linalg.norm(d)) == pytest.approx(0.04, rel=1e-6)
        assert abs(float(jnp.dot(d, n))) < 1e-6
        # first order: a(x + t d) - a(x) ~ t grad a . d > 0, and no tangent step does better
        g = jax.grad(acq, argnums=1)(sphere_state, x)
        assert float(jnp.dot(g, d)) > 0
        P = np.eye(3) - np.outer(n, n)
        for _ in range(20):
            e = P @ rng.normal(size=3)
            e = 0.04 * e / np.linalg.norm(e)
            assert float(jnp.dot(g, d)) >= float(jnp.dot(g, e)) - 1e-12
        t = 1e-4
        assert float(acq(sphere_state, x + t * d / 0.04)) > float(acq(sphere_state, x))


def test_greedy_direction_fallback_when_gradient_vanishes():
    # one contact and free points on a line: the variance gradient is parallel to the normal
    X = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]])
    s = gp.fit(gp.GPISParams(), X, np.array([0.0, 1.0, 1.0]))
    x = jnp.zeros(3)
    assert float(jnp.linalg.norm(S.greedy_direction(s, x))) == 0.0
    d = S.greedy_direction(s, x, fallback=jnp.array([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(np.asarray(d), [0.0, 0.04, 0.0], atol=1e-9)


def test_greedy_direction_jit_and_vmap(sphere_state):
    X = jnp.asarray(np.random.default_rng(2).normal(size=(6, 3)) * 0.2)
    f = jax.jit(jax.vmap(lambda x: S.greedy_direction(sphere_state, x)))
    one = np.stack([np.asarray(S.greedy_direction(sphere_state, x)) for x in X])
    np.testing.assert_allclose(np.asarray(f(X)), one, rtol=1e-9, atol=1e-12)


@pytest.fixture(scope="module")
def sphere_mesh(sphere_state):
    return gp.extract_mesh(sphere_state, np.array([[-0.35] * 3, [0.35] * 3]), 20)


@pytest.mark.parametrize("midpoints", [False, True], ids=["vertex-weights", "simpson"])
def test_global_path_is_connected_optimal_and_ends_at_the_argmax(
    sphere_state, sphere_mesh, midpoints
):
    x0 = np.array([0.0, 0.0, 0.2])
    plan = S.global_path(sphere_state, x0, sphere_mesh, midpoints=midpoints)
    V = sphere_mesh.vertices
    assert plan.start == int(np.argmin(np.linalg.norm(V - x0, axis=1)))
    assert plan.target == int(np.argmax(sphere_mesh.variance))
    assert plan.vertices[0] == plan.start and plan.vertices[-1] == plan.target
    edges = {tuple(e) for e in S.mesh_edges(sphere_mesh.faces)}
    for a, b in zip(plan.vertices[:-1], plan.vertices[1:], strict=True):
        assert (min(a, b), max(a, b)) in edges  # consecutive vertices share a mesh edge
    # independent check of the cost: Floyd-Warshall-free reference via scipy's shortest_path on
    # the same weights, and the path's own weight sum
    E = S.mesh_edges(sphere_mesh.faces)
    a_v = sphere_mesh.variance.astype(float)
    if midpoints:
        a_m = S.acquisition_values(sphere_state, 0.5 * (V[E[:, 0]] + V[E[:, 1]]), A.variance)
        w = S.edge_weights(V.astype(float), E, a_v, a_m.astype(float))
    else:
        # independent: the integral of 1/a for a linear along the edge, by a 256-point midpoint rule
        u = (np.arange(256) + 0.5) / 256
        a_lin = a_v[E[:, 0], None] * (1 - u) + a_v[E[:, 1], None] * u
        w = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1) * np.mean(1.0 / a_lin, axis=1)
    W = {(int(i), int(j)): wij for (i, j), wij in zip(E, w, strict=True)}
    own = sum(
        W[(min(a, b), max(a, b))]
        for a, b in zip(plan.vertices[:-1], plan.vertices[1:], strict=True)
    )
    assert plan.cost == pytest.approx(own, rel=1e-9 if midpoints else 1e-4)
    from scipy.sparse import coo_matrix

    G = coo_matrix((w, (E[:, 0], E[:, 1])), shape=(len(V), len(V)))
    ref = shortest_path(G, method="BF", directed=False, indices=plan.start)[plan.target]
    assert plan.cost == pytest.approx(ref, rel=1e-9 if midpoints else 1e-4)
    # no larger than the straight chain of edges (greedy walk towards the target in space)
    chain, cur, seen = 0.0, plan.start, {plan.start}
    nbrs = {}
    for i, j in E:
        nbrs.setdefault(int(i), []).append(int(j))
        nbrs.setdefault(int(j), []).append(int(i))
    while cur != plan.target:
        nxt = min(
            (n for n in nbrs[cur] if n not in seen),
            key=lambda n: np.linalg.norm(V[n] - V[plan.target]),
            default=None,
        )
        if nxt is None:
            break
        chain += W[(min(cur, nxt), max(cur, nxt))]
        seen.add(nxt)
        cur = nxt
    if cur == plan.target:
        assert plan.cost <= chain * (1 + (0 if midpoints else 1e-4)) + 1e-12


def test_edge_weights_are_the_line_integral_of_inverse_acquisition():
    V = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    E = np.array([[0, 1]])
    # a(s) linear from 1 to 3 along the edge: int_0^2 1/(1+s) ds = ln 3
    w = S.edge_weights(V, E, np.array([1.0, 3.0]), np.array([2.0]))
    assert w[0] == pytest.approx(np.log(3.0), rel=2e-2)  # Simpson's rule accuracy
    # from the vertex values alone: exact for a linear a (and |e| / a for a constant one,
    # through the series branch)
    w = S.edge_weights(V, E, np.array([1.0, 3.0]))
    assert w[0] == pytest.approx(np.log(3.0), rel=1e-12)
    w = S.edge_weights(V, E, np.array([2.0, 2.0 * (1 + 1e-6)]))
    assert w[0] == pytest.approx(2.0 * np.log1p(1e-6) / (2.0 * 1e-6), rel=1e-12)


def test_global_path_on_empty_mesh_is_a_clear_error(sphere_state):
    empty = gp.extract_mesh(gp.init(gp.GPISParams(), 4), np.array([[-1] * 3, [1] * 3]), 8)
    with pytest.raises(gp.GPISError, match="empty"):
        S.global_path(sphere_state, np.zeros(3), empty)


def test_truncate_path():
    P = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 1.0, 0]])
    T = S.truncate_path(P, 0.75)
    np.testing.assert_allclose(T[-1], [1.0, 0.5, 0.0])
    assert len(S.truncate_path(P, 0.1, min_length=1.0)) == 2
