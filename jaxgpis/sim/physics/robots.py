"""MJCF of the robots and the arm's build-time IK (only the tip sphere collides, so contact forces
are exactly the forces on the tip; every robot body has ``gravcomp="1"``).

* ``"probe"`` (paper sec. VII-A): a sphere-tipped rod that translates and rotates freely: 3 slide
  joints (world x, y, z; ``qpos[:3]`` is the tip centre in world coordinates) then 3 hinges about
  the tip centre (axes x, y, z of a base frame whose +z is the rod, pointing away from the object
  at home, so the Euler-angle singularity (middle hinge at +-90 deg) is far from the home pose).
  Six hinge/slide joints instead of a free joint: ``qpos`` has no quaternion, every joint gets a
  plain torque motor and the controller's generic n-joint IK, joint limits and PD apply unchanged.
* ``"arm"``: a 7-joint arm with Franka-Panda kinematics and joint limits, capsule links, a ball at
  the end of a short stick; its home pose is solved by :func:`arm_home_ik` at build time.
"""

from __future__ import annotations

import mujoco
import numpy as np

from jaxgpis.sim.physics.mjcf import COLLIDE, NO_COLLIDE, fmt, frame_to_quat

__all__ = [
    "PANDA_FLANGE",
    "PANDA_HI",
    "PANDA_LO",
    "PANDA_MASS",
    "PANDA_POS",
    "PANDA_QUAT",
    "PANDA_READY",
    "PANDA_TORQUE",
    "arm_home_ik",
    "arm_xml",
    "probe_xml",
]

# Franka Panda: body offsets and quaternions of link1..link7 (menagerie / Craig DH), joint limits
# [rad], link masses [kg], torque limits [N m] and the "ready" pose (the IK's start).
PANDA_POS = [
    (0, 0, 0.333),
    (0, 0, 0),
    (0, -0.316, 0),
    (0.0825, 0, 0),
    (-0.0825, 0.384, 0),
    (0, 0, 0),
    (0.088, 0, 0),
]
_S = 0.7071067811865476  # sqrt(1/2)
PANDA_QUAT = [
    (1, 0, 0, 0),
    (_S, -_S, 0, 0),
    (_S, _S, 0, 0),
    (_S, _S, 0, 0),
    (_S, -_S, 0, 0),
    (_S, _S, 0, 0),
    (_S, _S, 0, 0),
]
PANDA_LO = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
PANDA_HI = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
PANDA_MASS = [4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74]
PANDA_TORQUE = np.array([87.0, 87, 87, 87, 12, 12, 12])
PANDA_READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
PANDA_FLANGE = 0.107  # link7 origin to flange [m]


def probe_xml(
    start: np.ndarray,
    axis: np.ndarray,
    tip_r: float,
    length: float,
    lo: np.ndarray,
    hi: np.ndarray,
    shaft_collision: bool,
) -> str:
    """MJCF body of the probe: slides (world axes, qpos = tip position) then hinges about the tip.

    Args:
        start: (3,) home tip centre (world).
        axis: (3,) rod direction at home (from the tip outwards; needn't be unit).
        tip_r: tip sphere radius [m].
        length: rod length from the tip centre [m].
        lo, hi: (3,) slide ranges [m].
        shaft_collision: let the rod collide too.
    """
    z = axis / np.linalg.norm(axis)
    x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    quat = frame_to_quat(x, np.cross(z, x))
    slides = "\n".join(
        f'      <joint name="probe_{a}" type="slide" axis="{fmt(np.eye(3)[i])}"'
        f' ref="{start[i]:.10g}" range="{lo[i]:.10g} {hi[i]:.10g}" armature="0.1" damping="2"/>'
        for i, a in enumerate("xyz")
    )
    hinges = "\n".join(
        f'        <joint name="probe_r{a}" type="hinge" axis="{fmt(np.eye(3)[i])}"'
        f' range="-3.14159 3.14159" armature="0.01" damping="0.05"/>'
        for i, a in enumerate("xyz")
    )
    shaft = COLLIDE if shaft_collision else NO_COLLIDE
    return f"""    <body name="probe_base" pos="{fmt(start)}" gravcomp="1">
      <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
{slides}
      <body name="probe" quat="{fmt(quat)}" gravcomp="1">
{hinges}
        <geom name="tip" type="sphere" size="{tip_r:.10g}" mass="0.1" class="env" {COLLIDE}
              rgba="0.9 0.1 0.1 1"/>
        <geom name="shaft" type="capsule" size="{0.8 * tip_r:.10g}"
              fromto="0 0 {tip_r:.10g} 0 0 {length:.10g}" mass="0.4" class="env" {shaft}
              rgba="0.9 0.2 0.2 1"/>
        <site name="tip" pos="0 0 0" size="{0.5 * tip_r:.10g}"/>
      </body>
    </body>"""


def arm_xml(base: np.ndarray, yaw: float, tip_r: float, stick: float) -> str:
    """MJCF body of the Panda-like 7-joint arm; link capsules collide with nothing, the ball does.

    Args:
        base: (3,) base position (world).
        yaw: base rotation about world z [rad].
        tip_r: ball radius [m].
        stick: flange-to-ball-centre distance [m].
    """
    lines = [
        f'    <body name="link0" pos="{fmt(base)}" euler="0 0 {yaw:.10g}">',
        f'      <geom type="cylinder" size="0.07 0.03" pos="0 0 0.03" {NO_COLLIDE}'
        ' rgba="0.9 0.9 0.9 1"/>',
    ]
    for k in range(7):
        ind = "  " * (k + 3)
        nxt = np.array(PANDA_POS[k + 1]) if k < 6 else np.array([0.0, 0.0, PANDA_FLANGE])
        lines.append(
            f'{ind}<body name="link{k + 1}" pos="{fmt(PANDA_POS[k])}" '
            f'quat="{fmt(PANDA_QUAT[k])}" gravcomp="1">'
        )
        lines.append(
            f'{ind}  <joint name="joint{k + 1}" type="hinge" axis="0 0 1" '
            f'range="{PANDA_LO[k]:.10g} {PANDA_HI[k]:.10g}" armature="0.1" '
            'damping="1"/>'
        )
        shape = (
            f'type="capsule" size="0.05" fromto="0 0 0 {fmt(nxt)}"'
            if np.linalg.norm(nxt) > 1e-9
            else 'type="sphere" size="0.06"'
        )
        lines.append(
            f'{ind}  <geom {shape} mass="{PANDA_MASS[k]}" {NO_COLLIDE} rgba="0.9 0.9 0.9 1"/>'
        )
    ind = "  " * 10
    c = PANDA_FLANGE + stick
    lines += [
        f'{ind}<geom name="stick" type="capsule" size="{0.5 * tip_r:.10g}" '
        f'fromto="0 0 {PANDA_FLANGE:.10g} 0 0 {c - tip_r:.10g}" mass="0.1" {NO_COLLIDE}/>',
        f'{ind}<geom name="tip" type="sphere" size="{tip_r:.10g}" pos="0 0 {c:.10g}" mass="0.05"'
        f' class="env" {COLLIDE} rgba="0.9 0.1 0.1 1"/>',
        f'{ind}<site name="tip" pos="0 0 {c:.10g}" size="{0.5 * tip_r:.10g}"/>',
    ]
    lines += ["  " * (k + 3) + "</body>" for k in reversed(range(7))] + ["    </body>"]
    return "\n".join(lines)


def arm_home_ik(m: mujoco.MjModel, site: int, target: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """Home pose of the arm: damped least squares for the tip position, stick (site z) down.

    Args:
        m: the compiled model (the arm's joints are ``qpos[:7]``).
        site: tip site id.
        target: (3,) tip centre to reach (world).
        q0: (7,) start configuration.

    Returns:
        (7,) joint angles, kept 0.05 rad inside the joint limits.

    Raises:
        ValueError: if the target is out of reach (position error > 1 mm).
    """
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
        q = np.clip(q + dq, PANDA_LO + 0.05, PANDA_HI - 0.05)
    if np.linalg.norm(e[:3]) > 1e-3:
        err = np.linalg.norm(e[:3])
        raise ValueError(f"arm home target {target} is out of reach (error {err:.3g} m)")
    return q
