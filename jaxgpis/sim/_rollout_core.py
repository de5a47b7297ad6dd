"""Compatibility shim: the shared loop pieces live in :mod:`jaxgpis.sim.physics.core`."""

from jaxgpis.sim.physics.core import (  # noqa: F401
    DIVERGED,
    IK_EVERY,
    NO_CONTACT,
    OK,
    SLOW_EVERY,
    STATUS_NAMES,
    Robot,
    RolloutConfig,
    Slow,
    acquisition_of,
    filter_force,
    gp_params,
    ik_refs,
    normal_estimate,
    pd,
    probe_controller_params,
    robot_of,
    slow_init,
    slow_tick,
)
