"""The distance-valued surface models ("free", "prior_free", "sensed"): the free-space rows the
sensor adds along every contact normal (and the sensed normal's gradient rows), and the models'
posteriors against dense numpy references."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgpis import gpis, priors, shapes
from jaxgpis.sim import ideal
from jaxgpis.sim import kinematic as K
from tests.test_gradient_obs import imq_joint

SPHERE = shapes.Sphere(radius=0.15)
FAST = dict(checkpoint=1.0, mesh_resolution=16, plan_resolution=16, hausdorff_samples=300)


def matern52(A, B, l=0.1):
    r = np.sqrt(((A[:, None] - B[None]) ** 2).sum(-1))
    s = np.sqrt(5) * r / l
    return (1 + s + s**2 / 3) * np.exp(-s)


def multiscale(A, B, l=0.1):
    """Matern-5/2 at l plus a unit-amplitude IMQ at 3 l, written out."""
    r2 = ((A[:, None] - B[None]) ** 2).sum(-1)
    return matern52(A, B, l) + 3 * l / np.sqrt(r2 + (3 * l) ** 2)


def dense_mean(X, y, m_rows, Q, m_Q, l=0.1, noise=0.1, kernel=matern52):
    """Posterior mean m(q) + k(q, X) (K + s^2 I)^-1 (y - m(X)), dense numpy float64."""
    G = kernel(X, X, l) + noise**2 * np.eye(len(X))
    return m_Q + kernel(Q, X, l) @ np.linalg.solve(G, y - m_rows)


def test_model_specs():
    assert K.MODELS[:2] == ("paper", "prior")
    free = K.model_spec("free")
    assert free.free_offsets == (0.02, 0.05, 0.1) and free.distance_labels and not free.prior
    assert K.model_spec("prior_free").prior and K.model_spec("prior_free").start_params == (
        K.model_spec("paper").params
    )
    cfg = K.ExploreConfig(model="free")
    assert cfg.rows_per_contact == 4
    np.testing.assert_allclose(
        [v for _, v in cfg.free_rows], np.tanh(10 * np.array(free.free_offsets))
    )
    assert K.ExploreConfig(model="free", free_offsets=()).rows_per_contact == 1
    assert K.ExploreConfig().free_rows == ()  # the paper's model records no extra rows
    with pytest.raises(ValueError, match="free_offsets"):
        K.ExploreConfig(free_offsets=(0.0,))
    with pytest.raises(ValueError, match="free_slope"):
        K.ExploreConfig(free_slope=float("nan"))


def test_observe_contact_adds_the_free_rows_along_the_true_normal(dtype, tol):
    """One contact on a sphere: the value row and one row per offset at p + d n with label
    tanh(10 d) (n = p / |p|, independent of the SDF code), except where the offset point is not
    free; the posterior equals a dense solve on those rows, in float32 and float64."""
    params = K.model_params("free")
    rows = K.ExploreConfig(model="free").free_rows
    state = gpis.init(params, 64, 3, dtype)
    p = np.array([0.06, -0.08, 0.1])
    p = 0.15 * p / np.linalg.norm(p)
    fn = jax.jit(ideal.observe_contact, static_argnums=(1, 3, 4, 5))
    state = fn(state, SPHERE, jnp.asarray(p, dtype), "none", 5.0, rows)
    assert int(state.n) == 4 and int(state.status) == gpis.Status.OK
    n = p / np.linalg.norm(p)
    X = np.vstack([p] + [p + d * n for d, _ in rows])
    y = np.r_[0.0, np.tanh(10 * np.array([d for d, _ in rows]))]
    rtol, atol = tol
    np.testing.assert_allclose(np.asarray(state.X[:4]), X, rtol=rtol, atol=atol)
    np.testing.assert_allclose(np.asarray(state.y[:4]), y, rtol=rtol, atol=atol)
    Q = np.array([[0.0, 0.0, 0.0], [0.1, -0.1, 0.12], [0.3, 0.0, 0.0]])
    ref = dense_mean(X, y, np.ones(4), Q, np.ones(3))
    got = np.asarray(jax.vmap(gpis.mean, (None, 0))(state, jnp.asarray(Q, dtype)))
    np.testing.assert_allclose(got, ref, rtol=10 * rtol, atol=10 * atol)
    # a contact inside a concavity whose normal points at another part of the object: the
    # offset that would be inside the other part is not recorded (torus: hole side)
    torus = shapes.Torus(major_radius=0.2, minor_radius=0.07)
    q = np.array([0.13, 0.0, 0.0])  # innermost point, normal towards the axis
    s = fn(
        gpis.init(params, 64, 3, dtype), torus, jnp.asarray(q, dtype), "none", 5.0, ((0.3, 0.9),)
    )
    assert int(s.n) == 1  # 0.3 m towards the axis ends inside the far side of the ring


@pytest.fixture(scope="module")
def free_run():
    return K.explore(SPHERE, "greedy", budget=0.25, key=0, model="free", **FAST)


def test_free_model_explores_and_matches_a_dense_reference(free_run):
    """A whole run with the "free" model: every contact row is followed by its free rows on
    the true normal, the approach rows are labelled by the distance to the first contact, and
    the final posterior is the dense solve of the state's rows."""
    res = free_run
    st = res.state
    n = int(st.n)
    X = np.asarray(st.X[:n])
    y = np.asarray(st.y[:n])
    assert res.status == "ok" and n > 60
    contact_rows = np.flatnonzero(y == 0)
    first = contact_rows[0]
    # approach rows: free, labelled tanh(10 t) by the ray distance t to the first contact
    t = np.linalg.norm(X[:first] - X[first], axis=1)
    np.testing.assert_allclose(y[:first], np.tanh(10 * t), rtol=1e-12)
    for i in contact_rows:
        nrm = X[i] / np.linalg.norm(X[i])
        for k, d in enumerate((0.02, 0.05, 0.1)):
            np.testing.assert_allclose(X[i + 1 + k], X[i] + d * nrm, atol=1e-9)
            assert y[i + 1 + k] == pytest.approx(np.tanh(10 * d), rel=1e-12)
    assert len(contact_rows) * 4 + first == n
    Q = np.array([[0.0, 0.0, 0.0], [0.1, 0.05, -0.1], [-0.2, 0.1, 0.0], [0.16, 0.0, 0.02]])
    ref = dense_mean(X, y, np.ones(n), Q, np.ones(len(Q)))
    got = np.asarray(jax.vmap(gpis.mean, (None, 0))(st, jnp.asarray(Q)))
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-9)


def test_multiscale_model_with_a_prior_is_prior_plus_a_dense_residual_solve(free_run, dtype, tol):
    """The recommended model after its switch: the rows of a run (contacts, free rows with
    distance labels) in the two-scale kernel on a superquadric prior mean (set with one
    forward solve), against a dense numpy solve with the kernel written out, in float32 and
    float64."""
    n = int(free_run.state.n)
    X = np.asarray(free_run.state.X[:n])
    y = np.asarray(free_run.state.y[:n])
    spec = K.model_spec("multiscale")
    assert spec.params.kernel == "multiscale"
    prior = priors.constant_prior(1.0, dtype)._replace(
        center=jnp.asarray([0.01, 0.0, -0.02], dtype),
        axes=jnp.asarray([0.15, 0.14, 0.16], dtype),
        eps=jnp.asarray([0.8, 0.9], dtype),
        weight=jnp.ones((), dtype),
    )
    st = gpis.fit(spec.params, jnp.asarray(X, dtype), jnp.asarray(y, dtype), 512)
    st = gpis.set_prior(st, prior)
    m = lambda P: np.asarray(priors.prior_mean_batch(prior, jnp.asarray(P, dtype)), float)  # noqa: E731
    Q = np.array([[0.0, 0.0, 0.0], [0.1, 0.05, -0.1], [-0.2, 0.1, 0.0], [0.16, 0.0, 0.02]])
    ref = dense_mean(X, y, m(X), Q, m(Q), kernel=multiscale)
    got = np.asarray(jax.vmap(gpis.mean, (None, 0))(st, jnp.asarray(Q, dtype)))
    rtol, atol = tol
    np.testing.assert_allclose(got, ref, rtol=50 * rtol, atol=50 * atol)


def test_a_prior_is_used_only_where_it_explains_the_data():
    """The recommended model's acceptance rule: a superquadric whose cost per contact is
    small and that leaves the free space free is used; one that fills free space (a torus's
    hole, a bowl's cavity) or fits the contacts badly is not."""
    spec = K.model_spec("multiscale")
    ball = priors.constant_prior(1.0)._replace(
        axes=jnp.full(3, 0.1), weight=jnp.asarray(1.0), cost=jnp.asarray(1e-6)
    )
    rng = np.random.default_rng(0)
    u = rng.normal(size=(200, 3))
    outside = (0.1 + rng.uniform(0.01, 0.1, (200, 1))) * u / np.linalg.norm(u, axis=1)[:, None]
    assert spec.free_inside(ball, outside) == 0.0 and spec.accepts(ball, outside)
    hole = np.vstack([outside, 0.05 * u[:10] / np.linalg.norm(u[:10], axis=1)[:, None]])
    assert spec.free_inside(ball, hole) == pytest.approx(10 / 210)
    assert not spec.accepts(ball, hole)
    assert not spec.accepts(ball._replace(cost=jnp.asarray(1e-3)), outside)
    assert not spec.accepts(ball._replace(weight=jnp.asarray(0.0)), outside)
    # "prior" refuses a shape that fills free space but not a poor fit; it keeps its last
    # accepted prior when a re-fit is refused (multiscale puts back the constant mean)
    prior = K.model_spec("prior")
    assert prior.accepts(ball._replace(cost=jnp.asarray(1.0)), outside)
    assert not prior.accepts(ball, hole)
    assert prior.keep_prior_on_reject and not spec.keep_prior_on_reject
    # "prior_free" accepts any successful fit
    assert K.model_spec("prior_free").accepts(ball._replace(cost=jnp.asarray(1.0)), hole)


@pytest.mark.slow
def test_prior_free_model_is_prior_plus_a_dense_residual_solve():
    """ "prior_free" in closed loop: after the first superquadric fit the state is the residual
    GP of its rows (same rows and distance labels as "free") on the fitted prior mean."""
    res = K.explore(
        SPHERE,
        "greedy",
        budget=0.3,
        key=0,
        model="prior_free",
        prior_min_contacts=20,
        prior_refit_distance=0.1,
        **FAST,
    )
    st = res.state
    assert st.prior is not None and float(st.prior.weight) == 1.0
    assert st.params.kernel == "matern52"
    n = int(st.n)
    X = np.asarray(st.X[:n])
    y = np.asarray(st.y[:n])
    m = lambda P: np.asarray(priors.prior_mean_batch(st.prior, jnp.asarray(P)))  # noqa: E731
    Q = np.array([[0.0, 0.0, 0.0], [0.1, 0.05, -0.1], [-0.2, 0.1, 0.0], [0.16, 0.0, 0.02]])
    ref = dense_mean(X, y, m(X), Q, m(Q))
    got = np.asarray(jax.vmap(gpis.mean, (None, 0))(st, jnp.asarray(Q)))
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-9)


def matern52_joint(A, CA, B, CB, l=0.1):
    """Covariances of the rows ``(a f(x) + v . grad f(x))`` for a Matern-5/2 GP, written out:
    with d = x - x', s = sqrt(5) |d| / l,
    cov(f, f) = (1 + s + s^2/3) e^-s, cov(f(x), d_j f(x')) = 5/(3 l^2) (1 + s) e^-s d_j,
    cov(d_i f(x), d_j f(x')) = 5/(3 l^2) e^-s ((1 + s) delta_ij - 5 d_i d_j / l^2)."""
    D = A[:, None] - B[None]
    r = np.sqrt((D**2).sum(-1))
    s = np.sqrt(5) * r / l
    e = np.exp(-s)
    k = (1 + s + s**2 / 3) * e
    c = 5 / (3 * l**2)
    kfg = c * (1 + s)[..., None] * e[..., None] * D  # cov(f(x), grad f(x'))
    kgg = (
        c
        * e[..., None, None]
        * ((1 + s)[..., None, None] * np.eye(3) - 5 * D[..., :, None] * D[..., None, :] / l**2)
    )
    a, v, b, w = CA[:, 0], CA[:, 1:], CB[:, 0], CB[:, 1:]
    return (
        a[:, None] * b[None] * k
        + a[:, None] * np.einsum("pqj,qj->pq", kfg, w)  # f(x) with grad f(x')
        - np.einsum("pqi,pi->pq", kfg, v) * b[None]  # grad f(x) with f(x'): sign of d flips
        + np.einsum("pi,pqij,qj->pq", v, kgg, w)
    )


def test_sensed_model_records_normals_and_the_shaft_and_matches_a_dense_reference():
    """The "sensed" model: its config senses the full normal (gradient 10 n, 3 rows) unless a
    mode is asked for, 9 rows per contact; a run's rows are, per contact, the value row, the
    true normal times 10 and free points 2-20 cm out along it labelled tanh(10 d). Before the
    switch the posterior mean is the paper's IMQ GP on those rows (gradient noise 1), after it
    the Matern-5/2 one: both against dense joint (value + gradient) solves written out."""
    cfg = K.ExploreConfig(model="sensed")
    assert (cfg.normals, cfg.normal_magnitude, cfg.rows_per_contact) == ("gradient", 10.0, 9)
    assert K.ExploreConfig(model="sensed", normals="tangent").normals == "tangent"
    assert K.ExploreConfig(model="free").normals == "none"  # the others keep the paper's
    spec = K.model_spec("sensed")
    assert spec.switch_without_prior and not spec.keep_prior_on_reject
    res = K.explore(SPHERE, "greedy", budget=0.15, key=0, model="sensed", **FAST)
    st = res.state
    n = int(st.n)
    X, y, C = (np.asarray(a[:n], float) for a in (st.X, st.y, st.coef))
    assert res.status == "ok"
    assert st.prior is None and st.params.kernel == "imq"  # 15 cm: before the first prior fit
    value = (C[:, 0] == 1) & np.all(C[:, 1:] == 0, axis=1)
    contacts = np.flatnonzero(value & (y == 0))
    assert len(contacts) > 5
    offs = (0.02, 0.05, 0.1, 0.15, 0.2)
    for i in contacts:
        nrm = X[i] / np.linalg.norm(X[i])  # the sphere's normal, not the SDF code's
        np.testing.assert_allclose(C[i + 1 : i + 4, 1:], np.eye(3))
        np.testing.assert_allclose(X[i + 1 : i + 4], np.repeat(X[i][None], 3, 0))
        np.testing.assert_allclose(y[i + 1 : i + 4], 10 * nrm, atol=1e-9)
        for k, d in enumerate(offs):
            np.testing.assert_allclose(X[i + 4 + k], X[i] + d * nrm, atol=1e-9)
            assert y[i + 4 + k] == pytest.approx(np.tanh(10 * d), rel=1e-12)
    assert n == contacts[0] + 9 * len(contacts)
    Q = np.array([[0.0, 0.0, 0.0], [0.1, 0.05, -0.1], [-0.2, 0.1, 0.0], [0.16, 0.0, 0.02]])
    CQ = np.tile([1.0, 0, 0, 0], (len(Q), 1))
    m = C[:, 0] * 1.0  # the constant prior mean 1 enters the value rows only
    # before the switch: the paper's IMQ (l = 0.2, sigma_n = 0.3), gradient noise 1
    K_imq = np.array(
        [[C[a] @ imq_joint(X[a], X[b], 0.2) @ C[b] for b in range(n)] for a in range(n)]
    )
    G = K_imq + np.diag(np.where(value, 0.3**2, 1.0))
    kq = np.array([[imq_joint(q, X[b], 0.2)[0] @ C[b] for b in range(n)] for q in Q])
    ref = 1.0 + kq @ np.linalg.solve(G, y - m)
    got = np.asarray(jax.vmap(gpis.mean, (None, 0))(st, jnp.asarray(Q)))
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-9)
    # after it: the same rows refactorised in the Matern-5/2 GP (l = 0.1, sigma_n = 0.1)
    after = gpis.fit(spec.params, jnp.asarray(X), jnp.asarray(y), 512, coef=jnp.asarray(C))
    G = matern52_joint(X, C, X, C) + np.diag(np.where(value, 0.1**2, 1.0))
    ref = 1.0 + matern52_joint(Q, CQ, X, C) @ np.linalg.solve(G, y - m)
    got = np.asarray(jax.vmap(gpis.mean, (None, 0))(after, jnp.asarray(Q)))
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-9)


def imq(A, B, l=0.2):
    """The paper's IMQ kernel (eq. 7), written out."""
    return 1.0 / np.sqrt(((A[:, None] - B[None]) ** 2).sum(-1) + l**2)


def test_free_inside_estimate_is_the_fraction_of_free_points_the_dense_mean_puts_inside():
    """``Run.free_inside_estimate``: the fraction of free-space points at which the current
    posterior mean is below 0, against a dense numpy posterior of the paper's GP."""
    cfg = K.ExploreConfig(model="prior")
    run = K.Run(SPHERE, "global", gpis.GPISParams(), cfg, 0.5, 0, False)
    rng = np.random.default_rng(1)
    u = rng.normal(size=(60, 3))
    X = 0.15 * u / np.linalg.norm(u, axis=1)[:, None]  # contacts on the sphere
    run.state = gpis.fit(gpis.GPISParams(), X, np.zeros(len(X)), run.capacity)
    F = rng.uniform(-0.3, 0.3, (500, 3))  # inside and outside the sphere
    mu = dense_mean(X, np.zeros(len(X)), 1.0, F, 1.0, l=0.2, noise=0.3, kernel=imq)
    assert 0.05 < np.mean(mu < 0) < 0.95  # both kinds, and no point on the fence
    assert np.min(np.abs(mu)) > 1e-6
    assert run.free_inside_estimate(F) == pytest.approx(np.mean(mu < 0), abs=1e-12)
    assert run.free_inside_estimate(np.zeros((0, 3))) == 0.0


@pytest.mark.parametrize("inside", [0.5, 0.01])
def test_prior_model_switches_at_a_refused_fit_only_when_its_start_gp_contradicts_the_free_space(
    monkeypatch, inside
):
    """``ModelSpec.switch_when_contradicted``: a model leaves its start GP at a refused first
    fit when more than that fraction of the free space the sensor has seen lies inside the
    start GP's own estimate (the bowl: the paper IMQ's tails fill the workspace); otherwise it
    waits for an accepted fit. Off (1) in every named model (measured, not adopted)."""
    assert all(K.model_spec(m).switch_when_contradicted == 1.0 for m in K.MODELS)
    spec = dataclasses.replace(K.model_spec("prior"), switch_when_contradicted=0.05)
    monkeypatch.setattr(K.ExploreConfig, "spec", property(lambda self: spec))
    cfg = K.ExploreConfig(model="prior")
    run = K.Run(SPHERE, "global", spec.start_params, cfg, 0.5, 0, False)
    rng = np.random.default_rng(2)
    u = rng.normal(size=(cfg.prior_min_contacts + 10, 3))
    X = 0.15 * u / np.linalg.norm(u, axis=1)[:, None]
    run.state = gpis.fit(spec.start_params, X, np.zeros(len(X)), run.capacity)
    run.path = [*X, np.array([0.0, 0.0, 0.4])]
    run.contact = [True] * len(X) + [False]
    monkeypatch.setattr(K.ModelSpec, "accepts", lambda self, prior, free: False)  # refused
    seen = []

    def fraction(self, free):
        seen.append(len(free))
        return inside

    monkeypatch.setattr(K.Run, "free_inside_estimate", fraction)
    run.refit_prior(0.0)
    assert seen and seen[0] >= 1  # it was asked, with the seen free space
    if inside > spec.switch_when_contradicted:
        assert run.switched and run.state.params.kernel == "matern52"
        assert run.state.prior is None  # the refused shape is not used: the constant mean
        np.testing.assert_array_equal(np.asarray(run.state.X[: len(X)]), X)
    else:
        assert not run.switched and run.state.params.kernel == "imq"
