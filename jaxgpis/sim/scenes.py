"""Compatibility shim: the scenes live in :mod:`jaxgpis.sim.physics`."""

from jaxgpis.sim.physics.scene import (  # noqa: F401
    DEEP_CHAIN_COMPILER_OPTIONS,
    Robot,
    Scene,
    bowl_pieces,
    contact_force,
    contact_force_mj,
    contact_force_mjx,
    make_scene,
    tip_position,
    torus_capsules,
)
