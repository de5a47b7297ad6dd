"""The C MuJoCo loop's host-NumPy PD (jaxgpis.sim.physics.host_pd.HostPD) against the jitted
controller it replaces (jaxgpis.sim.physics.core.pd), for the probe and the 7-joint arm, at random
states with and without the limit force active; and the generic ``between`` hook of rollout_c."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxgpis.control import LimitForceState
from jaxgpis.shapes import Box
from jaxgpis.sim.physics import core
from jaxgpis.sim.physics.config import RolloutConfig, arm_config
from jaxgpis.sim.physics.host_pd import HostPD
from jaxgpis.sim.physics.scene import make_scene


def _states(rng, scene, k):
    n = scene.n_joints
    for i in range(k):
        q = scene.home_qpos[scene.qpos_adr] + 0.1 * rng.normal(size=n)
        nrm = rng.normal(size=3)
        nrm /= np.linalg.norm(nrm)
        # half of the states press beyond f_max (3 N): the limit force is active
        f = nrm * (5.0 if i % 2 else 1.0) + 0.3 * rng.normal(size=3)
        yield (
            q,
            0.2 * rng.normal(size=n),
            q + 0.01 * rng.normal(size=n),
            0.05 * rng.normal(size=n),
            nrm,
            float(rng.uniform(0, 2)),
            f,
        )


@pytest.mark.parametrize("robot", ["probe", "arm"])
def test_host_pd_equals_the_jitted_pd(robot):
    scene = make_scene(Box(size=(0.2, 0.2, 0.2)), robot)
    cfg = RolloutConfig() if robot == "probe" else arm_config(scene)
    cfg = cfg.resolved(scene)
    h = float(scene.mj_model.opt.timestep)
    rb = core.robot_of(scene)
    jpd = jax.jit(lambda *a: core.pd(*a, robot=rb))
    c64 = cfg.as_arrays(jnp.float64)
    hpd = HostPD(cfg, scene.n_joints, robot == "arm", h)
    m, d = scene.mj_model, scene.make_mj_data()
    jp = np.zeros((3, m.nv))
    rng = np.random.default_rng(0)
    for q, qd, qs, qds, n, z, f in _states(rng, scene, 6):
        u_ref, lf = jpd(q, qd, qs, qds, n, LimitForceState(jnp.asarray(z)), f, c64, h)
        J = None
        if robot == "arm":
            d.qpos[scene.qpos_adr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, jp, None, scene.tip_site)
            J = jp[:, scene.dof_adr]
        hpd.set_normal(n)
        u, z1 = hpd(q, qd, qs, qds, z, f, J)
        np.testing.assert_allclose(u, np.asarray(u_ref), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(z1, float(lf.integral), rtol=1e-12, atol=1e-12)


def test_rollout_c_between_changes_the_config_and_stops(scene, cfg):
    """A ``between`` sees the run every segment, may change a config leaf (n_desired) and stop
    (the session's probe scene, tests/conftest.py)."""
    from jaxgpis.sim.physics.c_loop import rollout_c

    c = dataclasses.replace(cfg, acquisition="normal")
    seen = []

    def between(st):
        seen.append((st.index, round(st.time, 3), np.asarray(st.cfg.n_desired).tolist()))
        if st.index == 1:
            new = dataclasses.replace(st.cfg, n_desired=jnp.asarray([1.0, 0.0, 0.0]))
            return st.slow, new, st.plan, False
        if st.index == 3:
            return st.slow, st.cfg, st.plan, True
        return None

    r = rollout_c(scene, c, jax.random.key(0), between=between, segment_ticks=2)
    assert [s[0] for s in seen] == [0, 1, 2, 3]
    np.testing.assert_allclose([s[1] for s in seen], [0.4, 0.8, 1.2, 1.6], atol=1e-9)
    assert seen[1][2] == [0.0, -1.0, 0.1] and seen[2][2] == [1.0, 0.0, 0.0]
    assert len(r.t) == 8 and len(r.tip) == 8 * 20  # stopped after 4 segments of 2 ticks
