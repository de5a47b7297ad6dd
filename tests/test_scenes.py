"""Scenes built in code: loading in C MuJoCo and MJX, geometry, ids, and contact forces."""

import warnings

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
mjx = pytest.importorskip("mujoco.mjx")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from jaxgpis import shapes as S  # noqa: E402
from jaxgpis.sim.physics.scene import make_scene  # noqa: E402
from jaxgpis.sim.physics.sensing import (  # noqa: E402
    contact_force,
    contact_force_mj,
    contact_force_mjx,
)

BOX = S.Box(size=(0.5, 0.5, 0.25), position=(0.0, 0.0, 0.125))
# pieces vs the Bowl SDF surface: measured max 1.7 mm (piece corners, 5 rings, elliptic bowl)
BOWL_TOL = 2.5e-3
TORUS_TOL = 1.0e-3  # 24 capsules: measured 0.64 mm (bound R (1 - cos(pi / n)) / 2 = 0.65 mm)


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _cube_mesh(h=0.1, **pose):
    v = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)], dtype=float)
    f = [
        [0, 1, 3],
        [0, 3, 2],
        [4, 6, 7],
        [4, 7, 5],
        [0, 4, 5],
        [0, 5, 1],
        [2, 3, 7],
        [2, 7, 6],
        [0, 2, 6],
        [0, 6, 4],
        [1, 5, 7],
        [1, 7, 3],
    ]
    return S.Mesh(v, np.array(f), **pose)


def _l_mesh():
    """A closed non-convex L-shaped prism."""
    pts = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float) * 0.05
    v = np.concatenate([np.c_[pts, np.zeros(6)], np.c_[pts, np.full(6, 0.05)]])
    f = [[0, 2, 1], [0, 3, 2], [0, 5, 3], [3, 5, 4]]  # bottom (z = 0), seen from below
    f += [[6 + a, 6 + c, 6 + b] for a, b, c in f]  # top
    for i in range(6):
        j = (i + 1) % 6
        f += [[i, j, 6 + j], [i, 6 + j, 6 + i]]
    return S.Mesh(v, np.array(f))


SHAPES = {
    "box": BOX,
    "sphere": S.Sphere(0.15, position=(0.1, -0.2, 0.3)),
    "ellipsoid": S.Ellipsoid((0.2, 0.15, 0.1), rotation=_rot_z(0.4)),
    "cylinder": S.Cylinder(0.1, 0.2),
    "torus": S.Torus(0.15, 0.05),
    "bowl": S.Bowl(),
    "mesh": _cube_mesh(),
}


def _ray(scene, d, pnt, vec):
    """Distance along unit ``vec`` to the first environment geom (robot bodies excluded)."""
    geomid = np.zeros(1, dtype=np.int32)
    probe = mujoco.mj_name2id(scene.mj_model, mujoco.mjtObj.mjOBJ_BODY, "probe")
    dist = mujoco.mj_ray(
        scene.mj_model, d, np.asarray(pnt, float), np.asarray(vec, float), None, 1, probe, geomid
    )
    return dist, int(geomid[0])


def _union_sdf(m, d, geoms, X):
    """Exact-outside SDF of a union of box / capsule geoms at points X (N, 3)."""
    out = np.full(len(X), np.inf)
    for g in geoms:
        q = (X - d.geom_xpos[g]) @ d.geom_xmat[g].reshape(3, 3)
        size = m.geom_size[g]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            e = np.abs(q) - size
            s = np.linalg.norm(np.maximum(e, 0), axis=1) + np.minimum(e.max(axis=1), 0)
        else:
            assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
            z = np.clip(q[:, 2], -size[1], size[1])
            s = np.linalg.norm(q - np.outer(z, [0, 0, 1]), axis=1) - size[0]
        out = np.minimum(out, s)
    return out


@pytest.mark.parametrize("name", list(SHAPES))
def test_every_shape_loads_in_mujoco_and_mjx(name):
    scene = make_scene(SHAPES[name])
    m = scene.mj_model
    assert isinstance(m, mujoco.MjModel) and scene.xml.startswith("<mujoco")
    assert mujoco.MjModel.from_xml_string(scene.xml).ngeom == m.ngeom
    assert scene.robot == "probe" and scene.n_joints == 6 and m.nu == 6
    assert len(scene.object_geoms) >= 1 and scene.tip_geom not in scene.object_geoms
    mx = scene.mjx_model
    assert isinstance(mx, mjx.Model) and scene.mjx_model is mx  # cached
    # only tip-vs-environment pairs are checked
    pairs = list(mjx._src.collision_driver.geom_pairs(m))
    env = set(scene.object_geoms) | {scene.table_geom}
    assert pairs and all(
        scene.tip_geom in (g1, g2) and {g1, g2} - {scene.tip_geom} <= env for g1, g2, _ in pairs
    )
    assert len(pairs) == len(scene.object_geoms) + 1


def test_arm_with_bowl_loads_and_home_is_above_the_bowl():
    bowl = S.Bowl(position=(0.1, -0.05, 0.7))
    scene = make_scene(bowl, "arm")
    m = scene.mj_model
    assert scene.n_joints == 7 and m.nu == 7 and len(scene.actuator_ids) == 7
    assert np.all(m.jnt_limited[m.dof_jntid[scene.dof_adr]] == 1)
    np.testing.assert_allclose(scene.q_min[[1, 3, 5]], [-1.7628, -3.0718, -0.0175])
    np.testing.assert_allclose(scene.q_max[[1, 3, 5]], [1.7628, -0.0698, 3.7525])
    assert np.all(scene.q_min < scene.home_qpos) and np.all(scene.home_qpos < scene.q_max)
    d = scene.make_mj_data()
    tip = scene.tip_position(d)
    lo, hi = bowl.bounds()
    np.testing.assert_allclose(tip[:2], 0.5 * (lo + hi)[:2], atol=1e-3)
    assert hi[2] + 0.1 < tip[2] - scene.tip_radius < hi[2] + 0.2
    stick = d.site_xmat[scene.tip_site].reshape(3, 3)[:, 2]
    np.testing.assert_allclose(stick, [0, 0, -1], atol=1e-3)  # the ball points down
    assert np.all(m.body_gravcomp[m.body_weldid != 0] == 1)  # every moving body
    assert isinstance(scene.mjx_model, mjx.Model)


def test_tip_site_and_probe_joints():
    scene = make_scene(BOX, tip_radius=0.015, probe_start=(0.6, 0.1, 0.2))
    m, d = scene.mj_model, scene.make_mj_data()
    np.testing.assert_allclose(d.site_xpos[scene.tip_site], d.geom_xpos[scene.tip_geom])
    np.testing.assert_allclose(m.geom_size[scene.tip_geom, 0], 0.015)
    np.testing.assert_allclose(scene.tip_position(d), [0.6, 0.1, 0.2], atol=1e-12)
    np.testing.assert_allclose(d.qpos[scene.qpos_adr[:3]], [0.6, 0.1, 0.2])  # qpos = tip
    assert m.opt.gravity[2] < 0 and np.all(m.body_gravcomp[m.body_weldid != 0] == 1)
    assert np.all(scene.q_min < scene.home_qpos) and np.all(scene.home_qpos < scene.q_max)
    assert np.all(m.actuator_trnid[scene.actuator_ids, 0] == m.dof_jntid[scene.dof_adr])
    np.testing.assert_array_equal(m.actuator_gear[scene.actuator_ids, 0], 1.0)
    # the rod points away from the object, along +x from the tip
    shaft = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "shaft")
    assert d.geom_xpos[shaft][0] > d.site_xpos[scene.tip_site][0] + 0.1


def test_box_and_sphere_surfaces_by_ray():
    box = S.Box(size=(0.4, 0.3, 0.2), position=(0.1, 0.2, 0.3), rotation=_rot_z(np.pi / 6))
    scene = make_scene(box)
    d = scene.make_mj_data()
    for axis in range(3):
        u = box.rotation[:, axis]
        for sgn in (1.0, -1.0):
            if axis == 2 and sgn < 0:
                continue  # the table is under the box
            dist, gid = _ray(scene, d, box.position + sgn * u, -sgn * u)
            assert gid == scene.object_geoms[0]
            np.testing.assert_allclose(dist, 1.0 - box.size[axis] / 2, atol=1e-9)
    # the table top is at the object's lowest point
    lo = box.bounds()[0]
    dist, gid = _ray(scene, d, [lo[0] - 0.1, 0.2, 1.0], [0, 0, -1])
    assert gid == scene.table_geom
    np.testing.assert_allclose(1.0 - dist, lo[2], atol=1e-9)

    sphere = SHAPES["sphere"]
    scene = make_scene(sphere)
    d = scene.make_mj_data()
    for u in np.eye(3)[:2]:
        dist, _ = _ray(scene, d, sphere.position + u, -u)
        np.testing.assert_allclose(dist, 1.0 - sphere.radius, atol=1e-9)


def test_mesh_is_placed_as_given_and_nonconvex_warns():
    mesh = _cube_mesh(0.1, position=(0.3, 0.0, 0.5), rotation=_rot_z(0.3))
    scene = make_scene(mesh, table=False)
    d = scene.make_mj_data()
    u = mesh.rotation[:, 0]
    dist, gid = _ray(scene, d, mesh.position + u, -u)
    assert gid == scene.object_geoms[0] and scene.table_geom == -1
    np.testing.assert_allclose(dist, 0.9, atol=1e-9)
    assert scene.mj_model.geom_margin[gid] == 0
    with pytest.warns(UserWarning, match="convex"):
        make_scene(_l_mesh())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make_scene(_cube_mesh())


def test_bowl_pieces_follow_the_bowl_surface():
    bowl = S.Bowl(position=(0.1, 0.2, 0.3), rotation=_rot_z(0.7))
    scene = make_scene(bowl)
    m, d = scene.mj_model, scene.make_mj_data()
    assert 48 <= len(scene.object_geoms) <= 128
    assert np.all(m.geom_type[scene.object_geoms] == mujoco.mjtGeom.mjGEOM_BOX)
    X = bowl.sample_surface(3000, 0)
    err = _union_sdf(m, d, scene.object_geoms, X)
    assert np.abs(err).max() < BOWL_TOL
    # and every piece corner lies within the tolerance of the bowl's material
    corners = []
    for g in scene.object_geoms:
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        corners.append(d.geom_xpos[g] + (signs * m.geom_size[g]) @ d.geom_xmat[g].reshape(3, 3).T)
    assert np.abs(np.asarray(bowl.sdf_batch(np.concatenate(corners)))).max() < BOWL_TOL


def test_torus_capsules_follow_the_torus_surface():
    torus = S.Torus(0.15, 0.05, position=(0.0, 0.0, 0.05))
    scene = make_scene(torus, torus_segments=24)
    m, d = scene.mj_model, scene.make_mj_data()
    assert len(scene.object_geoms) == 24
    err = _union_sdf(m, d, scene.object_geoms, torus.sample_surface(3000, 1))
    assert np.abs(err).max() < TORUS_TOL


def test_push_into_box_contact_force_mujoco_vs_mjx():
    """Constant -x force on the probe pressed against the box face: C MuJoCo vs MJX."""
    n_steps, push = 150, 5.0
    near = make_scene(BOX, probe_start=(0.25 + 0.01 + 0.002, 0.05, 0.15))
    m = near.mj_model
    ctrl = np.zeros(m.nu)
    ctrl[near.actuator_ids[0]] = -push

    d_near = near.make_mj_data()
    d_near.ctrl[:] = ctrl
    q_far = near.home_qpos.copy()
    q_far[near.qpos_adr[0]] = 0.6  # 0.34 m from the face
    d_far = near.make_mj_data()
    d_far.qpos[:] = q_far
    mujoco.mj_forward(m, d_far)
    for _ in range(n_steps):
        mujoco.mj_step(m, d_near)
        mujoco.mj_step(m, d_far)
    f_mj, on_mj = contact_force_mj(near, d_near)
    assert on_mj and f_mj[0] > 1.0  # the box pushes the tip back, along +x
    np.testing.assert_allclose(f_mj, [push, 0, 0], atol=0.05)  # equilibrium
    f_far, on_far = contact_force_mj(near, d_far)
    assert not on_far and np.all(f_far == 0)

    mx = near.mjx_model
    d_near_x = near.make_mjx_data(ctrl=ctrl)
    d_far_x = near.make_mjx_data(qpos=q_far)

    def body(d, _):
        d = mjx.step(mx, d)
        return d, contact_force_mjx(near, mx, d)[0]

    rollout = jax.jit(lambda d: jax.lax.scan(body, d, None, length=n_steps))
    end_near, forces_near = rollout(d_near_x)
    end_far, forces_far = rollout(d_far_x)  # same shapes: no recompilation
    # same model and solver: MJX matches C MuJoCo to ~1e-9 N here; 1e-3 N leaves room for
    # platform differences
    np.testing.assert_allclose(np.asarray(forces_near[-1]), f_mj, atol=1e-3)
    np.testing.assert_allclose(np.asarray(end_near.qpos), d_near.qpos, atol=1e-6)
    assert np.all(np.asarray(forces_far) == 0)
    # pure and vmappable outside the scan as well
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), end_near, end_far)
    f_mjx, on_mjx = jax.vmap(lambda d: contact_force_mjx(near, mx, d))(both)
    np.testing.assert_allclose(np.asarray(f_mjx[0]), f_mj, atol=1e-3)
    np.testing.assert_array_equal(np.asarray(f_mjx[1]), 0.0)
    assert bool(on_mjx[0]) and not bool(on_mjx[1])
    f_disp, _ = contact_force(near, m, d_near)
    np.testing.assert_array_equal(f_disp, f_mj)


def test_far_tip_has_no_contact():
    for shape in (SHAPES["bowl"], SHAPES["torus"]):
        scene = make_scene(shape)
        d = scene.make_mj_data()
        for _ in range(20):
            mujoco.mj_step(scene.mj_model, d)
        f, on = contact_force_mj(scene, d)
        assert not on and np.all(f == 0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="robot"):
        make_scene(BOX, "hand")
    with pytest.raises(ValueError, match="probe_start"):
        make_scene(BOX, probe_start=(1.0, 2.0))
    with pytest.raises(ValueError, match="unsupported shape"):
        make_scene(object.__new__(S.Shape))
    with pytest.raises(ValueError, match="positive"):
        make_scene(BOX, tip_radius=0.0)


def test_old_module_paths_reexport_the_physics_names():
    """jaxgpis.sim.scenes / rollout / rollout_c / arm / _rollout_core are shims over
    jaxgpis.sim.physics: every name they had is still there and is the same object."""
    import importlib

    import jaxgpis.sim as sim
    from jaxgpis.sim import physics
    from jaxgpis.sim.physics import arm as arm_mod
    from jaxgpis.sim.physics import c_loop, config, core, mjx_loop, objects, result, scene
    from jaxgpis.sim.physics import sensing as sens

    where = {
        "scenes": {
            scene: "DEEP_CHAIN_COMPILER_OPTIONS Scene make_scene",
            objects: "bowl_pieces torus_capsules",
            sens: "contact_force contact_force_mj contact_force_mjx tip_position",
        },
        "rollout": {
            config: "IK_EVERY SLOW_EVERY RolloutConfig probe_controller_params stack_configs",
            core: "filter_force ik_refs pd robot_of slow_init slow_tick",
            mjx_loop: "ARM_CPU_COMPILER_OPTIONS batch_rollout compiler_options rollout "
            "rollout_fn stats_update",
            result: "DIVERGED NO_CONTACT OK STATUS_NAMES RolloutResult add_metrics",
            sens: "tip_contact_mjx",
        },
        "rollout_c": {c_loop: "rollout_c", sens: "tip_contact_mj", result: "RolloutResult"},
        "arm": {
            arm_mod: "ArmKinematics approach_direction arm_controller_params arm_ik "
            "arm_kinematics first_surface_point forward_kinematics",
            config: "arm_config",
        },
        "_rollout_core": {
            config: "IK_EVERY SLOW_EVERY RolloutConfig probe_controller_params",
            core: "Robot Slow acquisition_of filter_force gp_params ik_refs normal_estimate pd "
            "robot_of slow_init slow_tick",
            result: "DIVERGED NO_CONTACT OK STATUS_NAMES",
        },
    }
    for old, homes in where.items():
        shim = importlib.import_module(f"jaxgpis.sim.{old}")
        names = [n for names in homes.values() for n in names.split()]
        assert sorted(shim.__all__) == sorted(names), old
        for mod, ns in homes.items():
            for n in ns.split():
                assert getattr(shim, n) is getattr(mod, n), (old, n)
    assert importlib.import_module("jaxgpis.sim.scenes").Robot is scene.RobotName
    for n in sim.__all__:  # the lazy names of jaxgpis.sim
        assert getattr(sim, n) is getattr(physics, n)
