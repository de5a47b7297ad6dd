"""Compliant tactile sliding controller (paper sec. V, eq. 11-23) as pure JAX functions.

The surface estimate enters only through callables: ``normal_fn(x) -> (3,)`` (outward unit normal
of the estimated surface) and, where needed, ``mean_fn(x) -> ()``. Modules:

- :mod:`~jaxgpis.control.tasks`: task maps (normal eq. 11, position, posture, limits, tool axis);
- :mod:`~jaxgpis.control.tangent`: tangent basis, projector, stiffness, reference (eq. 12-16);
- :mod:`~jaxgpis.control.ik`: one linearised IK step (17-19);
- :mod:`~jaxgpis.control.compliance`: compliance projector, compliant stiffness, PD law (20-23);
- :mod:`~jaxgpis.control.limit_force`: limit force controller (sec. V-C, own design);
- :mod:`~jaxgpis.control.sliding`: gains and the composed slow/fast loops.
"""

from jaxgpis.control.compliance import compliance_projector, compliant_stiffness, pd_torque
from jaxgpis.control.ik import IKSolution, ik_step
from jaxgpis.control.limit_force import (
    LimitForceState,
    limit_force_init,
    limit_force_torque,
    limit_force_update,
)
from jaxgpis.control.sliding import (
    ControllerParams,
    IKRefs,
    PDInfo,
    SlidingInfo,
    arm7_params,
    sliding_control,
    sliding_ik,
    sliding_pd,
)
from jaxgpis.control.tangent import (
    position_stiffness,
    projected_reference,
    tangent_basis,
    tangent_projector,
)
from jaxgpis.control.tasks import (
    Task,
    joint_limit_task,
    normal_task,
    orientation_task,
    position_task,
    posture_task,
)

__all__ = [
    "ControllerParams",
    "IKRefs",
    "IKSolution",
    "LimitForceState",
    "PDInfo",
    "SlidingInfo",
    "Task",
    "arm7_params",
    "compliance_projector",
    "compliant_stiffness",
    "ik_step",
    "joint_limit_task",
    "limit_force_init",
    "limit_force_torque",
    "limit_force_update",
    "normal_task",
    "orientation_task",
    "pd_torque",
    "position_stiffness",
    "position_task",
    "posture_task",
    "projected_reference",
    "sliding_control",
    "sliding_ik",
    "sliding_pd",
    "tangent_basis",
    "tangent_projector",
]
