"""Compatibility shim: the C MuJoCo loop now lives in :mod:`jaxgpis.sim.physics.c_loop` (and
``tip_contact_mj`` in :mod:`jaxgpis.sim.physics.sensing`). Every name of the former module is
re-exported here."""

from jaxgpis.sim.physics.c_loop import rollout_c
from jaxgpis.sim.physics.result import RolloutResult
from jaxgpis.sim.physics.sensing import tip_contact_mj

__all__ = ["RolloutResult", "rollout_c", "tip_contact_mj"]
