"""Defaults that work and no silent stall (jaxgpis.sim.physics): ``rollout(make_scene(Sphere()),
RolloutConfig(), key)`` approaches from 0.3 m, touches and explores in float32 and float64; the
symmetric first contact is broken as in the idealised simulator (``greedy_reference``), so the
float32 run (which used to stay at the first contact, status ``ok``, travel 0) slides."""

import jax
import numpy as np
import pytest

pytest.importorskip("mujoco.mjx")

from jaxgpis.shapes import Sphere  # noqa: E402
from jaxgpis.sim.physics.config import RolloutConfig, approach_time  # noqa: E402
from jaxgpis.sim.physics.mjx_loop import rollout  # noqa: E402
from jaxgpis.sim.physics.scene import make_scene  # noqa: E402


@pytest.fixture(scope="module", params=[False, True], ids=["f32", "f64"])
def default_run(request):
    # the MJX model is made (and cached) per scene in the dtype mode in force: one scene each
    with jax.enable_x64(request.param):
        scene = make_scene(Sphere())
        res = jax.tree.map(np.asarray, rollout(scene, RolloutConfig(), jax.random.key(0)))
    return request.param, res


def test_default_duration_follows_from_the_scene():
    scene = make_scene(Sphere())
    cfg = RolloutConfig()
    assert cfg.duration is None
    box = np.asarray(scene.shape.bounds())
    kw = dict(v_contact=cfg.v_contact, slow_distance=cfg.slow_distance, box=box)
    t = approach_time(scene, cfg.start_direction, cfg.v_approach, **kw)
    # tip 0.3 m from the sphere (radius 0.15, tip 0.01): 0.29 m at 0.1 m/s, the last
    # slow_distance D slowing down linearly to v_contact (the box face touches the sphere where
    # the ray meets it), x 1.25 + 0.2 s
    va, vc, D = cfg.v_approach, cfg.v_contact, cfg.slow_distance
    T = (0.29 - D) / va + D * np.log(va / vc) / (va - vc)
    np.testing.assert_allclose(t, 1.25 * T + 0.2, rtol=1e-3)
    res = cfg.resolved(scene)
    assert res.duration == pytest.approx(t + cfg.explore_time)
    np.testing.assert_array_equal(res.approach_box, box)  # the scene's object bounds
    explicit = RolloutConfig(duration=2.0)
    assert explicit.resolved(scene).duration == 2.0  # an explicit duration is the total
    # a stacked batch takes its slowest approach
    from jaxgpis.sim.physics.config import stack_configs

    two = stack_configs([cfg, RolloutConfig(v_approach=0.05)])
    two_r = two.resolved(scene)
    assert two_r.duration == pytest.approx(
        approach_time(scene, cfg.start_direction, 0.05, **kw) + cfg.explore_time
    )
    assert two_r.approach_box.shape == (2, 2, 3)


def test_default_scene_and_config_touch_and_explore(default_run):
    x64, res = default_run
    assert res.status_name() == "ok"
    t_after = res.t[-1] - res.first_contact_time
    assert 3.0 < res.first_contact_time < 3.9 and t_after > 3.5
    assert res.contact_fraction >= 0.9
    assert res.travel[-1] > 0.15  # measured 0.34 m (f32) / 0.34 m (f64) in 4 s
    # it keeps moving: no 1 s window after the first second of sliding without travel
    k0 = int(np.flatnonzero(res.sensed)[0]) + 5
    assert np.diff(res.travel[k0::5]).min() > 0.02
    n = int(res.gp.n)
    X, y = res.gp.X[:n], res.gp.y[:n]
    np.testing.assert_allclose(np.linalg.norm(X[y == 0], axis=1), 0.15, atol=3e-3)
    assert res.tip.dtype == (np.float64 if x64 else np.float32)
