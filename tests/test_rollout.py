"""Physics exploration runs (jaxgpis.sim.physics.mjx_loop, c_loop): MJX vs C MuJoCo, contact
keeping, recovery, batching, isolation of diverged runs. One short scene (probe 5 cm in front of a
0.2 m box, 2 s of simulated time) so that the two compilations (single and batch of 8) are shared
by all tests."""

import dataclasses

import jax
import numpy as np
import pytest

pytest.importorskip("mujoco.mjx")

from jaxgpis.sim.physics.c_loop import rollout_c  # noqa: E402
from jaxgpis.sim.physics.mjx_loop import rollout  # noqa: E402
from jaxgpis.sim.physics.result import add_metrics  # noqa: E402

DURATION = 2.0

# scene, cfg and run are session fixtures in tests/conftest.py (one compilation for both files)


def test_c_mujoco_and_mjx_agree(scene, cfg, run):
    rc = rollout_c(scene, cfg, jax.random.key(1))
    # same controller code, same model, float64: the two agree to ~round-off here; the stated
    # tolerance is 1 mm on the tip centre over the first second (contact chatter can amplify
    # differences later) and 5 mm over the whole 2 s run.
    err = np.linalg.norm(run.tip - rc.tip, axis=1)
    assert err[:100].max() < 1e-3
    assert err.max() < 5e-3
    assert int(rc.status) == int(run.status) == 0
    np.testing.assert_allclose(rc.first_contact_time, run.first_contact_time, atol=2e-3)
    np.testing.assert_allclose(rc.contact_fraction, run.contact_fraction, atol=0.05)
    assert abs(int(rc.n_points[-1]) - int(run.n_points[-1])) <= 1


def test_sliding_keeps_contact_and_limits_force(cfg, run):
    f_max = float(cfg.controller.f_max)
    assert run.status_name() == "ok"
    assert run.contact_fraction >= 0.9
    k0 = int(np.ceil(run.first_contact_time / 0.01)) + 10  # 0.1 s after the first touch
    assert run.force[k0:].max() < f_max + 1.5  # steady sliding: below f_max + 1.5 N
    assert run.peak_force < f_max + 3.0  # incl. the impact (filtered sensor force)
    assert run.max_penetration < 1e-3
    assert run.travel[-1] > 0.03  # it really slides
    assert run.in_contact[k0:].mean() >= 0.9
    # the GP learned from the contacts: contacts recorded on the box face (x = 0.1)
    n = int(run.gp.n)
    X, y = run.gp.X[:n], run.gp.y[:n]
    assert (y == 0).sum() >= 3 and (y == 1).sum() >= 1
    np.testing.assert_allclose(X[y == 0, 0], 0.1, atol=2e-3)


def test_push_off_recovers_contact(scene, cfg):
    kick_tick = 120  # 1.2 s, well after the first contact (~0.58 s)
    c = dataclasses.replace(cfg, kick_tick=kick_tick, kick_velocity=(0.5, 0.0, 0.0))
    r = jax.tree.map(np.asarray, rollout(scene, c, jax.random.key(1)))
    after = r.in_contact[kick_tick:]
    lost = np.flatnonzero(~after)
    assert len(lost) > 0 and lost[0] <= 2  # the kick takes the probe off the surface
    assert r.tip[kick_tick + 3, 0] > 0.115  # ... by more than 5 mm
    back = np.flatnonzero(after[lost[0] :])
    assert len(back) > 0
    t_back = (lost[0] + back[0]) * 0.01
    assert t_back < 0.4  # contact re-established within 0.4 s by the normal-velocity task
    assert after[-20:].all()


def test_metrics_at_checkpoints(scene, cfg, run):
    r = add_metrics(scene, cfg, run, n_checkpoints=3, resolution=20, samples=500)
    ok = np.isfinite(r.uncertainty)
    assert 1 <= ok.sum() <= 3
    assert np.isfinite(r.hausdorff[ok]).all() and (r.hausdorff[ok] > 0).all()
    assert np.isnan(r.uncertainty[: int(np.flatnonzero(run.sensed)[0])]).all()


def test_rollout_rejects_unknown_robots(cfg):
    from types import SimpleNamespace

    from jaxgpis.sim.physics.mjx_loop import compiler_options

    fake = SimpleNamespace(robot="gripper")
    with pytest.raises(ValueError, match="'probe' and 'arm'"):
        rollout(fake, cfg, jax.random.key(0))
    with pytest.raises(ValueError, match="'probe' and 'arm'"):
        rollout_c(fake, cfg, jax.random.key(0))
    # the arm's programs get XLA:CPU's legacy fusion emitters; the probe keeps the defaults
    assert compiler_options(SimpleNamespace(robot="probe")) is None
    if jax.default_backend() == "cpu":
        assert compiler_options(SimpleNamespace(robot="arm")) == {
            "xla_cpu_use_fusion_emitters": False
        }
