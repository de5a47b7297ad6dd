"""MuJoCo / MJX scenes built in code: a ground-truth object, a table and a torque-driven robot.

``make_scene(shape, robot)`` writes an MJCF string (objects: :mod:`~jaxgpis.sim.physics.objects`,
robots: :mod:`~jaxgpis.sim.physics.robots`), compiles it with C MuJoCo and returns a
:class:`Scene` with the ids a controller needs. The same model runs in C MuJoCo (``mj_model``) and
in MJX (``mjx_model``, created on first access and cached: ``mjx.put_model`` costs ~0.1-1 s and
importing MJX several seconds, so scenes used only with C MuJoCo never pay for it).

Robots: ``"probe"`` (paper sec. VII-A, a sphere-tipped rod on 3 slides + 3 hinges) and ``"arm"``
(7 joints, Franka-Panda kinematics, mounted on the table beside the object; the home pose holds
the ball above the object with the stick pointing down). Only the tip sphere collides, so contact
forces are exactly the forces on the tip (:mod:`~jaxgpis.sim.physics.sensing`). Gravity is on
(for the scene) but every robot body has ``gravcomp="1"`` (MuJoCo applies the exact gravity
compensation as a passive force), so the controller need not model gravity.

Collision and solver settings (chosen for MJX speed on CPU, see ``make_scene``):
collision bits leave exactly tip-vs-object and tip-vs-table pairs (links and the probe shaft
collide with nothing unless ``shaft_collision``); contacts are condim 3, friction 0.3, solref
(0.005, 1), solimp (0.9, 0.95, 0.001), margin 0; Newton solver with 6 iterations and 6 line-search
iterations, pyramidal cones, dense Jacobians, Euler integration at 1 kHz. For objects made of
many pieces MJX's broad phase keeps only the ``max_geom_pairs`` nearest pieces per collision
function (C MuJoCo checks all).

MJX on CPU: compiling a ``lax.scan`` of ``mjx.step`` takes ~10-25 s; arm rollouts use
``mjx_loop.ARM_CPU_COMPILER_OPTIONS`` (= :data:`DEEP_CHAIN_COMPILER_OPTIONS`) to be fast.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import TYPE_CHECKING, Any, Literal

import mujoco
import numpy as np

from jaxgpis.sim.physics import sensing
from jaxgpis.sim.physics.mjcf import COLLIDE, fmt, mjcf_document
from jaxgpis.sim.physics.objects import SUPPORTED_SHAPES, object_xml
from jaxgpis.sim.physics.robots import PANDA_READY, PANDA_TORQUE, arm_home_ik, arm_xml, probe_xml

if TYPE_CHECKING:  # pragma: no cover
    from mujoco import mjx

__all__ = ["DEEP_CHAIN_COMPILER_OPTIONS", "RobotName", "Scene", "make_scene"]

#: The robots :func:`make_scene` builds.
RobotName = Literal["probe", "arm"]

#: XLA options for compiling MJX rollouts of the arm on CPU, as in
#: ``jax.jit(f).lower(d).compile(compiler_options=DEEP_CHAIN_COMPILER_OPTIONS)``. XLA:CPU's new
#: fusion emitters run ``mjx.step`` of the 8-deep arm ~100x slower inside nested loops (21 vs
#: 6,585 env-steps/s for one run; fusion off entirely: 272). Used for all arm rollouts, batched
#: or not (``rollout.ARM_CPU_COMPILER_OPTIONS``).
DEEP_CHAIN_COMPILER_OPTIONS: dict[str, bool] = {"xla_cpu_use_fusion_emitters": False}


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A compiled scene and the ids a controller needs.

    Attributes:
        mj_model: the compiled C MuJoCo model.
        xml: the MJCF string it was compiled from.
        shape: the ground-truth shape (``jaxgpis.shapes``).
        robot: ``"probe"`` or ``"arm"``.
        tip_site: site id at the tip sphere centre.
        tip_radius: tip sphere radius [m].
        tip_geom: geom id of the tip sphere (the only robot geom that collides by default).
        object_geoms: (k,) geom ids that make up the object.
        table_geom: geom id of the table, or -1 without a table.
        qpos_adr: (n,) qpos addresses of the robot joints.
        dof_adr: (n,) dof (qvel) addresses of the robot joints.
        n_joints: n, the number of robot joints (6 for the probe, 7 for the arm).
        actuator_ids: (n,) torque motor ids, one per joint, in joint order (gear 1).
        q_min: (n,) lower joint limits.
        q_max: (n,) upper joint limits.
        home_qpos: (nq,) home configuration (also the keyframe ``"home"``). Start from it
            (``make_mj_data`` / ``make_mjx_data``): the model's ``qpos0`` is the home pose for the
            probe but the zero pose for the arm, which violates the arm's joint-4 limit.
    """

    mj_model: mujoco.MjModel
    xml: str
    shape: Any
    robot: str
    tip_site: int
    tip_radius: float
    tip_geom: int
    object_geoms: np.ndarray
    table_geom: int
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    n_joints: int
    actuator_ids: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    home_qpos: np.ndarray

    @functools.cached_property
    def mjx_model(self) -> mjx.Model:
        """The MJX model (``mjx.put_model(mj_model)``), created on first access and cached."""
        from mujoco import mjx

        return mjx.put_model(self.mj_model)

    def make_mj_data(self) -> mujoco.MjData:
        """A fresh ``MjData`` at the home pose, with ``mj_forward`` applied."""
        d = mujoco.MjData(self.mj_model)
        d.qpos[:] = self.home_qpos
        mujoco.mj_forward(self.mj_model, d)
        return d

    def make_mjx_data(self, qpos: Any = None, qvel: Any = None, ctrl: Any = None) -> mjx.Data:
        """A fresh ``mjx.Data`` (home pose unless ``qpos`` is given), committed to the device.

        Every leaf is ``jax.device_put`` to the default device, so datas made here share one
        compiled program: a jitted function recompiles when the committed-ness of its inputs
        changes (e.g. after ``d.replace(ctrl=jnp.asarray(...))``; ``jax.device_put`` such data
        onto ``jax.devices()[0]`` again). Positions derived from ``qpos`` (``site_xpos``, ...)
        are filled in by the first step.
        """
        import jax
        from mujoco import mjx

        fields = {"qpos": self.home_qpos if qpos is None else qpos}
        if qvel is not None:
            fields["qvel"] = qvel
        if ctrl is not None:
            fields["ctrl"] = ctrl
        d = mjx.make_data(self.mj_model)
        d = d.replace(**{k: jax.numpy.asarray(v, getattr(d, k).dtype) for k, v in fields.items()})
        return jax.device_put(d, jax.devices()[0])

    def tip_position(self, d: Any) -> Any:
        """(3,) tip centre in world frame, from ``MjData`` or ``mjx.Data`` (``site_xpos``)."""
        return sensing.tip_position(self, d)


def make_scene(
    shape: Any,
    robot: RobotName = "probe",
    *,
    table: bool = True,
    timestep: float = 0.001,
    tip_radius: float = 0.01,
    probe_start: Any = None,
    probe_length: float = 0.3,
    shaft_collision: bool = False,
    arm_base: Any = None,
    arm_home_height: float = 0.15,
    arm_home_offset: Any = (0.0, 0.0),
    arm_stick: float = 0.1,
    torus_segments: int = 24,
    bowl_rings: int = 5,
    friction: float = 0.3,
    solref: tuple[float, float] = (0.005, 1.0),
    solimp: tuple[float, float, float] = (0.9, 0.95, 0.001),
    iterations: int = 6,
    ls_iterations: int = 6,
    max_geom_pairs: int = 8,
) -> Scene:
    """Builds the MJCF scene for a ground-truth shape and a robot, and compiles it.

    Args:
        shape: a ``jaxgpis.shapes`` object (Box, Sphere, Cylinder, Ellipsoid, Torus, Bowl, Mesh).
        robot: ``"probe"`` (6-dof sphere-tipped rod, paper sec. VII-A) or ``"arm"`` (7-dof arm).
        table: put a table top under the object, at the object's lowest point.
        timestep: simulation step [s] (the paper's inner control loop runs at 1 kHz).
        tip_radius: radius of the tip sphere [m].
        probe_start: (3,) home tip centre; default 0.3 m beyond the object's +x bound, level
            with its centre. The rod points away from the object centre.
        probe_length: rod length from the tip centre [m].
        shaft_collision: let the probe's rod collide too (its contacts are not in the tip force).
        arm_base: (3,) arm base position; default 0.55 m in -x of the object centre, on the table.
        arm_home_height: home clearance of the ball's lowest point above the object top [m].
        arm_home_offset: (2,) horizontal offset of the arm's home tip position from the object
            centre [m] (e.g. above a bowl's rim, for an approach straight down onto it).
        arm_stick: flange-to-ball-centre distance [m].
        torus_segments: capsules in a Torus.
        bowl_rings: rings of boxes along a Bowl's meridian (5: 93 pieces, 6: 129 for the
            default bowl).
        friction: sliding friction coefficient (low, for sliding).
        solref: contact (timeconst, dampratio); timeconst >= 2 timestep for stability.
        solimp: contact impedance (dmin, dmax, width).
        iterations: Newton solver iterations; with nv <= 7 and few contacts Newton converges in
            2-4, so 6 is accurate and keeps MJX's fixed-length loops short.
        ls_iterations: line-search iterations.
        max_geom_pairs: MJX broad phase: candidate pairs kept per collision function (pieces
            nearest the tip); irrelevant for single-geom objects.

    Returns:
        The compiled :class:`Scene`.
    """
    if not isinstance(shape, SUPPORTED_SHAPES):
        raise ValueError(f"unsupported shape type {type(shape).__name__}")
    if robot not in ("probe", "arm"):
        raise ValueError(f'robot must be "probe" or "arm", got {robot!r}')
    if not tip_radius > 0 or not timestep > 0:
        raise ValueError("tip_radius and timestep must be positive")
    if not torus_segments >= 3 or not bowl_rings >= 1:
        raise ValueError("torus_segments must be >= 3 and bowl_rings >= 1")
    lo_b, hi_b = shape.bounds(0.0)
    center = 0.5 * (lo_b + hi_b)
    asset, obj = object_xml(shape, torus_segments, bowl_rings)
    parts = [obj]
    z_table = float(lo_b[2])

    if robot == "probe":
        start = (
            np.array([hi_b[0] + 0.3, center[1], center[2]])
            if probe_start is None
            else np.asarray(probe_start, dtype=np.float64)
        )
        if start.shape != (3,):
            raise ValueError(f"probe_start must be (3,), got {start.shape}")
        axis = start - center
        axis = axis if np.linalg.norm(axis) > 1e-9 else np.array([0.0, 0.0, 1.0])
        reach = np.abs(start - center).max() + 0.5
        lo_q = np.minimum(lo_b - 1.0, center - reach)
        hi_q = np.maximum(hi_b + 1.0, center + reach)
        parts.append(probe_xml(start, axis, tip_radius, probe_length, lo_q, hi_q, shaft_collision))
        limits = [(500.0, "probe_" + a) for a in "xyz"] + [(50.0, "probe_r" + a) for a in "xyz"]
        home = np.concatenate([start, np.zeros(3)])
        extent = [lo_b[:2], hi_b[:2]]
    else:
        base = (
            np.array([center[0] - 0.55, center[1], z_table])
            if arm_base is None
            else np.asarray(arm_base, dtype=np.float64)
        )
        yaw = float(np.arctan2(center[1] - base[1], center[0] - base[0]))
        parts.append(arm_xml(base, yaw, tip_radius, arm_stick))
        limits = [(2 * t, f"joint{k + 1}") for k, t in enumerate(PANDA_TORQUE)]
        home = PANDA_READY.copy()
        extent = [np.minimum(lo_b[:2], base[:2] - 0.15), np.maximum(hi_b[:2], base[:2] + 0.15)]

    if table:
        lo_t, hi_t = extent[0] - 0.3, extent[1] + 0.3
        c = np.array([*(0.5 * (lo_t + hi_t)), z_table - 0.025])
        size = np.array([*(0.5 * (hi_t - lo_t)), 0.025])
        parts.append(
            f'    <geom name="table" type="box" pos="{fmt(c)}" size="{fmt(size)}" '
            f'class="env" {COLLIDE} rgba="0.5 0.5 0.55 1"/>'
        )
    actuators = "\n".join(
        f'    <motor name="m_{j}" joint="{j}" gear="1" ctrlrange="{-u:.10g} {u:.10g}"/>'
        for u, j in limits
    )

    def build(home_q: np.ndarray) -> tuple[str, mujoco.MjModel]:
        xml = mjcf_document(
            "\n".join(parts),
            asset,
            timestep,
            iterations,
            ls_iterations,
            friction,
            solref,
            solimp,
            max_geom_pairs,
            actuators,
            fmt(home_q),
        )
        return xml, mujoco.MjModel.from_xml_string(xml)

    xml, m = build(home)
    tip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
    if robot == "arm":
        off = np.asarray(arm_home_offset, np.float64)
        if off.shape != (2,) or not np.all(np.isfinite(off)):
            raise ValueError(f"arm_home_offset must be a finite (2,) vector, got {off}")
        target = np.array(
            [center[0] + off[0], center[1] + off[1], hi_b[2] + arm_home_height + tip_radius]
        )
        home = arm_home_ik(m, tip_site, target, home)
        xml, m = build(home)

    names = [j for _, j in limits]
    jid = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in names])
    obj_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
    return Scene(
        mj_model=m,
        xml=xml,
        shape=shape,
        robot=robot,
        tip_site=int(tip_site),
        tip_radius=float(tip_radius),
        tip_geom=int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "tip")),
        object_geoms=np.flatnonzero(m.geom_bodyid == obj_body),
        table_geom=int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")),
        qpos_adr=m.jnt_qposadr[jid].copy(),
        dof_adr=m.jnt_dofadr[jid].copy(),
        n_joints=len(jid),
        actuator_ids=np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"m_{j}") for j in names]
        ),
        q_min=m.jnt_range[jid, 0].copy(),
        q_max=m.jnt_range[jid, 1].copy(),
        home_qpos=np.asarray(home, dtype=np.float64).copy(),
    )
