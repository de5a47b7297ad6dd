"""Compatibility shim: the arm lives in :mod:`jaxgpis.sim.physics.arm`."""

from jaxgpis.sim.physics.arm import (  # noqa: F401
    ArmKinematics,
    approach_direction,
    arm_config,
    arm_controller_params,
    arm_ik,
    arm_kinematics,
    first_surface_point,
    forward_kinematics,
)
