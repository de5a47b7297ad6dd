"""Compatibility shim: the MJX loop lives in :mod:`jaxgpis.sim.physics.mjx_loop`."""

from jaxgpis.sim.physics.core import (  # noqa: F401
    DIVERGED,
    IK_EVERY,
    NO_CONTACT,
    OK,
    SLOW_EVERY,
    STATUS_NAMES,
    RolloutConfig,
    filter_force,
    ik_refs,
    pd,
    probe_controller_params,
    robot_of,
    slow_init,
    slow_tick,
)
from jaxgpis.sim.physics.mjx_loop import (  # noqa: F401
    ARM_CPU_COMPILER_OPTIONS,
    RolloutResult,
    add_metrics,
    batch_rollout,
    compiler_options,
    rollout,
    rollout_fn,
    stack_configs,
    stats_update,
    tip_contact_mjx,
)
