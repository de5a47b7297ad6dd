"""Compatibility shim: the MJX exploration loop now lives in :mod:`jaxgpis.sim.physics`
(:mod:`~jaxgpis.sim.physics.mjx_loop`, :mod:`~jaxgpis.sim.physics.config`,
:mod:`~jaxgpis.sim.physics.result`, :mod:`~jaxgpis.sim.physics.core`). Every name of the former
module is re-exported here."""

from jaxgpis.sim.physics.config import (
    IK_EVERY,
    SLOW_EVERY,
    RolloutConfig,
    probe_controller_params,
    stack_configs,
)
from jaxgpis.sim.physics.core import filter_force, ik_refs, pd, robot_of, slow_init, slow_tick
from jaxgpis.sim.physics.mjx_loop import (
    ARM_CPU_COMPILER_OPTIONS,
    batch_rollout,
    compiler_options,
    rollout,
    rollout_fn,
    stats_update,
)
from jaxgpis.sim.physics.result import (
    DIVERGED,
    NO_CONTACT,
    OK,
    STATUS_NAMES,
    RolloutResult,
    add_metrics,
)
from jaxgpis.sim.physics.sensing import tip_contact_mjx

__all__ = [
    "ARM_CPU_COMPILER_OPTIONS",
    "DIVERGED",
    "IK_EVERY",
    "NO_CONTACT",
    "OK",
    "SLOW_EVERY",
    "STATUS_NAMES",
    "RolloutConfig",
    "RolloutResult",
    "add_metrics",
    "batch_rollout",
    "compiler_options",
    "filter_force",
    "ik_refs",
    "pd",
    "probe_controller_params",
    "robot_of",
    "rollout",
    "rollout_fn",
    "slow_init",
    "slow_tick",
    "stack_configs",
    "stats_update",
    "tip_contact_mjx",
]
