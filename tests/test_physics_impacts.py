"""Impacts within the force limit (jaxgpis.sim.physics.core.approach_speed, guarded approach): the
approach slows down from ``v_approach`` to ``v_contact`` within ``slow_distance`` of the predicted
surface (the approach box), so that the first-contact peak of the filtered force stays within
2 f_max from every direction.

Fast variant: the probe on the session's 0.2 m box (tests/conftest.py) from 8 directions in one
batch of 8 (the program of tests/test_rollout_batch.py: no extra compilation), 2 s runs. The arm
and the sphere over 8 directions are measured by benchmarks/physics_impacts.py (results in
benchmarks/results/physics_impacts.json); the arm's approach from above is checked in
tests/test_arm.py.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco.mjx")

from jaxgpis.sim.physics.config import RolloutConfig, approach_time, stack_configs  # noqa: E402
from jaxgpis.sim.physics.core import approach_speed  # noqa: E402
from jaxgpis.sim.physics.mjx_loop import batch_rollout, chunked_vmap  # noqa: E402

GAP = 0.05  # tip sphere to the box at the start [m], as the session scene's default start


def directions() -> np.ndarray:
    """8 approach directions (outward, from the box centre): the 4 faces of the vertical sides,
    2 vertical edges (diagonals), the top face and a top edge."""
    d = [(1, 0, 0), (0, 1, 0), (-1, 0, 0), (0, -1, 0), (1, 1, 0), (-1, -1, 0), (0, 0, 1), (1, 0, 1)]
    d = np.asarray(d, np.float64)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_approach_speed_profile():
    cfg = RolloutConfig(approach_box=((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1)), v_contact=0.04)
    cfg = cfg.as_arrays(jnp.float64)
    r = 0.01
    for x, gap in [
        ((0.5, 0.0, 0.0), 0.39),
        ((0.125, 0.0, 0.0), 0.015),
        ((0.13, 0.13, 0.0), np.hypot(0.03, 0.03) - r),
        ((0.0, 0.0, 0.0), -r),
    ]:
        ramp = np.clip(gap / 0.03, 0.0, 1.0)
        want = 0.04 + (0.1 - 0.04) * ramp
        got = float(approach_speed(cfg, jnp.asarray(x, jnp.float64), r))
        np.testing.assert_allclose(got, want, rtol=1e-12)


def test_approach_time_with_the_slow_zone(scene):
    # head-on at the box face: 0.05 m to go, the last slow_distance D slowed down linearly from
    # v_a to v_c: T = (0.05 - D) / v_a + D ln(v_a / v_c) / (v_a - v_c)
    cfg = RolloutConfig()
    va, vc, D = 0.1, float(cfg.v_contact), float(cfg.slow_distance)
    T = (GAP - D) / va + D * np.log(va / vc) / (va - vc)
    t = approach_time(
        scene, cfg.start_direction, va, v_contact=vc, slow_distance=D, box=scene.shape.bounds()
    )
    np.testing.assert_allclose(t, 1.25 * T + 0.2, rtol=2e-3)
    # without the slow-down: the plain distance / speed
    np.testing.assert_allclose(approach_time(scene, cfg.start_direction, va), 1.25 * 0.5 + 0.2)


@pytest.fixture(scope="module")
def eight(scene, cfg):
    home = scene.home_qpos[:3]
    half = 0.5 * (scene.shape.bounds()[1] - scene.shape.bounds()[0])
    cfgs = []
    for w in directions():
        # the start GAP (+ tip radius) beyond the box surface point along w
        s = np.min(half / np.maximum(np.abs(w), 1e-12))  # box centre to its surface along w
        start = (s + GAP + scene.tip_radius) * w
        cfgs.append(
            dataclasses.replace(cfg, start_offset=tuple(start - home), start_direction=tuple(-w))
        )
    keys = jax.random.split(jax.random.key(11), len(cfgs))
    return cfgs, jax.tree.map(np.asarray, batch_rollout(scene, stack_configs(cfgs), keys))


def test_first_contact_peak_within_twice_f_max(eight):
    cfgs, res = eight
    f_max = float(cfgs[0].controller.f_max)
    assert res.status_name() == ["ok"] * 8
    assert np.all(res.first_contact_time < 1.2)
    # measured 3.2-3.6 N (1.1-1.2 f_max); before the slow-down, at 0.1 m/s: up to 2.5 f_max
    assert np.all(res.impact_force <= 2 * f_max), res.impact_force / f_max
    assert np.all(res.impact_force > 1.0)  # it did press (above the contact threshold)
    assert np.all(res.peak_force >= res.impact_force)


def test_the_approach_slows_down_near_the_surface(eight):
    cfgs, res = eight
    va, vc = 0.1, float(cfgs[0].v_contact)
    speed = np.linalg.norm(np.diff(res.tip, axis=1), axis=-1) / 0.01  # (8, T100 - 1)
    for i in range(8):
        k = int(np.floor(res.first_contact_time[i] / 0.01)) - 1  # the 100 Hz tick before it
        assert speed[i, k - 2 : k].max() < 1.5 * vc, (i, speed[i, k - 5 : k + 1])
        # far from the box (the first 0.1 s after accelerating) at about v_approach
        assert speed[i, 5:10].max() > 0.8 * va


def test_chunked_vmap_equals_vmap():
    # batch_rollout(chunk=...) runs lax.map over vmapped chunks: the same results as one vmap
    def one(m, d0, cfg, key):
        return dict(y=m * cfg["a"] + d0 + jax.random.uniform(key), z=jnp.sum(cfg["b"]))

    g = jax.vmap(one, in_axes=(None, None, 0, 0))
    cfg = dict(a=jnp.arange(12.0), b=jnp.arange(36.0).reshape(12, 3))
    keys = jax.random.split(jax.random.key(0), 12)
    ref = g(2.0, 1.0, cfg, keys)
    for chunk in (1, 3, 4, 12):
        out = jax.jit(chunked_vmap(g, chunk))(2.0, 1.0, cfg, keys)
        for k in ref:
            np.testing.assert_array_equal(out[k], ref[k])
