"""Compatibility shim: the C MuJoCo loop lives in :mod:`jaxgpis.sim.physics.c_loop`."""

from jaxgpis.sim.physics.c_loop import rollout_c, tip_contact_mj  # noqa: F401
from jaxgpis.sim.physics.mjx_loop import RolloutResult  # noqa: F401
