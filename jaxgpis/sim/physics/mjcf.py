"""MJCF text pieces shared by the object and robot builders: number formatting, frames as
quaternions, the collision bits and the document around the bodies.

Collision bits (``contype`` / ``conaffinity``): the tip (and optionally the probe's shaft) and the
environment (object, table) carry both bits; robot links carry none. Static geoms never collide
with each other (same weld body), so only robot-vs-environment pairs remain.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

__all__ = ["COLLIDE", "NO_COLLIDE", "fmt", "frame_to_quat", "mat2quat", "mjcf_document"]

#: Attributes of a geom that collides with the other side (robot tip <-> environment).
COLLIDE = 'contype="1" conaffinity="1"'
#: Attributes of a geom that collides with nothing.
NO_COLLIDE = 'contype="0" conaffinity="0"'


def fmt(v: Any) -> str:
    """Space-separated numbers of ``v`` (any shape) with 10 significant digits."""
    return " ".join(f"{float(x):.10g}" for x in np.ravel(v))


def mat2quat(R: np.ndarray) -> np.ndarray:
    """(4,) MuJoCo quaternion (w, x, y, z) of a (3, 3) rotation matrix."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def frame_to_quat(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(4,) quaternion of the rotation with columns x, y, x cross y ((3,) orthonormal x, y)."""
    return mat2quat(np.stack([x, y, np.cross(x, y)], axis=1))


def mjcf_document(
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
    """The whole MJCF model around the worldbody ``body`` and the ``actuators``.

    Euler integration, Newton solver, pyramidal cones, dense Jacobians; condim 3 contacts with
    margin 0 and sliding ``friction``; the ``env`` class carries ``solref``/``solimp``; the MJX
    broad phase keeps ``max_geom_pairs`` candidate pairs per collision function; ``key`` is the
    ``qpos`` of the keyframe ``"home"``.
    """
    return f"""<mujoco model="jaxgpis">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep:.10g}" integrator="Euler" solver="Newton" cone="pyramidal"
          jacobian="dense" iterations="{iterations}" ls_iterations="{ls_iterations}"/>
  <custom><numeric name="max_geom_pairs" data="{max_geom_pairs}"/></custom>
  <default>
    <geom condim="3" margin="0" friction="{friction:.10g} 0.005 0.0001"/>
    <default class="env">
      <geom solref="{fmt(solref)}" solimp="{fmt(solimp)}"/>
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
