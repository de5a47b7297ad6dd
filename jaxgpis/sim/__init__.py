"""Simulation, in two separate halves:

* the idealised sliding explorer (:mod:`jaxgpis.sim.kinematic`: no physics, the tip moves along
  the true surface), and
* the MuJoCo / MJX physics side (:mod:`jaxgpis.sim.physics`, needs the ``sim`` extra: mujoco +
  mujoco-mjx 3.17.0): scenes, sensing, the arm, and the closed exploration loop in MJX and in C
  MuJoCo.

``jaxgpis.sim.scenes``, ``rollout``, ``rollout_c``, ``arm`` and ``_rollout_core`` are
compatibility shims over :mod:`jaxgpis.sim.physics`. The scene names below are imported lazily so
that ``import jaxgpis.sim`` works without MuJoCo.
"""

_SCENE_NAMES = (
    "DEEP_CHAIN_COMPILER_OPTIONS",
    "Scene",
    "bowl_pieces",
    "contact_force",
    "contact_force_mj",
    "contact_force_mjx",
    "make_scene",
    "tip_position",
    "torus_capsules",
)


def __getattr__(name):
    if name in _SCENE_NAMES:
        from jaxgpis.sim import physics

        return getattr(physics, name)
    raise AttributeError(f"module 'jaxgpis.sim' has no attribute {name!r}")


__all__ = list(_SCENE_NAMES)
