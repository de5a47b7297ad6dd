"""Configuration of a physics exploration run: :class:`RolloutConfig`, the loop rates, the probe's
and the arm's defaults, and :func:`stack_configs` for batches.

Rates (paper sec. V-B / VII): physics and PD at the scene timestep (1 kHz), IK references every
:data:`IK_EVERY` physics steps (100 Hz), sensing + GP update + greedy strategy every
:data:`SLOW_EVERY` IK ticks (5 Hz).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis.control import ControllerParams
from jaxgpis.sim.physics.arm import approach_direction, arm_controller_params
from jaxgpis.sim.physics.config_checks import approach_time, validate_config

__all__ = [
    "IK_EVERY",
    "SLOW_EVERY",
    "RolloutConfig",
    "approach_time",
    "arm_config",
    "probe_controller_params",
    "stack_configs",
    "validate_config",
]

IK_EVERY = 10  # physics steps per IK tick (1 kHz -> 100 Hz)
SLOW_EVERY = 20  # IK ticks per sensing/GP tick (100 Hz -> 5 Hz)


def probe_controller_params() -> ControllerParams:
    """Gains for the 6-joint probe (3 slides [m], 3 hinges [rad]).

    Per-joint damping: the hinge about the rod has ~0.01 kg m^2 of inertia, where the slides'
    kd = 20 would make the explicit 1 kHz PD unstable (kd dt / I = 2), so hinges get kd = 1.
    ``max_step`` 5 mm (x 4 sub-steps: the reference leads by <= 2 cm, ~0.1 m/s sliding);
    ``v_n`` 0.15 m/s presses with about kd v_n = 3 N = ``f_max``; the limit force loop has
    ``k_f`` 0.3 (a unit gain on a one-step-delayed force is marginally stable at 1 kHz), ``k_i``
    5 / s and a 5 N cap (impacts wind a faster integrator up and push the probe off).
    """
    return ControllerParams(
        kp_joint=jnp.array([100.0, 100, 100, 1, 1, 1]),
        kd_joint=jnp.array([20.0, 20, 20, 1, 1, 1]),
        f_max=3.0,
        v_n=0.15,
        k_f=0.3,
        k_i=5.0,
        f_int_max=5.0,
        max_step=0.005,
    )


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """One physics exploration run. Numeric fields are pytree leaves (sweepable with vmap; see
    ``stack_configs``); ``duration``, ``explore_time``, ``stall_window``, ``impact_window``,
    ``capacity``, ``kernel``, ``max_substeps``, ``acquisition``, ``height_c`` and
    ``normal_source`` are static.

    Length of a run: by default (``duration=None``) the run is the approach plus
    ``explore_time`` seconds of exploration: the approach time follows from the scene (the tip's
    start, ``start_direction`` and ``v_approach``; :func:`approach_time`), so that
    ``rollout(make_scene(shape), RolloutConfig(), key)`` touches the object and explores for
    ``explore_time`` whatever the start distance. An explicit ``duration`` is the total simulated
    time, approach included (the behaviour before ``None`` became the default).
    :meth:`resolved` fixes ``duration`` for a scene; the loops call it.

    Numeric fields are checked when a config is made (concrete values only; under jit nothing is
    checked) and when configs are stacked: a non-finite or out-of-range value raises a
    ``ValueError`` naming the field and its range (:func:`validate_config`).

    Attributes:
        controller: :class:`~jaxgpis.control.ControllerParams` (gains, ``f_max``, ``v_n``, ...).
        alpha: greedy step length (m), eq. 28.
        length_scale, noise, prior_mean: GPIS hyperparameters.
        start_direction: (3,) direction along which the object lies (needn't be unit).
        v_approach: approach speed along it before the first contact, far from the object
            (m/s).
        v_contact: approach speed at the predicted surface (m/s): within ``slow_distance`` of
            ``approach_box`` the approach slows down linearly from ``v_approach`` to this, so
            that the first impact stays near ``f_max`` (the impulse is the tip's effective
            mass times this speed; :mod:`~jaxgpis.sim.physics.core`, ``approach_speed``).
        slow_distance: width of that slow-down zone outside the predicted surface (m).
        touch_force: the approach is over (guarded move) once the filtered force exceeds this
            (N, below ``contact_threshold``): from then on the tip holds its tangential position
            and presses at the controller's ``v_n`` until the next 5 Hz tick records the
            contact. Without it an approach slower than ``contact_threshold / kd`` would never
            press hard enough to be sensed.
        approach_box: (2, 3) the robot's prior of where the object is (an axis-aligned box,
            lower and upper corner, m); its boundary is the predicted surface of the approach
            (before the first contact the paper's GP, prior mean 1 and only free-space data,
            predicts no surface). None: the scene's object bounds (``scene.shape.bounds()``,
            the workspace the host-side planners get too), filled in by :meth:`resolved`.
        start_offset: (3,) offset of the tip's start from the scene's home position (m), e.g.
            to approach from several directions in one batch (probe: exact, its slides are the
            tip position; arm: one linearised IK step, good for a few cm).
        start_jitter: std of a random start offset of the tip (m), drawn from the run's key.
        contact_threshold: contact when the tip force norm exceeds it (N; paper: 1 N).
        free_margin: free-space samples only farther than this from the last contact (m).
        kick_tick: 100 Hz tick at which ``kick_velocity`` is added to the slide velocities
            (-1: never); for the recovery test.
        kick_velocity: (3,) velocity kick (m/s).
        force_filter: time constant (s) of the first-order low-pass filter of the force sensor
            (a real F/T sensor is filtered; sliding with friction makes MuJoCo's soft contact
            chatter at ~200 Hz between 0 and ~4 N, which a raw threshold would read as lost
            contact). All sensing and the limit force controller use the filtered force.
        z_limit: the strategy's acquisition is penalised below this height by the potential of
            eq. 32 (``acquisition.height_limit``, weight ``height_c``); -inf: no restriction.
        tip_stiffness, tip_damping: arm only: Cartesian stiffness [N/m] and damping [N s/m] at
            the tip, see :func:`jaxgpis.sim.physics.core.pd`. 0 for the probe (whose slide joints
            are Cartesian already).
        max_penetration: physical bound: a run whose tip penetrates deeper than this [m] is
            frozen at its last good 5 Hz tick and flagged ``diverged_penetration`` (inf: off;
            normal sliding stays below 1 mm).
        force_bound: physical bound: a run whose filtered tip force exceeds ``force_bound *
            f_max`` is frozen and flagged ``diverged_force`` (inf: off; the probe's impacts
            peak at ~1.5 f_max, the arm's at ~10 f_max).
        stall_fraction: a run that touched is flagged ``stalled`` when the tip travelled less
            than ``stall_fraction`` of the strategy's nominal travel (``alpha`` per 5 Hz tick)
            over the last ``stall_window`` seconds (see :mod:`~jaxgpis.sim.physics.result`).
        duration: total simulated seconds (static; rounded up to whole 5 Hz ticks); None: the
            approach time from the scene plus ``explore_time``.
        explore_time: seconds of exploration after the approach when ``duration`` is None
            (static).
        stall_window: the window of the stall check [s] (static; judged only if the first
            contact is at least this long before the end).
        impact_window: ``impact_force`` of the result is the peak filtered force during this
            many seconds after the first touch [s] (static; 0.2 s covers the impact and the
            build-up of the pressing force, not the chatter of the sliding that follows).
        capacity: GPIS capacity (static; default: one sample per 5 Hz tick, +8).
        kernel: GPIS kernel name (static).
        max_substeps: sub-steps of the projected reference (static).
        acquisition: ``"variance"`` (eq. 9, shape exploration) or ``"normal"`` (normal finding,
            eq. 30, with ``n_desired``) (static).
        n_desired: (3,) desired normal of the normal-finding acquisition (a leaf: it may differ
            between the members of a batch, and a host-side driver may change it between
            jitted segments, :mod:`~jaxgpis.sim.physics.normal_steps`).
        height_c: weight c of the height potential (static; paper: 100).
        normal_source: the surface normal the controller's tasks use (static): ``"gp"`` (the
            paper: the GPIS normal n_F, before the first contact ``-start_direction``) or
            ``"sensed"`` (the last contact normal measured at the tip, as a tactile sensor or a
            ball tip on a wrist F/T sensor gives it, from the first contact on; the GPIS still
            plans the step). With the paper's l = 0.2 m the GPIS normal at a 6 mm bowl lip is
            off by tens of degrees, so the ball slides over the lip and loses contact; the
            sensed normal keeps it wrapped around the lip.
    """

    controller: ControllerParams = dataclasses.field(default_factory=probe_controller_params)
    alpha: Any = 0.04
    length_scale: Any = 0.2
    noise: Any = 0.3
    prior_mean: Any = 1.0
    start_direction: Any = (-1.0, 0.0, 0.0)
    v_approach: Any = 0.1
    v_contact: Any = 0.04
    slow_distance: Any = 0.03
    touch_force: Any = 0.5
    approach_box: Any = None
    start_offset: Any = (0.0, 0.0, 0.0)
    start_jitter: Any = 0.0
    contact_threshold: Any = 1.0
    free_margin: Any = 0.02
    kick_tick: Any = -1
    kick_velocity: Any = (0.0, 0.0, 0.0)
    force_filter: Any = 0.01
    z_limit: Any = float("-inf")
    tip_stiffness: Any = 0.0
    tip_damping: Any = 0.0
    max_penetration: Any = 0.005
    force_bound: Any = 20.0
    stall_fraction: Any = 0.05
    n_desired: Any = (0.0, -1.0, 0.1)
    duration: float | None = dataclasses.field(default=None, metadata=dict(static=True))
    explore_time: float = dataclasses.field(default=4.0, metadata=dict(static=True))
    stall_window: float = dataclasses.field(default=1.0, metadata=dict(static=True))
    impact_window: float = dataclasses.field(default=0.2, metadata=dict(static=True))
    capacity: int | None = dataclasses.field(default=None, metadata=dict(static=True))
    kernel: str = dataclasses.field(default="imq", metadata=dict(static=True))
    max_substeps: int = dataclasses.field(default=4, metadata=dict(static=True))
    acquisition: str = dataclasses.field(default="variance", metadata=dict(static=True))
    height_c: float = dataclasses.field(default=100.0, metadata=dict(static=True))
    normal_source: str = dataclasses.field(default="gp", metadata=dict(static=True))

    def __post_init__(self):
        if self.acquisition not in ("variance", "normal"):
            raise ValueError(
                f'acquisition must be "variance" or "normal", got {self.acquisition!r}'
            )
        if self.normal_source not in ("gp", "sensed"):
            raise ValueError(f'normal_source must be "gp" or "sensed", got {self.normal_source!r}')
        validate_config(self)

    def resolved(self, scene: Any) -> RolloutConfig:
        """This config with a concrete ``approach_box`` (None: the scene's object bounds,
        broadcast over a stacked batch) and ``duration`` for ``scene``: ``duration`` unchanged
        if set, else :func:`approach_time` (the longest over a stacked batch) +
        ``explore_time``. Returns ``self`` when nothing is to be filled in."""
        out = {}
        box = self.approach_box
        if box is None:
            batch = np.shape(self.alpha)
            box = np.broadcast_to(np.asarray(scene.shape.bounds(0.0), np.float64), (*batch, 2, 3))
            out["approach_box"] = box.copy()
        if self.duration is None:
            t = approach_time(
                scene,
                self.start_direction,
                self.v_approach,
                start_offset=self.start_offset,
                v_contact=self.v_contact,
                slow_distance=self.slow_distance,
                box=box,
            )
            out["duration"] = float(t + self.explore_time)
        if not out:
            return self
        # no re-check: the fields were checked when this config was made or stacked (a member
        # poisoned behind the checks must still reach the jitted guards, tests/test_rollout_batch)
        leaves = [out.get(n, getattr(self, n)) for n in _LEAVES]
        statics = [out.get(n, getattr(self, n)) for n in _STATICS]
        return _unflatten(tuple(statics), leaves)

    def statics(self) -> tuple:
        """The static fields (equal for all members of a batch)."""
        return tuple(
            getattr(self, f.name) for f in dataclasses.fields(self) if f.metadata.get("static")
        )

    def n_slow(self, timestep: float) -> int:
        """5 Hz ticks of the run (needs a concrete ``duration``: see :meth:`resolved`)."""
        if self.duration is None:
            raise ValueError("duration is None: use config.resolved(scene) first")
        per = timestep * IK_EVERY * SLOW_EVERY
        return max(1, int(round(self.duration / per + 0.499999)))

    def stall_ticks(self, timestep: float) -> int:
        """``stall_window`` in 5 Hz ticks for a physics ``timestep`` [s]."""
        return max(1, int(round(self.stall_window / (timestep * IK_EVERY * SLOW_EVERY))))

    def gp_capacity(self, timestep: float) -> int:
        return self.capacity or self.n_slow(timestep) + 8

    def _cast(self, asarray, dtype) -> RolloutConfig:
        out = {}
        for f in dataclasses.fields(self):
            if f.metadata.get("static"):
                continue
            v = getattr(self, f.name)
            if f.name == "controller":
                out[f.name] = ControllerParams(*(asarray(x, dtype) for x in v))
            elif v is None:  # approach_box before resolved(): stays None
                out[f.name] = None
            else:
                out[f.name] = asarray(v, np.int32 if f.name == "kick_tick" else dtype)
        return dataclasses.replace(self, **out)

    def as_numpy(self) -> RolloutConfig:
        """Leaves as numpy float64 arrays (``kick_tick`` int32), e.g. for stacking a batch."""
        return self._cast(np.asarray, np.float64)

    def as_arrays(self, dtype) -> RolloutConfig:
        """Leaves as ``dtype`` arrays (``kick_tick`` int32), so one compilation serves all."""
        return self._cast(jnp.asarray, dtype)


def _leaf_names() -> tuple[tuple[str, ...], tuple[str, ...]]:
    fs = dataclasses.fields(RolloutConfig)
    leaves = tuple(f.name for f in fs if not f.metadata.get("static"))
    return leaves, tuple(f.name for f in fs if f.metadata.get("static"))


_LEAVES, _STATICS = _leaf_names()


def _flatten_with_keys(c: RolloutConfig):
    kids = tuple((jax.tree_util.GetAttrKey(n), getattr(c, n)) for n in _LEAVES)
    return kids, tuple(getattr(c, n) for n in _STATICS)


def _unflatten(statics: tuple, leaves: Any) -> RolloutConfig:
    # pytree reconstruction (inside jit/vmap, tree.map, ...) does not run __init__: values are
    # checked where a config is made or stacked, not on every internal rebuild
    obj = object.__new__(RolloutConfig)
    for n, v in zip(_LEAVES, leaves, strict=True):
        object.__setattr__(obj, n, v)
    for n, v in zip(_STATICS, statics, strict=True):
        object.__setattr__(obj, n, v)
    return obj


jax.tree_util.register_pytree_with_keys(
    RolloutConfig,
    _flatten_with_keys,
    _unflatten,
    lambda c: (tuple(getattr(c, n) for n in _LEAVES), tuple(getattr(c, n) for n in _STATICS)),
)


def stack_configs(configs: list[RolloutConfig]) -> RolloutConfig:
    """Stack configurations into one whose numeric leaves have a leading batch axis.

    Raises:
        ValueError: if the static fields (duration, capacity, kernel, max_substeps,
            acquisition, height_c, ...; :meth:`RolloutConfig.statics`) differ.
    """
    if not configs:
        raise ValueError("stack_configs: no configurations")
    statics = {c.statics() for c in configs}
    if len(statics) != 1:
        raise ValueError(f"stack_configs: static fields differ between configurations: {statics}")
    for i, c in enumerate(configs):
        try:
            validate_config(c)
        except ValueError as e:
            raise ValueError(f"stack_configs: configuration {i}: {e}") from None
    arrs = [c.as_numpy() for c in configs]
    return jax.tree.map(lambda *xs: np.stack(xs), *arrs)


def arm_config(
    scene: Any, *, z_limit: float | None = None, target: Any = None, **kw: Any
) -> RolloutConfig:
    """A :class:`RolloutConfig` for the arm exploring ``scene.shape`` (paper sec. VII-B).

    Ball end-effector, approach along a given direction, the gains of
    :func:`~jaxgpis.sim.physics.arm.arm_controller_params` with tip stiffness/damping of the
    arm's PD (see :func:`jaxgpis.sim.physics.core.pd`), greedy variance (or normal finding,
    ``acquisition="normal"``) strategy restricted above ``z_limit`` by the height potential of
    eq. 32, c = 100.

    Two settings differ from the probe's defaults. The approach reaches the predicted surface at
    ``v_contact`` = 1 cm/s: the arm's effective mass at the tip is 1.7-8.9 kg depending on the
    direction (eigenvalues at the home pose above the bowl), so without the slow-down (contact
    at ``v_approach`` = 5 cm/s) the first contact peaked at 5-9 f_max; at 1 cm/s it stays below
    2 f_max over 8 directions, and what remains of the peak (1.4-2.0 f_max) is the 3-5 N chatter
    of the sliding that starts at the next 5 Hz tick, not the impact (6 mm/s gave the same
    peaks). And the controller's tasks use the sensed contact normal (``normal_source="sensed"``;
    the paper uses the GPIS normal, which with l = 0.2 m cannot
    resolve the upright bowl's 6 mm lip, so the ball slid over it and lost contact half of the
    time: measured 47 % contact with the GPIS normal, 100 % with the sensed one, 8 s).

    Args:
        scene: an ``"arm"`` scene.
        z_limit: exploration restricted above this height by eq. 32 (c = ``height_c``, 100);
            default: no restriction.
        target: (3,) point the approach heads for (the prior "the object lies in this
            direction"); default straight down from the home pose.
        **kw: other :class:`RolloutConfig` fields (``duration``, ``acquisition``, ...).

    Raises:
        ValueError: if ``scene`` is not an arm scene.
    """
    if scene.robot != "arm":
        raise ValueError(f"arm_config needs an 'arm' scene, got {scene.robot!r}")
    direction = (0.0, 0.0, -1.0) if target is None else tuple(approach_direction(scene, target))
    base = dict(
        controller=arm_controller_params(),
        start_direction=direction,
        v_approach=0.05,
        v_contact=0.01,
        tip_stiffness=150.0,
        tip_damping=100.0,
        z_limit=float("-inf") if z_limit is None else float(z_limit),
        normal_source="sensed",
    )
    base.update(kw)
    return dataclasses.replace(RolloutConfig(), **base)
