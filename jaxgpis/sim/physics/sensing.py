"""Sensing on the tip, for C MuJoCo (``MjData``, numpy) and MJX (``mjx.Data``, jax, pure).

The tip sphere is the only robot geom that collides (see :mod:`jaxgpis.sim.physics.robots`), so
the contact forces on it are the force sensor's reading: :func:`contact_force_mj` /
:func:`contact_force_mjx` (and :func:`contact_force`, which dispatches on the data type) give the
total force; :func:`tip_contact_mj` / :func:`tip_contact_mjx` add the mean contact normal (out of
the object) and the deepest penetration, which the exploration loops use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxgpis.numerics import safe_unit

if TYPE_CHECKING:  # pragma: no cover
    from mujoco import mjx

    from jaxgpis.sim.physics.scene import Scene

__all__ = [
    "contact_force",
    "contact_force_mj",
    "contact_force_mjx",
    "tip_contact_mj",
    "tip_contact_mjx",
    "tip_position",
]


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


def tip_contact_mj(scene: Scene, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, float]:
    """Force, contact normal and penetration on the tip from C MuJoCo.

    Returns:
        (force (3,) of the environment on the tip (penetrating contacts), unit normal out of the
        object (3,) (the normalised sum of the contact normals) or zeros, deepest penetration [m]).
    """
    m, tip = scene.mj_model, scene.tip_geom
    force, nsum, f6, pen = np.zeros(3), np.zeros(3), np.zeros(6), 0.0
    for i in range(d.ncon):
        c = d.contact[i]
        if tip not in (c.geom1, c.geom2) or c.dist >= 0:
            continue
        sign = 1.0 if c.geom2 == tip else -1.0
        frame = c.frame.reshape(3, 3)
        if c.efc_address >= 0:
            mujoco.mj_contactForce(m, d, i, f6)
            force += sign * (frame.T @ f6[:3])
        nsum += sign * frame[0]
        pen = max(pen, -float(c.dist))
    nn = np.linalg.norm(nsum)
    return force, (nsum / nn if nn > 0 else nsum), pen


def tip_contact_mjx(
    scene: Scene, m: mjx.Model, d: mjx.Data
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """:func:`tip_contact_mj` for MJX: (force (3,), unit normal (3,) or zeros, penetration ()).

    Pure, jittable and vmappable; the contact slots are fixed (see :func:`contact_force_mjx`).
    """
    force, _ = contact_force_mjx(scene, m, d)
    con = d._impl.contact
    if len(con.dist) == 0:
        z = jnp.zeros(3, d.qpos.dtype)
        return force, z, jnp.zeros((), d.qpos.dtype)
    tip = scene.tip_geom
    sign = jnp.where(con.geom[:, 1] == tip, 1.0, jnp.where(con.geom[:, 0] == tip, -1.0, 0.0))
    sign = jnp.where(con.dist < 0, sign, 0.0).astype(d.qpos.dtype)
    nsum = jnp.sum(sign[:, None] * con.frame[:, 0, :], axis=0)
    pen = jnp.max(jnp.abs(sign) * jnp.maximum(-con.dist, 0.0))
    return force, safe_unit(nsum), pen
