"""Bad configurations and runs that leave physical bounds (jaxgpis.sim.physics.config_checks,
mjx_loop.bounds_reason, result.final_status): refused on the host with a ValueError naming the
field; inside a jitted batch frozen at the last good state and flagged with the reason, the other
members unchanged bit for bit. The batch reuses the 8-run program of tests/test_rollout_batch.py
(scene, cfg, run: session fixtures in tests/conftest.py)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco.mjx")

from jaxgpis.sim.physics.config import RolloutConfig, probe_controller_params, stack_configs  # noqa: E402
from jaxgpis.sim.physics.mjx_loop import batch_rollout, rollout  # noqa: E402
from jaxgpis.sim.physics.result import STATUS_NAMES, final_status  # noqa: E402

NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("alpha", NAN, r"alpha must be in \(0, inf\)"),
        ("alpha", -0.01, "alpha"),
        ("length_scale", 0.0, "length_scale"),
        ("noise", INF, "noise"),
        ("v_approach", 0.0, "v_approach"),
        ("start_jitter", NAN, "start_jitter"),
        ("start_jitter", -1e-3, "start_jitter"),
        ("contact_threshold", -1.0, "contact_threshold"),
        ("force_filter", NAN, "force_filter"),
        ("z_limit", NAN, "z_limit"),
        ("kick_tick", -2, "kick_tick"),
        ("kick_velocity", (0.0, NAN, 0.0), "kick_velocity"),
        ("start_direction", (0.0, 0.0, 0.0), "start_direction"),
        ("tip_damping", -1.0, "tip_damping"),
        ("max_penetration", 0.0, "max_penetration"),
        ("force_bound", NAN, "force_bound"),
        ("stall_fraction", -0.1, "stall_fraction"),
        ("duration", -1.0, "duration"),
        ("duration", NAN, "duration"),
        ("explore_time", 0.0, "explore_time"),
        ("max_substeps", 0, "max_substeps"),
        ("capacity", 0, "capacity"),
    ],
)
def test_bad_fields_are_refused_when_made(field, value, match):
    with pytest.raises(ValueError, match=match):
        RolloutConfig(**{field: value})
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(RolloutConfig(), **{field: value})


@pytest.mark.parametrize(
    "name, value",
    [("kd_joint", -1.0), ("kp_joint", NAN), ("f_max", 0.0), ("gamma", 1.5), ("max_step", INF)],
)
def test_bad_gains_are_refused(name, value):
    p = probe_controller_params()
    with pytest.raises(ValueError, match=f"controller.{name}"):
        RolloutConfig(controller=p._replace(**{name: value}))


def test_bad_members_are_refused_when_stacked():
    good = RolloutConfig(duration=2.0)
    # a member built behind the checks (a pytree rebuild) is caught by stack_configs
    bad = jax.tree.map(lambda a: a, good)
    object.__setattr__(bad, "alpha", NAN)
    with pytest.raises(ValueError, match=r"configuration 1: RolloutConfig.alpha"):
        stack_configs([good, bad])
    # the defaults and the infinite "off" values are accepted
    stack_configs([good, dataclasses.replace(good, max_penetration=INF, force_bound=INF)])


def test_final_status_rules():
    T, w = 20, 5
    sensed = np.zeros(T, bool)
    sensed[3:] = True
    moving = np.concatenate([np.zeros(4), np.linspace(0, 0.5, T - 4)])
    args = (sensed, 0.04, 0.05, w)
    assert final_status(np.int32(0), True, moving, 0.52, *args) == 0  # ok
    stuck = np.minimum(moving, 0.2)
    assert STATUS_NAMES[int(final_status(np.int32(0), True, stuck, 0.2, *args))] == "stalled"
    assert final_status(np.int32(0), False, stuck, 0.0, *args) == 2  # no_contact
    assert final_status(np.int32(5), True, stuck, 0.2, *args) == 5  # a divergence wins
    late = np.zeros(T, bool)
    late[-2:] = True  # first contact within the window: not judged
    assert final_status(np.int32(0), True, np.zeros(T), 0.0, late, 0.04, 0.05, w) == 0
    # the jnp version agrees
    j = final_status(
        jnp.int32(0), jnp.bool_(True), jnp.asarray(stuck), 0.2, jnp.asarray(sensed), 0.04, 0.05, w
    )
    assert int(j) == 3


@pytest.fixture(scope="module")
def guarded(scene, cfg):
    """8 runs (the batch size of tests/test_rollout_batch.py: same program): 4 good ones and one
    per reason: non-finite (NaN start jitter, injected after stacking), penetration, force,
    stalled."""
    cfgs = [
        cfg,
        dataclasses.replace(cfg, alpha=0.02),
        cfg,  # 2: NaN start jitter (poisoned after stacking) -> diverged
        dataclasses.replace(cfg, max_penetration=1e-5),  # 3: any contact goes deeper
        dataclasses.replace(cfg, force_bound=0.5),  # 4: 1.5 N: the impact exceeds it
        dataclasses.replace(cfg, stall_fraction=100.0),  # 5: expects 4 m/s: stalled
        dataclasses.replace(cfg, start_direction=(-1.0, 0.05, 0.0)),
        dataclasses.replace(cfg, v_approach=0.12),
    ]
    stacked = stack_configs(cfgs)
    stacked.start_jitter[2] = np.nan
    cfgs[2] = jax.tree.map(lambda a: a[2], stacked)
    keys = jax.random.split(jax.random.key(5), len(cfgs))
    res = jax.tree.map(np.asarray, batch_rollout(scene, stacked, keys))
    return cfgs, keys, res


def test_each_bound_is_flagged_and_frozen(guarded):
    _, _, res = guarded
    names = res.status_name()
    assert names[2] == "diverged"
    assert names[3] == "diverged_penetration"
    assert names[4] == "diverged_force"
    assert names[5] == "stalled"
    assert [names[i] for i in (0, 1, 6, 7)] == ["ok"] * 4
    assert np.isfinite(res.tip).all()  # frozen at the last good state, never NaN
    # NaN jitter: frozen at the home pose from the start
    np.testing.assert_allclose(
        res.tip[2], np.broadcast_to([0.16, 0, 0], res.tip[2].shape), atol=1e-9
    )
    assert res.n_points[2].max() == 0
    for i in (3, 4):  # frozen at the tick before the bound was crossed: history constant since
        k = int(np.flatnonzero(np.abs(np.diff(res.tip[i], axis=0)).sum(1) > 0)[-1]) + 1
        assert k < len(res.tip[i]) - 20
        assert (res.tip[i, k:] == res.tip[i, k]).all()
    assert res.max_penetration[3] <= 1e-5  # the stats stay those of the last good state
    assert res.peak_force[4] <= 1.5


def test_good_members_equal_their_single_runs(scene, guarded):
    cfgs, keys, res = guarded
    # the good members (0, 7, and 1 and 6 next to the flagged ones) against their own
    # single runs: one compiled program, 0.2 s a run. The NaN member's own run is its frozen
    # home pose, checked in test_each_bound_is_flagged_and_frozen (a single run of it needs
    # the unchecked rollout_fn: another 15-25 s compile).
    for i in (0, 1, 6, 7):
        c = cfgs[i]
        b = res.take(i)
        one = rollout(scene, c, keys[i])
        one = jax.tree.map(np.asarray, one)
        assert int(b.status) == int(one.status), i
        np.testing.assert_allclose(b.tip, one.tip, atol=1e-6, err_msg=f"run {i}")
        np.testing.assert_array_equal(b.n_points, one.n_points)
