"""Compatibility shim: the arm now lives in :mod:`jaxgpis.sim.physics.arm` (and ``arm_config``,
next to ``RolloutConfig``, in :mod:`jaxgpis.sim.physics.config`). Every name of the former module
is re-exported here."""

from jaxgpis.sim.physics.arm import (
    ArmKinematics,
    approach_direction,
    arm_controller_params,
    arm_ik,
    arm_kinematics,
    first_surface_point,
    forward_kinematics,
)
from jaxgpis.sim.physics.config import arm_config

__all__ = [
    "ArmKinematics",
    "approach_direction",
    "arm_config",
    "arm_controller_params",
    "arm_ik",
    "arm_kinematics",
    "first_surface_point",
    "forward_kinematics",
]
