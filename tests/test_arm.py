"""The 7-joint arm with the ball end-effector in the closed loop (paper sec. VII-B, in simulation):
forward kinematics against MuJoCo, and the paper's robot experiment right way up: the arm explores
the upright salad bowl (30 cm x 9 cm, 6 mm wall) on C MuJoCo, restricted above ``z_limit`` by the
height potential of eq. 32, keeping contact >= 90 % of the time after the first touch, within the
joint limits and with the stick pointing down; slow: the same run in MJX, and the two-step normal
finding of sec. VII-B.2 (n_d1 = (0, -1, 0.1), then n_d2 = (0, 1, 0.1)) against the shortest path
on the true surface.

Setup (``arm_config``): the controller uses the sensed contact normal (the GPIS normal cannot
resolve the lip), the approach slows down to 1 cm/s near the bowl's bounding box. The arm starts
beside the bowl (home 20 cm from its axis on +x, the ball 1.5 cm below the rim) and approaches
horizontally; ``z_limit`` is 2 cm below the rim. Every geometric number comes from
``shape.bounds()``.
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxgpis import shapes
from jaxgpis.sim.physics import arm
from jaxgpis.sim.physics.c_loop import rollout_c
from jaxgpis.sim.physics.config import arm_config
from jaxgpis.sim.physics.core import robot_of
from jaxgpis.sim.physics.scene import make_scene

DURATION = 8.0  # simulated seconds: ~2.2 s approach, then ~6 s of sliding
Z_BELOW_TOP = 0.02  # z_limit this far below the rim [m]
TIP_MARGIN = 0.01  # the potential is soft (eq. 32, c = 100): the tip may dip this far below
JOINT_TOL = 0.01  # rad; MuJoCo's joint limits are soft constraints
HOME = dict(arm_home_height=-0.015, arm_home_offset=(0.2, 0.0))  # beside the bowl, below the rim
START = (-1.0, 0.0, 0.0)  # horizontal approach towards the bowl's axis


@pytest.fixture(scope="module")
def bowl_scene():
    return make_scene(shapes.Bowl(), "arm", **HOME)


@pytest.fixture(scope="module")
def runs(bowl_scene):
    top = float(bowl_scene.shape.bounds()[1][2])
    z_limit = top - Z_BELOW_TOP
    cfg = arm_config(bowl_scene, z_limit=z_limit, duration=DURATION, start_direction=START)
    free = dataclasses.replace(cfg, z_limit=float("-inf"))
    limited = rollout_c(bowl_scene, cfg, jax.random.key(0))
    unlimited = rollout_c(bowl_scene, free, jax.random.key(0))
    return z_limit, limited, unlimited


def test_forward_kinematics_matches_mujoco(bowl_scene):
    sc = bowl_scene
    kin = arm.arm_kinematics(sc)
    m, d = sc.mj_model, mujoco.MjData(sc.mj_model)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    fk = jax.jit(lambda q: arm.forward_kinematics(kin, q))
    jac = jax.jit(jax.jacfwd(lambda q: arm.forward_kinematics(kin, q)[0]))
    drot = jax.jit(lambda q, dq: jax.jvp(lambda q: fk(q)[1], (q,), (dq,))[1])
    rng = np.random.default_rng(0)
    for q in rng.uniform(sc.q_min, sc.q_max, (4, 7)):
        d.qpos[sc.qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jp, jr, sc.tip_site)
        p, R = fk(jnp.asarray(q))
        np.testing.assert_allclose(p, d.site_xpos[sc.tip_site], atol=1e-12)
        np.testing.assert_allclose(R, d.site_xmat[sc.tip_site].reshape(3, 3), atol=1e-12)
        np.testing.assert_allclose(jac(jnp.asarray(q)), jp[:, sc.dof_adr], atol=1e-12)
        # the orientation's derivative rule against central differences
        dq = rng.normal(size=7)
        dR = drot(jnp.asarray(q), jnp.asarray(dq))
        fd = (fk(jnp.asarray(q + 1e-6 * dq))[1] - fk(jnp.asarray(q - 1e-6 * dq))[1]) / 2e-6
        np.testing.assert_allclose(dR, fd, atol=1e-8)
        p_np, R_np = arm.forward_kinematics(kin, q)  # numpy path: same numbers
        assert isinstance(p_np, np.ndarray)
        np.testing.assert_allclose(p_np, p, atol=1e-14)
    robot = robot_of(sc)
    q0 = jnp.asarray(sc.home_qpos[sc.qpos_adr])
    v = jnp.array([0.01, -0.02, 0.005])
    np.testing.assert_allclose(jac(q0) @ jax.jit(robot.task_to_joint)(q0, v), v, atol=1e-9)


def test_arm_explores_the_upright_bowl(bowl_scene, runs):
    z_limit, r, free = runs
    sc, m = bowl_scene, bowl_scene.mj_model
    # it really explores: contact from ~2.2 s on, kept >= 90 % of the time while sliding over
    # the lip and the walls (measured 99.7 %), points recorded
    assert r.status_name() == "ok" and r.first_contact_time < 3.0
    assert r.contact_fraction >= 0.9
    k0 = int(np.ceil(r.first_contact_time / 0.01))
    assert r.in_contact[k0:].mean() >= 0.9
    # the first contact within 2 f_max (measured 1.8-1.9 f_max: the chatter of the sliding that
    # starts at the next 5 Hz tick; the impact itself ~1.5 f_max)
    assert r.impact_force <= 2 * 3.0
    n = int(r.gp.n)
    X, y = np.asarray(r.gp.X[:n]), np.asarray(r.gp.y[:n])
    assert (y == 0).sum() >= 20 and (y == 1).sum() >= 3
    assert r.travel[-1] > 0.08
    # recorded contacts lie on the true surface (tip centre minus radius along the normal);
    # the MuJoCo bowl is thin boxes, whose edges stand in for the 3 mm-radius rounded lip
    sdf = np.asarray(sc.shape.sdf_batch(X[y == 0]))
    assert np.abs(sdf).max() < 5e-3
    # joint limits: every recorded joint position within the model's ranges (soft limits: tol)
    lo, hi = m.jnt_range[m.dof_jntid[sc.dof_adr]].T
    np.testing.assert_array_equal(lo, sc.q_min)
    assert np.all(r.q >= lo - JOINT_TOL) and np.all(r.q <= hi + JOINT_TOL)
    # the ball points down (orientation task) throughout
    kin = arm.arm_kinematics(sc)
    stick = np.stack([arm.forward_kinematics(kin, q)[1][:, 2] for q in r.q[::10]])
    assert np.degrees(np.arccos(-stick[:, 2])).max() < 10.0
    # height restriction (eq. 32): after the first contact the tip, the estimated surface point
    # the strategy works at, and the recorded contacts stay above z_limit (minus the margin)
    j0 = int(np.flatnonzero(r.sensed)[0])
    assert r.tip[k0:, 2].min() > z_limit - TIP_MARGIN
    assert r.query[j0:, 2].min() > z_limit - 1.5 * TIP_MARGIN
    assert X[y == 0, 2].min() > z_limit - 1.5 * TIP_MARGIN
    # ... and the restriction is active: the tip reaches the boundary (measured 4 mm below it),
    # and the same run without the potential slides far below it (measured 2.3 cm below)
    assert r.tip[k0:, 2].min() < z_limit + 0.005
    assert free.status_name() == "ok" and free.contact_fraction >= 0.9
    assert free.tip[k0:, 2].min() < z_limit - 2 * TIP_MARGIN


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="step 2 converges on the lip at a ~ 0.92: on the paper's GPIS (l = 0.2 m) a(x) for "
    "n_d2 stays below 0.95 everywhere on the surface the ball can reach "
    "(benchmarks/results/arm_bowl.json, best_a_on_reachable_surface)",
)
def test_two_step_normal_finding_on_the_upright_bowl(bowl_scene):
    # paper sec. VII-B.2: greedy with the normal-finding acquisition (eq. 30) for n_d1, then, once
    # a(x) > 0.95 under the model, for n_d2; the travel of each step against the shortest path on
    # the true surface (above the height restriction) between the same points; the paper:
    # "approximately the shortest path". benchmarks/arm_bowl.py records the numbers.
    from jaxgpis.sim.physics.normal_steps import find_normals, surface_geodesic

    top = float(bowl_scene.shape.bounds()[1][2])
    z_limit = top - 0.03
    cfg = arm_config(
        bowl_scene,
        z_limit=z_limit,
        explore_time=60.0,
        start_direction=START,
        acquisition="normal",
    )
    out = find_normals(bowl_scene, cfg, jax.random.key(0), loop="c")
    assert out.result.contact_fraction >= 0.9
    for s in out.steps:
        assert s.found and s.a > 0.95, s
        g = surface_geodesic(bowl_scene.shape, s.start, s.point, z_min=z_limit - 0.01)
        assert s.travel <= 1.5 * g, (s.travel, g)


@pytest.mark.slow
def test_mjx_arm_agrees_with_c_mujoco(bowl_scene):
    # the same arm run in MJX (one compiled program, ~30-60 s to compile on 2 cores) and on C
    # MuJoCo (its PD in host NumPy, the same law); float64, same model and controller: the
    # stated tolerances are 1e-6 m until 1.5 s and 2 mm over the whole run (contact chatter
    # amplifies round-off later).
    pytest.importorskip("mujoco.mjx")
    from jaxgpis.sim.physics.mjx_loop import rollout

    top = float(bowl_scene.shape.bounds()[1][2])
    cfg = arm_config(bowl_scene, z_limit=top - Z_BELOW_TOP, duration=3.5, start_direction=START)
    r = jax.tree.map(np.asarray, rollout(bowl_scene, cfg, jax.random.key(0)))
    rc = rollout_c(bowl_scene, cfg, jax.random.key(0))
    err = np.linalg.norm(r.tip - rc.tip, axis=1)
    assert err[:150].max() < 1e-6 and err.max() < 2e-3
    assert int(r.status) == int(rc.status) == 0
    np.testing.assert_allclose(r.first_contact_time, rc.first_contact_time, atol=2e-3)
    np.testing.assert_allclose(r.contact_fraction, rc.contact_fraction, atol=0.05)
    assert abs(int(r.n_points[-1]) - int(rc.n_points[-1])) <= 1
    lo, hi = bowl_scene.q_min - JOINT_TOL, bowl_scene.q_max + JOINT_TOL
    assert np.all(r.q >= lo) and np.all(r.q <= hi)
