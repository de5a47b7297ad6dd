"""The 7-joint arm with the ball end-effector in the closed loop (paper sec. VII-B, in simulation):
forward kinematics against MuJoCo, and a short exploration of the salad bowl on C MuJoCo that must
respect the joint limits and the height restriction of eq. 32.

The bowl stands upside down (a convex dome, as the paper's setup assumes "mainly convex
objects"), the arm starts 3 cm above its top and approaches straight down; ``z_limit`` cuts the
dome 2 cm below its top, so the restriction is active within a few seconds of sliding. Every
geometric number is taken from ``shape.bounds()``, none from the bowl's profile.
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

DURATION = 8.0  # simulated seconds: ~0.7 s approach, then ~7 s of sliding
Z_BELOW_TOP = 0.02  # z_limit this far below the dome's top [m]
TIP_MARGIN = 0.01  # the potential is soft (eq. 32, c = 100): the tip may dip this far below
JOINT_TOL = 0.01  # rad; MuJoCo's joint limits are soft constraints


def _dome():
    flip = np.diag([1.0, -1.0, -1.0])  # rotation by pi about x: the bowl upside down
    return shapes.Bowl(rotation=flip)


@pytest.fixture(scope="module")
def dome_scene():
    return make_scene(_dome(), "arm", arm_home_height=0.03)


@pytest.fixture(scope="module")
def runs(dome_scene):
    top = float(dome_scene.shape.bounds()[1][2])
    z_limit = top - Z_BELOW_TOP
    cfg = arm_config(dome_scene, z_limit=z_limit, duration=DURATION)
    free = dataclasses.replace(cfg, z_limit=float("-inf"))
    limited = rollout_c(dome_scene, cfg, jax.random.key(0))
    unlimited = rollout_c(dome_scene, free, jax.random.key(0))
    return z_limit, limited, unlimited


def test_forward_kinematics_matches_mujoco(dome_scene):
    sc = dome_scene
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


def test_arm_respects_joint_limits_and_z_limit(dome_scene, runs):
    z_limit, r, free = runs
    sc, m = dome_scene, dome_scene.mj_model
    # it really explores: contact from ~0.7 s on, kept while sliding, points recorded
    assert r.status_name() == "ok" and r.first_contact_time < 1.5
    assert r.contact_fraction > 0.8
    n = int(r.gp.n)
    X, y = np.asarray(r.gp.X[:n]), np.asarray(r.gp.y[:n])
    assert (y == 0).sum() >= 20 and (y == 1).sum() >= 3
    assert r.travel[-1] > 0.1
    # recorded contacts lie on the true surface (tip centre minus radius along the normal)
    sdf = np.asarray(sc.shape.sdf_batch(X[y == 0]))
    assert np.abs(sdf).max() < 4e-3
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
    k0 = int(np.ceil(r.first_contact_time / 0.01))
    j0 = int(np.flatnonzero(r.sensed)[0])
    assert r.tip[k0:, 2].min() > z_limit - TIP_MARGIN
    assert r.query[j0:, 2].min() > z_limit - 1.5 * TIP_MARGIN
    assert X[y == 0, 2].min() > z_limit - 1.5 * TIP_MARGIN
    # ... and the restriction is active: the tip reaches the boundary, and the same run without
    # the potential slides far below it
    assert r.tip[k0:, 2].min() < z_limit + 0.005
    assert free.status_name() == "ok" and free.contact_fraction > 0.8
    assert free.tip[k0:, 2].min() < z_limit - 3 * TIP_MARGIN


@pytest.mark.slow
def test_normal_finding_reaches_the_desired_normal(dome_scene):
    # paper sec. VI-C / VII-B.2: greedy with the normal-finding acquisition (eq. 30) slides to
    # where the surface normal is n_d, without a complete model; here n_d is 30 deg off vertical
    n_d = np.array([0.5, 0.0, np.sqrt(0.75)])
    top = float(dome_scene.shape.bounds()[1][2])
    cfg = arm_config(
        dome_scene,
        z_limit=top - 0.04,
        duration=DURATION,
        acquisition="normal",
        n_desired=tuple(n_d),
    )
    r = rollout_c(dome_scene, cfg, jax.random.key(0))
    assert r.status_name() == "ok" and r.contact_fraction > 0.8
    late = r.query[-10:]  # the last 2 s
    true_n = np.asarray(dome_scene.shape.normal_batch(late))
    assert (true_n @ n_d).min() > 0.97  # within 14 deg of n_d on the true surface
    # it got there by sliding (from the top, where the normal is 30 deg off)
    start_n = np.asarray(dome_scene.shape.normal_batch(r.query[5:6]))
    assert (start_n @ n_d).max() < 0.9 and r.travel[-1] > 0.08


@pytest.mark.slow
def test_mjx_arm_agrees_with_c_mujoco(dome_scene):
    # the same arm run in MJX (one compiled program, ~30-60 s to compile on 2 cores) and on C
    # MuJoCo; float64, same model and controller: measured 3e-15 m over the first second and
    # 1e-4 m over 3 s (contact chatter amplifies round-off later). Stated tolerances: 1e-6 m
    # until 1.5 s, 2 mm over the whole run.
    pytest.importorskip("mujoco.mjx")
    from jaxgpis.sim.physics.mjx_loop import rollout

    top = float(dome_scene.shape.bounds()[1][2])
    cfg = arm_config(dome_scene, z_limit=top - Z_BELOW_TOP, duration=3.0)
    r = jax.tree.map(np.asarray, rollout(dome_scene, cfg, jax.random.key(0)))
    rc = rollout_c(dome_scene, cfg, jax.random.key(0))
    err = np.linalg.norm(r.tip - rc.tip, axis=1)
    assert err[:150].max() < 1e-6 and err.max() < 2e-3
    assert int(r.status) == int(rc.status) == 0
    np.testing.assert_allclose(r.first_contact_time, rc.first_contact_time, atol=2e-3)
    np.testing.assert_allclose(r.contact_fraction, rc.contact_fraction, atol=0.05)
    assert abs(int(r.n_points[-1]) - int(rc.n_points[-1])) <= 1
    lo, hi = dome_scene.q_min - JOINT_TOL, dome_scene.q_max + JOINT_TOL
    assert np.all(r.q >= lo) and np.all(r.q <= hi)
