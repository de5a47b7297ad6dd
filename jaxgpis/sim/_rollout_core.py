"""Compatibility shim: the pieces both exploration loops share now live in
:mod:`jaxgpis.sim.physics.core` (rates and ``RolloutConfig`` in :mod:`jaxgpis.sim.physics.config`,
status codes in :mod:`jaxgpis.sim.physics.result`). Every name of the former module is
re-exported here."""

from jaxgpis.sim.physics.config import (
    IK_EVERY,
    SLOW_EVERY,
    RolloutConfig,
    probe_controller_params,
)
from jaxgpis.sim.physics.core import (
    Robot,
    Slow,
    acquisition_of,
    filter_force,
    gp_params,
    ik_refs,
    normal_estimate,
    pd,
    robot_of,
    slow_init,
    slow_tick,
)
from jaxgpis.sim.physics.result import DIVERGED, NO_CONTACT, OK, STATUS_NAMES

__all__ = [
    "DIVERGED",
    "IK_EVERY",
    "NO_CONTACT",
    "OK",
    "SLOW_EVERY",
    "STATUS_NAMES",
    "Robot",
    "RolloutConfig",
    "Slow",
    "acquisition_of",
    "filter_force",
    "gp_params",
    "ik_refs",
    "normal_estimate",
    "pd",
    "probe_controller_params",
    "robot_of",
    "slow_init",
    "slow_tick",
]
