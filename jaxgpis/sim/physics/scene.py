"""MuJoCo / MJX scenes built in code: a ground-truth object, a table and a torque-driven robot.

``make_scene(shape, robot)`` writes an MJCF string, compiles it with C MuJoCo and returns a
:class:`Scene` with the ids a controller needs. The same model runs in C MuJoCo (``mj_model``) and
in MJX (``mjx_model``, created on first access and cached: ``mjx.put_model`` costs ~0.1-1 s and
importing MJX several seconds, so scenes used only with C MuJoCo never pay for it).

Robots (only the tip sphere collides, so contact forces are exactly the forces on the tip):

* ``"probe"`` (paper sec. VII-A): a sphere-tipped rod that translates and rotates freely: 3 slide
  joints (world x, y, z; ``qpos[:3]`` is the tip centre in world coordinates) then 3 hinges about
  the tip centre (axes x, y, z of a base frame whose +z is the rod, pointing away from the object
  at home, so the Euler-angle singularity (middle hinge at +-90 deg) is far from the home pose).
  Six hinge/slide joints instead of a free joint: ``qpos`` has no quaternion, every joint gets a
  plain torque motor and the controller's generic n-joint IK, joint limits and PD apply unchanged.
* ``"arm"``: a 7-joint arm with Franka-Panda kinematics and joint limits, capsule links, a ball at
  the end of a short stick, mounted on the table beside the object; the home pose (solved by IK at
  build time) holds the ball above the object with the stick pointing down.

Gravity is on (for the scene) but every robot body has ``gravcomp="1"`` (MuJoCo applies the
exact gravity compensation as a passive force), so the controller need not model gravity.

Objects are static geoms of one body at ``shape.position`` / ``shape.rotation``: Box, Sphere,
Ellipsoid and Cylinder as primitives; Torus as a ring of ``torus_segments`` capsules; Bowl as
``bowl_rings`` rings of thin boxes tiling the shell along its meridian (93 pieces by default);
Mesh as a mesh geom, which MuJoCo and MJX collide as its convex hull (a warning is issued for a
non-convex mesh).

Collision and solver settings (chosen for MJX speed on CPU, see ``make_scene``):
collision bits leave exactly tip-vs-object and tip-vs-table pairs (links and the probe shaft
collide with nothing unless ``shaft_collision``); contacts are condim 3, friction 0.3, solref
(0.005, 1), solimp (0.9, 0.95, 0.001), margin 0; Newton solver with 6 iterations and 6 line-search
iterations, pyramidal cones, dense Jacobians, Euler integration at 1 kHz. For objects made of
many pieces MJX's broad phase keeps only the ``max_geom_pairs`` nearest pieces per collision
function (C MuJoCo checks all).

MJX on CPU: compiling a ``lax.scan`` of ``mjx.step`` takes ~10-25 s; arm rollouts use
``rollout.ARM_CPU_COMPILER_OPTIONS`` (= :data:`DEEP_CHAIN_COMPILER_OPTIONS`) to be fast.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from typing import TYPE_CHECKING, Any, Literal

import mujoco
import numpy as np

from jaxgpis import shapes as _shapes

if TYPE_CHECKING:  # pragma: no cover
    import jax
    from mujoco import mjx

__all__ = [
    "DEEP_CHAIN_COMPILER_OPTIONS",
    "Scene",
    "make_scene",
    "tip_position",
    "contact_force",
    "contact_force_mj",
    "contact_force_mjx",
    "bowl_pieces",
    "torus_capsules",
]

Robot = Literal["probe", "arm"]

#: XLA options for compiling MJX rollouts of the arm on CPU, as in
#: ``jax.jit(f).lower(d).compile(compiler_options=DEEP_CHAIN_COMPILER_OPTIONS)``. XLA:CPU's new
#: fusion emitters run ``mjx.step`` of the 8-deep arm ~100x slower inside nested loops (21 vs
#: 6,585 env-steps/s for one run; fusion off entirely: 272). Used for all arm rollouts, batched
#: or not (``rollout.ARM_CPU_COMPILER_OPTIONS``).
DEEP_CHAIN_COMPILER_OPTIONS: dict[str, bool] = {"xla_cpu_use_fusion_emitters": False}

# contype / conaffinity: the tip (and optionally the shaft) carries both bits, the environment
# carries both bits too; robot links carry none. Static geoms never collide with each other
# (same weld body), so only robot-vs-environment pairs remain.
_COLLIDE = 'contype="1" conaffinity="1"'
_NO_COLLIDE = 'contype="0" conaffinity="0"'

# Franka Panda: body offsets and quaternions of link1..link7 (menagerie / Craig DH), joint limits
# [rad], link masses [kg] and torque limits [N m].
_PANDA_POS = [
    (0, 0, 0.333),
    (0, 0, 0),
    (0, -0.316, 0),
    (0.0825, 0, 0),
    (-0.0825, 0.384, 0),
    (0, 0, 0),
    (0.088, 0, 0),
]
_S = 0.7071067811865476
_PANDA_QUAT = [
    (1, 0, 0, 0),
    (_S, -_S, 0, 0),
    (_S, _S, 0, 0),
    (_S, _S, 0, 0),
    (_S, -_S, 0, 0),
    (_S, _S, 0, 0),
    (_S, _S, 0, 0),
]
_PANDA_LO = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
_PANDA_HI = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
_PANDA_MASS = [4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74]
_PANDA_TORQUE = np.array([87.0, 87, 87, 87, 12, 12, 12])
_PANDA_READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
_FLANGE = 0.107  # link7 origin to flange [m]
_SUPPORTED = (
    _shapes.Box,
    _shapes.Sphere,
    _shapes.Ellipsoid,
    _shapes.Cylinder,
    _shapes.Torus,
    _shapes.Bowl,
    _shapes.Mesh,
)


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
        return tip_position(self, d)


def tip_position(scene: Scene, d: Any) -> Any:
    """(3,) world position of the tip centre for ``MjData`` (numpy) or ``mjx.Data`` (jax)."""
    return d.site_xpos[scene.tip_site]


def contact_force_mj(
    scene: Scene, d: mujoco.MjData, threshold: float = 1.0
) -> tuple[np.ndarray, bool]:
    """Total contact force on the tip from C MuJoCo (``mujoco.mj_contactForce``).

    Args:
        scene: the scene (its ``mj_model`` is used).
        d: data after ``mj_step`` / ``mj_forward``.
        threshold: contact is reported when the force norm exceeds this [N] (paper: 1 N).

    Returns:
        (force, in_contact): (3,) force exerted by the environment on the tip, world frame, summed
        over all tip contacts; and ``norm(force) > threshold``.
    """
    m, tip = scene.mj_model, scene.tip_geom
    total, f6 = np.zeros(3), np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        if c.efc_address < 0 or tip not in (c.geom1, c.geom2):
            continue
        mujoco.mj_contactForce(m, d, i, f6)
        f = c.frame.reshape(3, 3).T @ f6[:3]  # frame rows: normal, tangent 1, tangent 2
        total += f if c.geom2 == tip else -f  # f acts on geom2 (normal points geom1 -> geom2)
    return total, bool(np.linalg.norm(total) > threshold)


def contact_force_mjx(
    scene: Scene, m: mjx.Model, d: mjx.Data, threshold: float = 1.0
) -> tuple[jax.Array, jax.Array]:
    """Total contact force on the tip from MJX; pure, jittable and vmappable.

    Contacts live in fixed slots (``d._impl.contact``); a slot counts when it penetrates
    (``dist < 0``) and involves the tip geom. Each slot's wrench comes from
    ``mujoco.mjx._src.support.contact_force`` (rotated to world by the contact frame).

    Args:
        scene: the scene (supplies the tip geom id).
        m: the MJX model.
        d: MJX data after ``mjx.step`` / ``mjx.forward``.
        threshold: contact threshold on the force norm [N].

    Returns:
        (force, in_contact): (3,) world force of the environment on the tip, and a bool scalar.
    """
    import jax.numpy as jnp
    from mujoco.mjx._src import support

    con = d._impl.contact
    ncon = len(con.efc_address)  # static: the number of contact slots
    if ncon == 0:
        force = jnp.zeros(3, d.qpos.dtype)
        return force, jnp.asarray(False)
    f = jnp.stack([support.contact_force(m, d, i, to_world_frame=True)[:3] for i in range(ncon)])
    geom = con.geom
    tip = scene.tip_geom
    sign = jnp.where(geom[:, 1] == tip, 1.0, jnp.where(geom[:, 0] == tip, -1.0, 0.0))
    sign = jnp.where(con.dist < 0, sign, 0.0).astype(f.dtype)
    force = jnp.sum(sign[:, None] * f, axis=0)
    return force, jnp.linalg.norm(force) > threshold


def contact_force(scene: Scene, m: Any, d: Any, threshold: float = 1.0) -> tuple[Any, Any]:
    """Dispatches to :func:`contact_force_mj` (``MjData``) or :func:`contact_force_mjx`."""
    if isinstance(d, mujoco.MjData):
        return contact_force_mj(scene, d, threshold)
    return contact_force_mjx(scene, m, d, threshold)


# ---------------------------------------------------------------------------------------------
# object geometry


def _fmt(v: Any) -> str:
    return " ".join(f"{float(x):.10g}" for x in np.ravel(v))


def _mat2quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def _frame_to_quat(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Quaternion of the proper rotation with columns x, y, x cross y."""
    return _mat2quat(np.stack([x, y, np.cross(x, y)], axis=1))


def torus_capsules(major_radius: float, n: int) -> np.ndarray:
    """(n, 2, 3) body-frame capsule end points approximating a torus centre circle.

    The polygon's vertices lie at radius ``2 R / (1 + cos(pi / n))``, so vertices and chord
    midpoints straddle the circle: the radial error is at most ``R (1 - cos(pi / n)) / 2`` per side
    (0.65 mm for R = 0.15 m, n = 24).
    """
    rv = 2 * major_radius / (1 + np.cos(np.pi / n))
    t = 2 * np.pi * np.arange(n + 1) / n
    p = np.stack([rv * np.cos(t), rv * np.sin(t), np.zeros_like(t)], axis=1)
    return np.stack([p[:-1], p[1:]], axis=1)


def bowl_pieces(bowl: Any, rings: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thin boxes tiling a Bowl's shell (body frame), for any wall profile.

    A square pole piece plus ``rings`` rings of boxes (staggered) along the mid-surface meridian
    (``bowl.meridian``). The rings are spaced in arc length with density ``sqrt(kappa)``,
    ``kappa`` the larger principal curvature, so the flat boxes' sagitta is about even (uniform
    for the spherical cap; ~2x narrower near the ellipse's vertical rim than at its bottom); the
    pole piece takes half a ring's share. A ring of meridian length ``ds`` holds
    ``round(pi / arctan(w / rho_max))`` pieces of half width ``w = ds sqrt(kappa_m / kappa_p) / 2``
    at its widest radius ``rho_max`` (``kappa_m`` and ``kappa_p = n_rho / rho`` the meridian and
    parallel curvatures: even sagitta both ways). Each box is ``thickness`` thick, tangent to the
    mid-surface at the ring's arc midpoint and moved inwards by half its sagitta, so its flat
    faces stay within about ``+-sagitta / 2`` of the curved faces; neighbours overlap slightly to
    close the seams.

    Returns:
        (centres (k, 3), quaternions (k, 4), half sizes (k, 3)).
    """
    tau = bowl.thickness / 2
    pts, nrm, kap_m = bowl.meridian(np.linspace(0.0, 1.0, 4097))
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    rho = pts[:, 0]
    kap_p = np.where(rho > 1e-12, nrm[:, 0] / np.where(rho > 1e-12, rho, 1.0), kap_m)
    kap_p[0] = kap_m[0]  # the pole is an umbilic
    dens = np.sqrt(np.maximum(kap_m, kap_p))
    warp = np.r_[0.0, np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(arc))]
    edges = np.interp(np.r_[0.0, np.arange(rings + 1) + 0.5] / (rings + 0.5), warp / warp[-1], arc)

    def at(s: float) -> tuple[np.ndarray, ...]:
        """Mid point, outward normal (rho, z) and both curvatures at arc length s."""
        p = np.array([np.interp(s, arc, pts[:, i]) for i in range(2)])
        n = np.array([np.interp(s, arc, nrm[:, i]) for i in range(2)])
        return p, n / np.linalg.norm(n), np.interp(s, arc, kap_m), np.interp(s, arc, kap_p)

    def turn(s0: float, s1: float) -> float:  # angle between the normals at two arc lengths
        return float(np.arccos(np.clip(at(s0)[1] @ at(s1)[1], -1.0, 1.0)))

    pos, quat, size = [], [], []

    def add(s: float, theta: float, hx: float, hy: float) -> None:
        (r, z), (n_r, n_z), km, kp = at(s)
        ct, st = np.cos(theta), np.sin(theta)
        normal = np.array([n_r * ct, n_r * st, n_z])  # outward
        e_s = np.array([-n_z * ct, -n_z * st, n_r])  # meridian, towards the rim
        e_theta = np.array([-st, ct, 0.0])
        sag = (km * hx * hx + kp * hy * hy) / 2
        pos.append(np.array([r * ct, r * st, z]) - sag / 2 * normal)
        quat.append(_frame_to_quat(e_s, e_theta))
        size.append([hx, hy, tau])

    h = edges[1] + 0.0005 + 2 * tau * turn(0.0, edges[1])
    add(0.0, 0.0, h, h)
    for k in range(1, rings + 1):
        s0, s1 = edges[k], edges[k + 1]
        overlap = 0.0005 + tau * turn(s0, s1)
        _, _, km, kp = at(0.5 * (s0 + s1))
        half_width = (s1 - s0) / 2 * np.sqrt(km / kp)  # even sagitta along both directions
        inside = rho[(arc >= s0) & (arc <= s1)]
        rho_max = float(np.max(np.r_[at(s0)[0][0], at(s1)[0][0], inside]))  # widest edge
        n = max(3, int(round(np.pi / np.arctan(half_width / rho_max))))
        hy = rho_max * np.tan(np.pi / n) + overlap
        for j in range(n):
            add(0.5 * (s0 + s1), 2 * np.pi * (j + 0.5 * (k % 2)) / n, (s1 - s0) / 2 + overlap, hy)
    return np.array(pos), np.array(quat), np.array(size)


def _object_xml(shape: Any, torus_n: int, bowl_rings: int) -> tuple[str, str]:
    """MJCF (asset, body) for the object: geoms named ``obj_<i>`` in body ``object``."""
    g = f'class="env" {_COLLIDE} rgba="0.8 0.6 0.3 1"'
    asset, geoms = "", []
    if isinstance(shape, _shapes.Box):
        geoms.append(f'type="box" size="{_fmt(np.asarray(shape.size) / 2)}"')
    elif isinstance(shape, _shapes.Sphere):
        geoms.append(f'type="sphere" size="{shape.radius:.10g}"')
    elif isinstance(shape, _shapes.Ellipsoid):
        geoms.append(f'type="ellipsoid" size="{_fmt(shape.radii)}"')
    elif isinstance(shape, _shapes.Cylinder):
        geoms.append(f'type="cylinder" size="{shape.radius:.10g} {shape.height / 2:.10g}"')
    elif isinstance(shape, _shapes.Torus):
        for a, b in torus_capsules(shape.major_radius, torus_n):
            geoms.append(
                f'type="capsule" size="{shape.minor_radius:.10g}" fromto="{_fmt(a)} {_fmt(b)}"'
            )
    elif isinstance(shape, _shapes.Bowl):
        for p, q, s in zip(*bowl_pieces(shape, bowl_rings), strict=True):
            geoms.append(f'type="box" size="{_fmt(s)}" pos="{_fmt(p)}" quat="{_fmt(q)}"')
    elif isinstance(shape, _shapes.Mesh):
        if not shape.is_convex:
            warnings.warn(
                "Mesh is not convex: MuJoCo and MJX collide meshes as their convex hull, so the "
                "simulated object is the hull, not the mesh (split it into convex parts instead)",
                stacklevel=3,
            )
        faces = " ".join(str(int(i)) for i in np.ravel(shape.faces))
        asset = (
            f'<asset><mesh name="object_mesh" vertex="{_fmt(shape.vertices)}" face="{faces}"/>'
            "</asset>"
        )
        geoms.append('type="mesh" mesh="object_mesh"')
    else:
        raise ValueError(f"unsupported shape type {type(shape).__name__}")
    body = "\n".join(f'      <geom name="obj_{i}" {s} {g}/>' for i, s in enumerate(geoms))
    pos, quat = _fmt(shape.position), _fmt(_mat2quat(shape.rotation))
    return asset, f'    <body name="object" pos="{pos}" quat="{quat}">\n{body}\n    </body>'


# ---------------------------------------------------------------------------------------------
# robots


def _probe_xml(
    start: np.ndarray,
    axis: np.ndarray,
    tip_r: float,
    length: float,
    lo: np.ndarray,
    hi: np.ndarray,
    shaft_collision: bool,
) -> str:
    """Probe: slides (world axes, qpos = tip position) then hinges about the tip centre."""
    z = axis / np.linalg.norm(axis)
    x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    quat = _frame_to_quat(x, np.cross(z, x))
    slides = "\n".join(
        f'      <joint name="probe_{a}" type="slide" axis="{_fmt(np.eye(3)[i])}"'
        f' ref="{start[i]:.10g}" range="{lo[i]:.10g} {hi[i]:.10g}" armature="0.1" damping="2"/>'
        for i, a in enumerate("xyz")
    )
    hinges = "\n".join(
        f'        <joint name="probe_r{a}" type="hinge" axis="{_fmt(np.eye(3)[i])}"'
        f' range="-3.14159 3.14159" armature="0.01" damping="0.05"/>'
        for i, a in enumerate("xyz")
    )
    shaft = _COLLIDE if shaft_collision else _NO_COLLIDE
    return f"""    <body name="probe_base" pos="{_fmt(start)}" gravcomp="1">
      <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
{slides}
      <body name="probe" quat="{_fmt(quat)}" gravcomp="1">
{hinges}
        <geom name="tip" type="sphere" size="{tip_r:.10g}" mass="0.1" class="env" {_COLLIDE}
              rgba="0.9 0.1 0.1 1"/>
        <geom name="shaft" type="capsule" size="{0.8 * tip_r:.10g}"
              fromto="0 0 {tip_r:.10g} 0 0 {length:.10g}" mass="0.4" class="env" {shaft}
              rgba="0.9 0.2 0.2 1"/>
        <site name="tip" pos="0 0 0" size="{0.5 * tip_r:.10g}"/>
      </body>
    </body>"""


def _arm_xml(base: np.ndarray, yaw: float, tip_r: float, stick: float) -> str:
    """Panda-like 7-joint arm; link capsules collide with nothing, the ball collides."""
    lines = [
        f'    <body name="link0" pos="{_fmt(base)}" euler="0 0 {yaw:.10g}">',
        f'      <geom type="cylinder" size="0.07 0.03" pos="0 0 0.03" {_NO_COLLIDE}'
        ' rgba="0.9 0.9 0.9 1"/>',
    ]
    for k in range(7):
        ind = "  " * (k + 3)
        nxt = np.array(_PANDA_POS[k + 1]) if k < 6 else np.array([0.0, 0.0, _FLANGE])
        lines.append(
            f'{ind}<body name="link{k + 1}" pos="{_fmt(_PANDA_POS[k])}" '
            f'quat="{_fmt(_PANDA_QUAT[k])}" gravcomp="1">'
        )
        lines.append(
            f'{ind}  <joint name="joint{k + 1}" type="hinge" axis="0 0 1" '
            f'range="{_PANDA_LO[k]:.10g} {_PANDA_HI[k]:.10g}" armature="0.1" '
            'damping="1"/>'
        )
        shape = (
            f'type="capsule" size="0.05" fromto="0 0 0 {_fmt(nxt)}"'
            if np.linalg.norm(nxt) > 1e-9
            else 'type="sphere" size="0.06"'
        )
        lines.append(
            f'{ind}  <geom {shape} mass="{_PANDA_MASS[k]}" {_NO_COLLIDE} rgba="0.9 0.9 0.9 1"/>'
        )
    ind = "  " * 10
    c = _FLANGE + stick
    lines += [
        f'{ind}<geom name="stick" type="capsule" size="{0.5 * tip_r:.10g}" '
        f'fromto="0 0 {_FLANGE:.10g} 0 0 {c - tip_r:.10g}" mass="0.1" {_NO_COLLIDE}/>',
        f'{ind}<geom name="tip" type="sphere" size="{tip_r:.10g}" pos="0 0 {c:.10g}" mass="0.05"'
        f' class="env" {_COLLIDE} rgba="0.9 0.1 0.1 1"/>',
        f'{ind}<site name="tip" pos="0 0 {c:.10g}" size="{0.5 * tip_r:.10g}"/>',
    ]
    lines += ["  " * (k + 3) + "</body>" for k in reversed(range(7))] + ["    </body>"]
    return "\n".join(lines)


def _arm_ik(m: mujoco.MjModel, site: int, target: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """Damped least squares for the tip position with the stick (site z) pointing down."""
    d = mujoco.MjData(m)
    q = q0.copy()
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for _ in range(300):
        d.qpos[:7] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jp, jr, site)
        z = d.site_xmat[site].reshape(3, 3)[:, 2]
        e = np.concatenate([target - d.site_xpos[site], np.cross(z, [0.0, 0.0, -1.0])])
        if np.linalg.norm(e) < 1e-9:
            break
        J = np.vstack([jp, jr])[:, :7]
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), e)
        q = np.clip(q + dq, _PANDA_LO + 0.05, _PANDA_HI - 0.05)
    if np.linalg.norm(e[:3]) > 1e-3:
        err = np.linalg.norm(e[:3])
        raise ValueError(f"arm home target {target} is out of reach (error {err:.3g} m)")
    return q


# ---------------------------------------------------------------------------------------------
# scene assembly


def _mjcf(
    body: str,
    asset: str,
    timestep: float,
    iterations: int,
    ls_iterations: int,
    friction: float,
    solref: tuple,
    solimp: tuple,
    max_geom_pairs: int,
    actuators: str,
    key: str,
) -> str:
    return f"""<mujoco model="jaxgpis">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep:.10g}" integrator="Euler" solver="Newton" cone="pyramidal"
          jacobian="dense" iterations="{iterations}" ls_iterations="{ls_iterations}"/>
  <custom><numeric name="max_geom_pairs" data="{max_geom_pairs}"/></custom>
  <default>
    <geom condim="3" margin="0" friction="{friction:.10g} 0.005 0.0001"/>
    <default class="env">
      <geom solref="{_fmt(solref)}" solimp="{_fmt(solimp)}"/>
    </default>
  </default>
  {asset}
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
{body}
  </worldbody>
  <actuator>
{actuators}
  </actuator>
  <keyframe><key name="home" qpos="{key}"/></keyframe>
</mujoco>
"""


def make_scene(
    shape: Any,
    robot: Robot = "probe",
    *,
    table: bool = True,
    timestep: float = 0.001,
    tip_radius: float = 0.01,
    probe_start: Any = None,
    probe_length: float = 0.3,
    shaft_collision: bool = False,
    arm_base: Any = None,
    arm_home_height: float = 0.15,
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
    if not isinstance(shape, _SUPPORTED):
        raise ValueError(f"unsupported shape type {type(shape).__name__}")
    if robot not in ("probe", "arm"):
        raise ValueError(f'robot must be "probe" or "arm", got {robot!r}')
    if not tip_radius > 0 or not timestep > 0:
        raise ValueError("tip_radius and timestep must be positive")
    if not torus_segments >= 3 or not bowl_rings >= 1:
        raise ValueError("torus_segments must be >= 3 and bowl_rings >= 1")
    lo_b, hi_b = shape.bounds(0.0)
    center = 0.5 * (lo_b + hi_b)
    asset, obj = _object_xml(shape, torus_segments, bowl_rings)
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
        parts.append(_probe_xml(start, axis, tip_radius, probe_length, lo_q, hi_q, shaft_collision))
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
        parts.append(_arm_xml(base, yaw, tip_radius, arm_stick))
        limits = [(2 * t, f"joint{k + 1}") for k, t in enumerate(_PANDA_TORQUE)]
        home = _PANDA_READY.copy()
        extent = [np.minimum(lo_b[:2], base[:2] - 0.15), np.maximum(hi_b[:2], base[:2] + 0.15)]

    if table:
        lo_t, hi_t = extent[0] - 0.3, extent[1] + 0.3
        c = np.array([*(0.5 * (lo_t + hi_t)), z_table - 0.025])
        size = np.array([*(0.5 * (hi_t - lo_t)), 0.025])
        parts.append(
            f'    <geom name="table" type="box" pos="{_fmt(c)}" size="{_fmt(size)}" '
            f'class="env" {_COLLIDE} rgba="0.5 0.5 0.55 1"/>'
        )
    actuators = "\n".join(
        f'    <motor name="m_{j}" joint="{j}" gear="1" ctrlrange="{-u:.10g} {u:.10g}"/>'
        for u, j in limits
    )

    def build(home_q: np.ndarray) -> tuple[str, mujoco.MjModel]:
        xml = _mjcf(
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
            _fmt(home_q),
        )
        return xml, mujoco.MjModel.from_xml_string(xml)

    xml, m = build(home)
    tip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
    if robot == "arm":
        target = np.array([center[0], center[1], hi_b[2] + arm_home_height + tip_radius])
        home = _arm_ik(m, tip_site, target, home)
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
