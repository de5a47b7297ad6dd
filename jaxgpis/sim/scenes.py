"""Compatibility shim: the MuJoCo / MJX scenes now live in :mod:`jaxgpis.sim.physics`
(:mod:`~jaxgpis.sim.physics.scene`, :mod:`~jaxgpis.sim.physics.objects`,
:mod:`~jaxgpis.sim.physics.sensing`). Every name of the former module is re-exported here."""

from jaxgpis.sim.physics.objects import bowl_pieces, torus_capsules
from jaxgpis.sim.physics.scene import DEEP_CHAIN_COMPILER_OPTIONS, Scene, make_scene
from jaxgpis.sim.physics.scene import RobotName as Robot  # noqa: F401 (the old type alias)
from jaxgpis.sim.physics.sensing import (
    contact_force,
    contact_force_mj,
    contact_force_mjx,
    tip_position,
)

__all__ = [
    "DEEP_CHAIN_COMPILER_OPTIONS",
    "Scene",
    "bowl_pieces",
    "contact_force",
    "contact_force_mj",
    "contact_force_mjx",
    "make_scene",
    "tip_position",
    "torus_capsules",
]
