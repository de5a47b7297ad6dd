"""Simulation: the idealised sliding explorer (:mod:`jaxgpis.sim.kinematic`) and MuJoCo/MJX
scenes (:mod:`jaxgpis.sim.scenes`, needs the ``sim`` extra: mujoco + mujoco-mjx 3.17.0).

The scene builders are imported lazily so that ``import jaxgpis.sim`` works without MuJoCo.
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
        from jaxgpis.sim import scenes

        return getattr(scenes, name)
    raise AttributeError(f"module 'jaxgpis.sim' has no attribute {name!r}")


__all__ = list(_SCENE_NAMES)
