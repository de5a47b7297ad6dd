"""Host-side policies in the physics loops (jaxgpis.sim.physics.planning): the global strategy
(eq. 29) re-plans between jitted MJX segments and lowers the uncertainty measure U (eq. 8) below
its value after the first contact; the C MuJoCo loop runs the same policy. Scene: the probe 5 cm
from a 0.2 m box (session fixture in tests/conftest.py)."""

import dataclasses

import jax
import numpy as np
import pytest

pytest.importorskip("mujoco.mjx")

from jaxgpis.sim.physics import planning  # noqa: E402
from jaxgpis.sim.physics.c_loop import rollout_c  # noqa: E402
from jaxgpis.sim.physics.mjx_loop import rollout  # noqa: E402
from jaxgpis.sim.physics.result import add_metrics  # noqa: E402
from jaxgpis.strategies.policies import GlobalPolicy, Plan  # noqa: E402

POLICY = GlobalPolicy(plan_resolution=20, min_horizon=0.05)


@pytest.fixture(scope="module")
def global_run(scene, cfg):
    c = dataclasses.replace(cfg, duration=4.0)
    res = jax.tree.map(np.asarray, rollout(scene, c, jax.random.key(1), policy=POLICY))
    return c, res


def test_path_plan_arrays():
    w = np.arange(30.0).reshape(10, 3)
    p = planning.path_plan(w, 16, np.float64)
    assert bool(p.active) and int(p.count) == 10 and p.waypoints.shape == (16, 3)
    np.testing.assert_array_equal(np.asarray(p.waypoints[10:]), np.broadcast_to(w[-1], (6, 3)))
    long = planning.path_plan(np.arange(300.0).reshape(100, 3), 16, np.float64)
    assert int(long.count) == 16 and np.asarray(long.waypoints[-1]).tolist() == [297, 298, 299]
    assert not bool(planning.inactive_plan(4, np.float32).active)


def test_planning_bounds_stop_above_the_table():
    """No path under the object where the table is: the policies' workspace starts 1 cm above
    the table top in a scene with a table (the object's lowest point), and keeps its margin
    below without one."""
    from types import SimpleNamespace

    from jaxgpis.shapes import Box

    box = Box()  # 0.5 x 0.5 x 0.25, bottom at z = -0.125
    on_table = planning.planning_bounds(SimpleNamespace(shape=box, table_geom=3), 0.05)
    np.testing.assert_allclose(on_table[0], [-0.3, -0.3, -0.115])
    np.testing.assert_allclose(on_table[1], [0.3, 0.3, 0.175])
    free = planning.planning_bounds(SimpleNamespace(shape=box, table_geom=-1), 0.05)
    np.testing.assert_allclose(free[0], [-0.3, -0.3, -0.175])


def test_a_path_travelled_well_past_its_length_is_planned_again():
    """A waypoint the probe cannot reach makes it slide to and fro under one path for ever
    (measured on the box: one plan for 2 m): after 1.5x the path's length + 5 cm the policy is
    asked again."""
    from types import SimpleNamespace

    path = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]])  # 0.2 m long
    asked = []

    class Always:
        name = "always"

        def init(self, seed):
            return None

        def plan(self, pstate, obs):
            asked.append(obs.travel)
            return Plan.path(path), None

    driver = planning.PlanDriver(Always(), np.array([[-1.0] * 3, [1.0] * 3]), 8, np.float64)
    gp = SimpleNamespace(n=5, y=np.zeros(5))
    slow = SimpleNamespace(contacted=True, gp=gp, wp_index=0, query=np.zeros(3))
    for travel in np.arange(0.0, 0.75, 0.05):  # moving (not stalled), never past waypoint 0
        driver.update(slow, travel)
    # asked at 0, then each time 1.5 * 0.2 + 0.05 = 0.35 m more had been travelled
    np.testing.assert_allclose(asked, [0.0, 0.4], atol=1e-9)
    assert driver.n_overrun == 1 and driver.path_length == pytest.approx(0.2)


def test_global_strategy_runs_in_mjx_and_lowers_u(scene, global_run):
    c, res = global_run
    assert res.status_name() == "ok"
    assert res.contact_fraction >= 0.8 and res.travel[-1] > 0.05
    r = add_metrics(scene, c, res, n_checkpoints=2, resolution=20, samples=500)
    k = np.flatnonzero(np.isfinite(r.uncertainty))
    assert len(k) == 2 and k[0] == np.flatnonzero(res.sensed)[0]
    u_first, u_end = r.uncertainty[k]
    assert u_end < 0.9 * u_first, (u_first, u_end)


def test_touch_plans_are_refused(scene, global_run):
    class Toucher:
        name = "toucher"

        def init(self, seed):
            return None

        def plan(self, pstate, obs):
            return Plan.touch(), None

    c, _ = global_run  # the same capacity: the compiled segments are reused (refused at once)
    with pytest.raises(ValueError, match="TOUCH"):
        rollout(scene, c, jax.random.key(1), policy=Toucher())


def test_global_strategy_runs_in_the_c_loop(scene, cfg, global_run):
    c, res = global_run
    c2 = dataclasses.replace(c, duration=2.0)
    rc = rollout_c(scene, c2, jax.random.key(1), policy=POLICY)
    assert rc.status_name() == "ok"
    assert rc.travel[-1] > 0.02
    # same controller, same plans: the two loops agree over the first second
    err = np.linalg.norm(res.tip[:100] - rc.tip[:100], axis=1)
    assert err.max() < 1e-3
