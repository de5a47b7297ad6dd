"""Batched physics exploration runs (jaxgpis.sim.physics.mjx_loop.batch_rollout): vmap vs single
runs, isolation of a diverged run, no_contact. Same scene/config as tests/test_rollout.py."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco.mjx")

from jaxgpis.sim.physics.config import probe_controller_params, stack_configs  # noqa: E402
from jaxgpis.sim.physics.mjx_loop import batch_rollout, rollout, rollout_fn  # noqa: E402

DURATION = 2.0

# scene, cfg and run are session fixtures in tests/conftest.py (one compilation for both files)


def _batch_configs(cfg):
    p = probe_controller_params()
    cfgs = [
        cfg,
        dataclasses.replace(cfg, alpha=0.02),
        dataclasses.replace(cfg, length_scale=0.15, noise=0.2),
        dataclasses.replace(cfg, controller=p._replace(f_max=4.0, v_n=0.2)),
        dataclasses.replace(cfg, start_direction=(-1.0, 0.05, 0.05)),
        dataclasses.replace(
            cfg, controller=p._replace(kd_joint=p.kd_joint * 1.2), start_jitter=0.003
        ),
        cfg,  # poisoned after stacking (k_n = NaN): diverges
        dataclasses.replace(cfg, start_direction=(1.0, 0.0, 0.0)),  # away: no contact
    ]
    return cfgs


@pytest.fixture(scope="module")
def batch(scene, cfg):
    cfgs = _batch_configs(cfg)
    keys = jax.random.split(jax.random.key(3), len(cfgs))
    stacked = stack_configs(cfgs)
    # stack_configs refuses a NaN gain: poison member 6 behind its back, as a corrupted sweep
    # would, to test the jitted guard
    stacked.controller.k_n[6] = np.nan
    cfgs[6] = jax.tree.map(lambda a: a[6], stacked)  # pytree rebuilds are not re-checked
    res = jax.tree.map(np.asarray, batch_rollout(scene, stacked, keys))
    return cfgs, keys, res


def _check_member(batch, i, one):
    """Member ``i`` of the batch's result is the single run ``one``."""
    b = batch[2].take(i)
    assert int(b.status) == int(one.status), i
    np.testing.assert_allclose(b.tip, one.tip, atol=1e-6, err_msg=f"run {i}")
    np.testing.assert_allclose(b.force, one.force, atol=1e-4, err_msg=f"run {i}")
    np.testing.assert_array_equal(b.n_points, one.n_points)
    np.testing.assert_allclose(b.travel, one.travel, atol=1e-6)


def test_batch_equals_single_runs(scene, batch):
    """Every valid member of the batch is its own single run (the poisoned member 6: the slow
    test below; its isolation and status are checked in the fast tests after this one)."""
    cfgs, keys, _ = batch
    for i, c in enumerate(cfgs):
        if i != 6:
            _check_member(batch, i, jax.tree.map(np.asarray, rollout(scene, c, keys[i])))


@pytest.mark.slow
def test_the_poisoned_member_equals_its_single_run(scene, batch):
    # rollout() would refuse its config: call the unchecked program itself (a second compile
    # of the rollout, 15-25 s)
    cfgs, keys, _ = batch
    f, d0 = rollout_fn(scene, cfgs[6])
    one = f(scene.mjx_model, d0, jax.tree.map(jnp.asarray, cfgs[6]), keys[6])
    _check_member(batch, 6, jax.tree.map(np.asarray, one))


@pytest.mark.slow
def test_chunked_batch_equals_one_vmap(scene, cfg, batch):
    # batch_rollout(chunk=...) runs the batch as lax.map over vmapped chunks (a second compiled
    # program; benchmarks/batch_scaling.py measures when it is faster): the same runs, the
    # poisoned member included; a chunk that does not divide the batch pads it
    _, keys, res = batch
    stacked = stack_configs(_batch_configs(cfg))
    stacked.controller.k_n[6] = np.nan
    for chunk in (4, 3):
        out = jax.tree.map(np.asarray, batch_rollout(scene, stacked, keys, chunk=chunk))
        assert out.status.shape == (8,)
        np.testing.assert_array_equal(out.status, res.status)
        np.testing.assert_allclose(out.tip, res.tip, atol=1e-9)
        np.testing.assert_array_equal(out.n_points, res.n_points)


def test_nan_run_is_isolated_and_away_gives_no_contact(batch):
    _, _, res = batch
    names = res.status_name()
    assert names[6] == "diverged"
    assert names[7] == "no_contact"
    assert names[:6] == ["ok"] * 6
    for i in range(6):
        assert np.isfinite(res.tip[i]).all() and res.contact_fraction[i] >= 0.8
    assert np.isfinite(res.tip[6]).all()  # frozen at its last finite state, not NaN
    assert res.travel[7, -1] == 0 and res.n_points[7, -1] >= 5  # free-space samples only
    assert not res.sensed[7].any()


def test_stack_configs_checks_static_fields(cfg):
    two = stack_configs([cfg, dataclasses.replace(cfg, z_limit=0.1, alpha=0.02)])
    assert two.z_limit.shape == (2,) and two.z_limit.dtype == np.float64
    np.testing.assert_array_equal(two.z_limit, [-np.inf, 0.1])
    assert two.controller.kp_joint.shape == (2, 6) and two.kick_tick.dtype == np.int32
    for other in (
        dataclasses.replace(cfg, acquisition="normal"),
        dataclasses.replace(cfg, duration=3.0),
        dataclasses.replace(cfg, height_c=10.0),
    ):
        with pytest.raises(ValueError, match="static fields differ"):
            stack_configs([cfg, other])
    with pytest.raises(ValueError, match="acquisition"):
        dataclasses.replace(cfg, acquisition="curvature")
