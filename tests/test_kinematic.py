"""The idealised sliding simulator: claims of the paper's Fig. 3e as assertions, and edge cases."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgpis import shapes
from jaxgpis.sim import kinematic as K

BOX = shapes.Box()
FAST = dict(checkpoint=1.0, mesh_resolution=24, plan_resolution=24, hausdorff_samples=2000)


def start_direction(seed):
    """A random start direction towards the object from above the horizon (the seed's)."""
    rng = np.random.default_rng(seed)
    phi = rng.uniform(0, 2 * np.pi)
    return (-np.cos(phi), -np.sin(phi), -rng.uniform(0.1, 0.5))


@pytest.fixture(scope="module")
def runs():
    out = {}
    for seed in (0, 1, 2):
        d = start_direction(seed)
        for strat in ("greedy", "global", "random_probe"):
            out[strat, seed] = K.explore(
                BOX, strat, budget=1.0, key=seed, start_direction=d, **FAST
            )
    return out


def test_sliding_beats_random_touch_probing_in_uncertainty(runs):
    """Fig. 3e: at equal travel, greedy and global end with a lower uncertainty measure."""
    for seed in (0, 1, 2):
        u_rand = runs["random_probe", seed].at(1.0)
        assert runs["greedy", seed].at(1.0) < u_rand, seed
        assert runs["global", seed].at(1.0) < u_rand, seed


def test_histories_are_consistent(runs):
    for (strat, seed), r in runs.items():
        assert r.status == "ok"
        assert r.travel[0] == 0.0 and r.travel[-1] >= 1.0 - 1e-6
        assert np.all(np.diff(r.travel) > 0) and np.all(np.diff(r.n_points) >= 0)
        assert np.all(np.isfinite(r.uncertainty)) and np.all(np.isfinite(r.hausdorff))
        assert len(r.travel) == len(r.n_points) == len(r.uncertainty) == len(r.hausdorff)
        # the uncertainty measure falls with exploration
        assert r.uncertainty[-1] < r.uncertainty[0], (strat, seed)


def test_sliding_path_stays_on_the_true_surface_and_travel_adds_up(runs):
    r = runs["greedy", 0]
    contacts = r.path[r.in_contact]
    assert len(contacts) == len(r.path) - np.sum(~r.in_contact) > 90
    sd = np.abs(np.asarray(BOX.sdf_batch(contacts)))
    assert sd.max() < 1e-6
    seg = np.linalg.norm(np.diff(contacts, axis=0), axis=1)
    # one sample per `spacing` metres of sliding (steps may shorten at edges, never lengthen)
    assert seg.max() <= 1.5 * 0.01 + 1e-9
    # the tangent step plus the normal correction back onto the surface: slightly longer chords
    assert np.median(seg) == pytest.approx(0.01, rel=0.15)
    assert r.travel[-1] == pytest.approx(seg.sum() + 0.0, rel=0.05)


def test_probing_is_charged_lift_off_and_touch_down(runs):
    r = runs["random_probe", 0]
    T = r.touches
    assert len(T) >= 2
    straight = np.linalg.norm(np.diff(T, axis=0), axis=1).sum()
    # travel at the last checkpoint = straight hops + 0.2 m per touch (the first hop from the
    # contact point of the approach is included)
    assert r.travel[-1] >= straight + 0.2 * len(T) - 1e-9
    assert (
        r.travel[-1]
        <= straight + 0.2 * len(T) + np.linalg.norm(BOX.bounds()[1] - BOX.bounds()[0]) + 1e-9
    )


def test_no_contact_is_a_clear_result_not_an_exception():
    far = shapes.Sphere(radius=0.1, position=(0.0, 0.0, 0.0))
    r = K.explore(
        far,
        "greedy",
        budget=0.5,
        start_direction=(-1.0, 0.0, 0.0),
        start_offset=(0.0, 0.5, 0.0),
        **FAST,
    )
    assert r.status == "no_contact"
    assert "no contact" in r.message
    assert len(r.travel) == 0 and int(r.state.n) > 0  # the free-space points were recorded
    assert np.all(np.isfinite(np.asarray(r.state.X)))


def test_bad_arguments():
    with pytest.raises(ValueError, match="strategy"):
        K.explore(BOX, "zigzag")
    with pytest.raises(ValueError, match="budget"):
        K.explore(BOX, budget=-1.0)


def test_slide_step_wraps_around_a_convex_edge():
    """At the box's top edge the ideal step must go over the edge, not stick to it."""
    import jaxgpis as gp

    X = np.array([[0.25, 0.0, z] for z in np.linspace(0.0, 0.12, 7)] + [[0.35, 0.0, 0.1]])
    y = np.r_[np.zeros(7), 1.0]
    s = gp.fit(gp.GPISParams(), X, y)
    p = jnp.array([0.25, 0.0, 0.125])
    d = jnp.array([-0.3, 0.0, 0.95])
    d = d / jnp.linalg.norm(d)
    q = np.asarray(K.slide_step(BOX, s, p, d, 0.01))
    assert abs(float(BOX.sdf(jnp.asarray(q)))) < 1e-6
    assert q[0] < 0.25 - 1e-3 and q[2] == pytest.approx(0.125, abs=1e-6)  # on the top face now


def test_slide_step_is_not_pinned_by_a_wrong_gp_normal():
    """Regression (global on the banana x2.5 stalled at 0.64 m): where the GP's normal is far
    from the true one, a step along the GP tangent points out of the true surface and its
    projection lands back where it started. The step is then taken in the sensed tangent
    plane: the probe moves a full step along the true surface."""
    import jaxgpis as gp

    sphere = shapes.Sphere(radius=0.1)
    # a GP of the plane z = 0 (normal +z) at a point where the sphere's normal is +x
    g = np.linspace(-0.03, 0.03, 4)
    X = np.array([[0.1 + a, b, 0.0] for a in g for b in g] + [[0.1, 0.0, 0.05]])
    y = np.r_[np.zeros(16), 1.0]
    s = gp.fit(gp.GPISParams(), X, y)
    n_gp = np.asarray(gp.normal(s, jnp.array([0.1, 0.0, 0.0])))
    assert n_gp[2] > 0.99  # the GP's normal really is wrong there
    p = jnp.array([0.1, 0.0, 0.0])
    d = jnp.array([1.0, 0.3, 0.0]) / np.hypot(1.0, 0.3)  # in the GP tangent plane
    step = 0.01
    q = np.asarray(K.slide_step(sphere, s, p, d, step))
    assert abs(np.linalg.norm(q) - 0.1) < 1e-6  # on the true surface
    # the old step: the closest point of p + step d on the sphere, 2.9 mm away (pinned)
    old = np.asarray(p + step * d)
    old = 0.1 * old / np.linalg.norm(old)
    assert np.linalg.norm(old - np.asarray(p)) < 0.5 * step
    moved = np.linalg.norm(q - np.asarray(p))
    assert 0.8 * step < moved < 1.2 * step, moved
    assert q[1] > 0.8 * step  # along the sensed tangent (+y), not along the true normal
    # without the retry (what a plan gets unless the one before it went nowhere) it stays
    pinned = np.asarray(K.slide_step(sphere, s, p, d, step, retry=False))
    assert np.linalg.norm(pinned - np.asarray(p)) < 0.5 * step


def test_normal_observations_in_the_simulator():
    """normals="tangent": 3 GP rows per contact, and the GP normal at the contacts follows the
    true normal there."""
    sphere = shapes.Sphere(radius=0.15)
    kw = dict(FAST, checkpoint=0.5, hausdorff_samples=500)
    with_n = K.explore(sphere, "greedy", budget=0.5, key=0, normals="tangent", **kw)
    assert with_n.state.has_gradients
    n = int(with_n.state.n)
    coef = np.asarray(with_n.state.coef[:n])
    values = coef[:, 0] != 0
    contacts = values & (np.asarray(with_n.state.y[:n]) == 0)
    assert (~values).sum() == 2 * contacts.sum() > 20
    X = np.asarray(with_n.state.X[:n])[contacts]
    true = X / np.linalg.norm(X, axis=1, keepdims=True)
    from jaxgpis import metrics

    err = metrics.normal_error(with_n.state, X, true)
    assert err < 5.0, err
    assert np.isfinite(with_n.normal_error).all() and len(with_n.normal_error) == len(with_n.travel)
    with pytest.raises(ValueError, match="normals"):
        K.ExploreConfig(normals="magic")


@pytest.mark.parametrize("strategy", ["greedy", "greedy_global", "global"])
def test_a_probe_that_cannot_move_stalls_instead_of_spinning(monkeypatch, strategy):
    """Regression: greedy normal finding on the bowl's lip once looped forever (no travel, the
    global re-plan leading nowhere). Every slide is made to go nowhere here."""
    calls = {"n": 0}

    def nowhere(run, plan, slide, until):
        calls["n"] += 1
        assert calls["n"] < 50, "explore keeps retrying a probe that cannot move"
        return slide

    monkeypatch.setattr(K.Run, "slide", nowhere)
    res = K.explore(shapes.Sphere(radius=0.15), strategy, budget=0.5, key=0, **FAST)
    assert res.status == "stalled"
    assert res.travel[-1] == 0.0 and np.isfinite(res.uncertainty).all()


@pytest.mark.parametrize("strategy", K.STRATEGIES)
def test_metrics_never_steer(strategy):
    """The metric checkpoints observe a run: every 0.1 m or every 0.5 m, the same path and the
    same final state (re-planning has its own settings)."""
    kw = dict(FAST, hausdorff_samples=300, mesh_resolution=16, plan_resolution=20)
    kw.pop("checkpoint")
    a = K.explore(BOX, strategy, budget=0.6, key=1, checkpoint=0.1, **kw)
    b = K.explore(BOX, strategy, budget=0.6, key=1, checkpoint=0.5, **kw)
    assert a.status == b.status
    if "probe" not in strategy:  # touches hop >= 0.2 m: both spacings record after each touch
        assert len(a.travel) > len(b.travel)  # really observed at different places
    np.testing.assert_array_equal(a.path, b.path)
    np.testing.assert_array_equal(a.in_contact, b.in_contact)
    n = int(a.state.n)
    assert n == int(b.state.n) and n > 30
    np.testing.assert_array_equal(np.asarray(a.state.X[:n]), np.asarray(b.state.X[:n]))
    np.testing.assert_array_equal(np.asarray(a.state.y[:n]), np.asarray(b.state.y[:n]))
    assert a.travel[-1] == b.travel[-1]


def test_greedy_run_is_explore_greedy_as_a_pure_function():
    """greedy_run reproduces explore("greedy") (same world, same steps) and is vmappable over
    its numeric settings: a batch equals the runs one by one."""
    d = (-1.0, 0.2, -0.3)
    ref = K.explore(BOX, "greedy", budget=0.3, start_direction=d, **FAST)
    run = K.greedy_run(BOX, start_direction=d, budget=0.3)
    assert bool(run.contact) and not bool(run.stalled)
    n = int(run.state.n)
    assert n == int(ref.state.n)
    tol = 1e-5 if run.state.dtype == np.float32 else 1e-9
    np.testing.assert_allclose(np.asarray(run.state.X[:n]), np.asarray(ref.state.X[:n]), atol=tol)
    np.testing.assert_allclose(float(run.travel), ref.travel[-1], rtol=1e-6)

    import jax

    import jaxgpis as gp

    ls = jnp.array([0.15, 0.25])
    alphas = jnp.array([0.03, 0.05])
    batch = jax.vmap(
        lambda l, a: K.greedy_run(BOX, gp.GPISParams(length_scale=l), d, budget=0.2, alpha=a)
    )(ls, alphas)
    assert batch.travel.shape == (2,) and batch.state.X.shape[0] == 2
    for i in range(2):
        one = K.greedy_run(
            BOX, gp.GPISParams(length_scale=float(ls[i])), d, budget=0.2, alpha=float(alphas[i])
        )
        k = int(one.n_path)
        assert int(batch.n_path[i]) == k > 10
        np.testing.assert_allclose(
            np.asarray(batch.path[i, :k]), np.asarray(one.path[:k]), atol=tol
        )
    # different length scales really give different paths
    assert not np.allclose(np.asarray(batch.path[0, :10]), np.asarray(batch.path[1, :10]))
    with pytest.raises(ValueError, match="capacity"):
        jax.vmap(lambda b: K.greedy_run(BOX, budget=b))(jnp.array([0.1, 0.2]))


def test_explore_defaults_to_the_recommended_configuration(monkeypatch):
    """explore(shape) runs the configuration the shape benchmark recommends; naming a strategy
    keeps the config's model (the paper's by default), so the paper's configuration is one
    argument away; a model named explicitly wins."""
    seen = []

    def record(run, rec, policy, p):
        seen.append((getattr(policy, "name", None), run.cfg.model))
        return "ok"

    monkeypatch.setattr(K, "drive", record)
    sphere = shapes.Sphere(radius=0.15)
    K.explore(sphere, budget=0.1, key=0, **FAST)
    K.explore(sphere, "greedy", budget=0.1, key=0, **FAST)
    K.explore(sphere, budget=0.1, key=0, model="paper", **FAST)
    K.explore(sphere, budget=0.1, key=0, config=K.ExploreConfig(**FAST))
    rec_s, rec_m = K.RECOMMENDED_STRATEGY, K.RECOMMENDED_MODEL
    assert seen == [(rec_s, rec_m), ("greedy", "paper"), (rec_s, "paper"), (rec_s, "paper")]
    assert rec_m != "paper" and rec_s in K.STRATEGIES and rec_m in K.MODELS


def test_a_plan_after_one_that_went_nowhere_retakes_pinned_steps(monkeypatch):
    """The sensed-tangent retry of ideal.slide_step is on only for a plan that follows one
    that went nowhere (a blocked step otherwise ends its plan, which then re-plans)."""
    seen = []

    def nowhere(slide, until, *args, **kw):
        seen.append(bool(kw["retry"]))
        return slide, jnp.zeros((kw["max_steps"] + 1, 3)), jnp.int32(0)

    monkeypatch.setattr(K.ideal, "greedy_slide", nowhere)
    monkeypatch.setattr(K.ideal, "path_slide", nowhere)
    res = K.explore(shapes.Sphere(radius=0.15), "greedy", budget=0.5, key=0, **FAST)
    assert res.status == "stalled"
    assert len(seen) >= 2 and seen[0] is False and all(seen[1:])


@pytest.mark.parametrize("kind", ["greedy", "path"])
def test_a_slide_in_chunks_is_the_slide_in_one_call(kind):
    """explore runs long plans as chunks of SLIDE_CHUNK iterations (one compilation for every
    plan length): the carry continues exactly, so three calls with limit=20 take the same
    steps, samples and GP rows as one call of 60 iterations."""
    import jaxgpis as gp
    from jaxgpis.sim import ideal

    sphere = shapes.Sphere(radius=0.15)
    state = gp.init(gp.GPISParams(), 256, 3)  # the paper's kernel
    p0 = jnp.array([0.15, 0.0, 0.0])
    for a in (0.0, 0.1, 0.2):  # a short touched arc: the variance gradient is not zero at p0
        state = gp.add(state, 0.15 * jnp.array([np.cos(a), 0.0, np.sin(a)]), 0.0)
    state = gp.add(state, jnp.array([0.3, 0.0, 0.0]), 1.0)
    kw = dict(shape=sphere, max_steps=64)
    until, spacing = jnp.asarray(10.0), jnp.asarray(0.01)
    wp = jnp.array([[0.0, 0.15, 0.0], [-0.15, 0.0, 0.0], [0.0, -0.15, 0.0], [0.0, 0.0, 0.15]])

    def call(slide, limit):
        if kind == "greedy":
            return ideal.greedy_slide(slide, until, jnp.asarray(0.05), spacing, limit=limit, **kw)
        return ideal.path_slide(slide, wp, jnp.int32(4), until, spacing, limit=limit, **kw)

    one, path1, c1 = call(ideal.Slide.start(state, p0), jnp.int32(60))
    slide, parts = ideal.Slide.start(state, p0), []
    for _ in range(3):
        slide, buf, c = call(slide, jnp.int32(20))
        parts.append(np.asarray(buf[: int(c)]))
    chunked = np.concatenate(parts)
    assert int(c1) > 40  # it slid: most of the 60 iterations took a sample
    np.testing.assert_array_equal(chunked, np.asarray(path1[: int(c1)]))
    n = int(one.state.n)
    assert n == int(slide.state.n) == int(c1) + 4
    for a, b in ((slide.state.Lt, one.state.Lt), (slide.state.w, one.state.w)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(slide.travel) == float(one.travel) and int(slide.waypoint) == int(one.waypoint)


@pytest.mark.parametrize("motion", ["circling", "approaching"])
def test_path_slide_skips_a_waypoint_it_circles(monkeypatch, motion):
    """A waypoint the steps circle -- each step moves the probe, none brings it closer (the
    banana run that stepped between two points 1 cm apart for 7 of its 8 m) -- is skipped after
    ``STALE_LIMIT`` steps and counted in ``skipped``; one the steps approach is reached. The
    sliding step is replaced by a scripted one (the logic under test is the waypoint rule)."""
    import jaxgpis as gp
    from jaxgpis.sim import ideal

    plane = shapes.Box(size=(2.0, 2.0, 0.2), position=(0.0, 0.0, -0.1))  # its top is z = 0
    state = gp.init(gp.GPISParams(), 64, 3)
    for x in (-0.1, 0.0, 0.1):
        for y in (-0.1, 0.0, 0.1):
            state = gp.add(state, jnp.array([x, y, 0.0]), 0.0)
    state = gp.add(state, jnp.array([0.0, 0.0, 0.2]), 1.0)  # the GP's normal is +z
    spacing, w = 0.01, jnp.array([0.005, 0.2, 0.0])
    a, b = jnp.zeros(3), jnp.array([0.01, 0.0, 0.0])  # equally far from w, 1 cm apart

    def scripted(shape, st, p, d, step, retry=True):
        if motion == "circling":  # A -> B -> A ...: every step moves 1 cm
            return jnp.where(jnp.linalg.norm(p - a) < 1e-9, b, a)
        return p + 0.6 * step * (w - p) / jnp.linalg.norm(w - p)  # 6 mm closer per step

    monkeypatch.setattr(ideal, "slide_step", scripted)
    run = ideal.path_slide.__wrapped__  # traced afresh: the scripted step is used
    slide, path, count = run(
        ideal.Slide.start(state, a),
        w[None],
        jnp.int32(1),
        jnp.asarray(10.0),
        jnp.asarray(spacing),
        shape=plane,
        max_steps=64,
    )
    assert int(slide.waypoint) == 1  # the path is done either way (the old rule: never)
    if motion == "circling":
        assert int(slide.skipped) == 1 and int(count) == ideal.STALE_LIMIT
        np.testing.assert_allclose(float(slide.travel), ideal.STALE_LIMIT * spacing, rtol=1e-6)
    else:
        assert int(slide.skipped) == 0
        assert float(jnp.linalg.norm(slide.p - w)) < 2 * spacing and int(count) > 25


def test_path_slide_counts_the_waypoints_it_skips_as_blocked():
    """``Slide.skipped`` counts waypoints skipped because the step towards them could not move
    the probe (what ``global_touch`` reads as a path it could not follow): a GP that believes
    the sphere's side is the plane y = 0 puts the first waypoint, straight out of the sphere,
    in its tangent plane; every step towards it leaves the sphere and projects back onto the
    same point, so it is skipped (1), and the second, along the sphere, is reached (0)."""
    import jaxgpis as gp
    from jaxgpis.sim import ideal

    sphere = shapes.Sphere(radius=0.15)
    state = gp.init(gp.GPISParams(), 64, 3)
    for x in np.linspace(0.05, 0.25, 5):
        for z in np.linspace(-0.1, 0.1, 5):
            state = gp.add(state, jnp.array([x, 0.0, z]), 0.0)
    state = gp.add(state, jnp.array([0.15, 0.2, 0.0]), 1.0)
    p0 = jnp.array([0.15, 0.0, 0.0])
    assert float(gp.normal(state, p0)[1]) > 0.99  # the GP's normal is +y, the sphere's +x
    out, along = jnp.array([0.3, 0.0, 0.0]), jnp.array([0.1, 0.0, 0.112])
    kw = dict(shape=sphere, max_steps=40)
    until, spacing = jnp.asarray(1.0), jnp.asarray(0.01)
    for wps, skipped in (((out, along), 1), ((along,), 0)):
        wp = jnp.stack(wps)
        slide, _, count = ideal.path_slide(
            ideal.Slide.start(state, p0), wp, jnp.int32(len(wps)), until, spacing, **kw
        )
        assert int(slide.skipped) == skipped
        assert int(slide.waypoint) == len(wps) and int(count) > 5
        assert float(jnp.linalg.norm(slide.p - along)) < 0.03  # it slid to the second one
