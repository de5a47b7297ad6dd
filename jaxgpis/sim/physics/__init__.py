"""The MuJoCo / MJX side of the simulation (needs the ``sim`` extra: mujoco + mujoco-mjx 3.17.0).

Scenes (C MuJoCo and MJX models built in code from a ground-truth shape):

* :mod:`~jaxgpis.sim.physics.mjcf`: MJCF text helpers (formatting, frames, collision bits).
* :mod:`~jaxgpis.sim.physics.objects`: MJCF of the objects (Bowl as boxes: ``bowl_pieces``;
  Torus as capsules: ``torus_capsules``).
* :mod:`~jaxgpis.sim.physics.robots`: MJCF of the probe and the 7-joint arm, its build-time IK.
* :mod:`~jaxgpis.sim.physics.scene`: :class:`Scene` and :func:`make_scene`.
* :mod:`~jaxgpis.sim.physics.sensing`: contact force, normal and tip position (C and MJX).

Closed-loop exploration (paper sec. V, VII):

* :mod:`~jaxgpis.sim.physics.arm`: the arm's kinematics and IK for the sliding controller.
* :mod:`~jaxgpis.sim.physics.config`: :class:`RolloutConfig`, rates, probe/arm defaults;
  :mod:`~jaxgpis.sim.physics.config_checks`: its range checks and the scene's approach time.
* :mod:`~jaxgpis.sim.physics.core`: the pure controller/sensing/GP pieces both loops share.
* :mod:`~jaxgpis.sim.physics.result`: :class:`RolloutResult`, status codes, ``add_metrics``.
* :mod:`~jaxgpis.sim.physics.mjx_loop`: ``rollout`` / ``batch_rollout`` in MJX (nested scans).
* :mod:`~jaxgpis.sim.physics.c_loop`: ``rollout_c``, the same loop on C MuJoCo.
* :mod:`~jaxgpis.sim.physics.planning`: host-side policies (global strategy, ...) between
  jitted segments of either loop (``rollout(..., policy=...)``).
* :mod:`~jaxgpis.sim.physics.explore`: ``explore_physics``, a sliding strategy in either loop
  with the idealised explorer's ``ExploreResult`` (what ``jaxgpis explore --physics`` runs).

The main names are importable from here (lazily, so importing a submodule stays cheap).
"""

import importlib

_NAMES = {
    "scene": ("DEEP_CHAIN_COMPILER_OPTIONS", "Scene", "make_scene"),
    "objects": ("bowl_pieces", "torus_capsules"),
    "sensing": (
        "contact_force",
        "contact_force_mj",
        "contact_force_mjx",
        "tip_contact_mj",
        "tip_contact_mjx",
        "tip_position",
    ),
    "config": (
        "RolloutConfig",
        "approach_time",
        "arm_config",
        "probe_controller_params",
        "stack_configs",
        "validate_config",
    ),
    "result": ("STATUS_NAMES", "RolloutResult", "add_metrics", "final_status"),
    "planning": ("PlanDriver",),
    "mjx_loop": (
        "ARM_CPU_COMPILER_OPTIONS",
        "batch_rollout",
        "compiler_options",
        "rollout",
        "rollout_fn",
    ),
    "c_loop": ("rollout_c",),
    "explore": ("PhysicsRun", "SLIDING_STRATEGIES", "Trajectory", "explore_physics"),
}
_WHERE = {name: mod for mod, names in _NAMES.items() for name in names}


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f"jaxgpis.sim.physics.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'jaxgpis.sim.physics' has no attribute {name!r}")


__all__ = sorted(_WHERE)
