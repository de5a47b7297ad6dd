"""Pure pieces of a physics exploration run, shared by the MJX loop and the C MuJoCo loop (private).

Rates (paper sec. V-B / VII): physics and PD at the scene timestep (1 kHz), IK references every
``IK_EVERY`` physics steps (100 Hz), sensing + GP update + greedy strategy every ``SLOW_EVERY`` IK
ticks (5 Hz). Everything here is a pure function of arrays so that ``rollout`` (MJX, ``lax.scan``)
and ``rollout_c`` (C MuJoCo, Python loop calling these jitted) run the same controller.

Probe only: the end-effector position map is ``pos(q) = q[:3]`` (slide joints = tip centre).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxgpis import gpis
from jaxgpis.acquisition import variance
from jaxgpis.control import ControllerParams, LimitForceState, sliding_ik, sliding_pd
from jaxgpis.gpis import GPISParams, GPISState
from jaxgpis.strategies.greedy import greedy_direction

IK_EVERY = 10  # physics steps per IK tick (1 kHz -> 100 Hz)
SLOW_EVERY = 20  # IK ticks per sensing/GP tick (100 Hz -> 5 Hz)

OK, DIVERGED, NO_CONTACT = 0, 1, 2
STATUS_NAMES = ("ok", "diverged", "no_contact")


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


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """One physics exploration run. Numeric fields are pytree leaves (sweepable with vmap; see
    ``stack_configs``); ``duration``, ``capacity``, ``kernel``, ``max_substeps`` are static.

    Attributes:
        controller: :class:`~jaxgpis.control.ControllerParams` (gains, ``f_max``, ``v_n``, ...).
        alpha: greedy step length (m), eq. 28.
        length_scale, noise, prior_mean: GPIS hyperparameters.
        start_direction: (3,) direction along which the object lies (needn't be unit).
        v_approach: approach speed along it before the first contact (m/s).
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
        duration: simulated seconds (static; rounded up to whole 5 Hz ticks).
        capacity: GPIS capacity (static; default: one sample per 5 Hz tick, +8).
        kernel: GPIS kernel name (static).
        max_substeps: sub-steps of the projected reference (static).
    """

    controller: ControllerParams = dataclasses.field(default_factory=probe_controller_params)
    alpha: Any = 0.04
    length_scale: Any = 0.2
    noise: Any = 0.3
    prior_mean: Any = 1.0
    start_direction: Any = (-1.0, 0.0, 0.0)
    v_approach: Any = 0.1
    start_jitter: Any = 0.0
    contact_threshold: Any = 1.0
    free_margin: Any = 0.02
    kick_tick: Any = -1
    kick_velocity: Any = (0.0, 0.0, 0.0)
    force_filter: Any = 0.01
    duration: float = dataclasses.field(default=2.0, metadata=dict(static=True))
    capacity: int | None = dataclasses.field(default=None, metadata=dict(static=True))
    kernel: str = dataclasses.field(default="imq", metadata=dict(static=True))
    max_substeps: int = dataclasses.field(default=4, metadata=dict(static=True))

    def n_slow(self, timestep: float) -> int:
        per = timestep * IK_EVERY * SLOW_EVERY
        return max(1, int(round(self.duration / per + 0.499999)))

    def gp_capacity(self, timestep: float) -> int:
        return self.capacity or self.n_slow(timestep) + 8

    def as_arrays(self, dtype) -> RolloutConfig:
        """Leaves as ``dtype`` arrays (``kick_tick`` int32), so one compilation serves all."""

        out = {}
        for f in dataclasses.fields(self):
            if f.metadata.get("static"):
                continue
            v = getattr(self, f.name)
            if f.name == "controller":
                out[f.name] = ControllerParams(*(jnp.asarray(x, dtype) for x in v))
            else:
                out[f.name] = jnp.asarray(v, jnp.int32 if f.name == "kick_tick" else dtype)
        return dataclasses.replace(self, **out)


class Slow(NamedTuple):
    """5 Hz state: the GP and the exploration bookkeeping."""

    gp: GPISState
    contacted: jax.Array  # () bool: a contact has been recorded (exploration mode)
    last_contact: jax.Array  # (3,) last recorded contact point
    direction: jax.Array  # (3,) current greedy step d (zeros before contact)


def gp_params(cfg: RolloutConfig) -> GPISParams:
    return GPISParams(cfg.length_scale, cfg.noise, cfg.prior_mean, kernel=cfg.kernel)


def slow_init(cfg: RolloutConfig, key: jax.Array, capacity: int, dtype) -> tuple[Slow, jax.Array]:
    """(initial 5 Hz state, (3,) start offset of the tip) from the run's key."""
    k1, k2 = jax.random.split(key)
    gp = gpis.init(gp_params(cfg).cast(dtype), capacity, 3, dtype)
    fallback = jax.random.normal(k2, (3,), dtype)  # first tangent direction (seeded)
    offset = cfg.start_jitter * jax.random.normal(k1, (3,), dtype)
    z = jnp.zeros(3, dtype)
    return Slow(gp, jnp.asarray(False), z, fallback * 1e-6), offset


def _unit(v):
    n = jnp.linalg.norm(v)
    return v / jnp.where(n > 0, n, 1)


def normal_estimate(slow: Slow, cfg: RolloutConfig, x: jax.Array) -> jax.Array:
    """GP normal after the first contact; before it ``-start_direction`` (so the normal-velocity
    task drives the probe along the start direction)."""
    n_gp = gpis.normal(slow.gp, x)
    n_start = -_unit(jnp.asarray(cfg.start_direction, x.dtype))
    ok = slow.contacted & (jnp.linalg.norm(n_gp) > 0.5)
    return jnp.where(ok, n_gp, n_start)


def slow_tick(
    slow: Slow, cfg: RolloutConfig, tip: jax.Array, force: jax.Array, cnormal: jax.Array,
    tip_radius: float,
) -> tuple[Slow, jax.Array]:
    """Sensing + GP update + greedy strategy (5 Hz).

    Args:
        tip: (3,) tip centre; force: (3,) contact force on the tip; cnormal: (3,) unit contact
            normal (out of the object), zeros without contact.

    Returns:
        (new state, () bool: a contact was sensed).
    """
    dt = tip.dtype
    in_contact = jnp.linalg.norm(force) > cfg.contact_threshold
    # the soft contact chatters, so the contact slot may be empty at this very step while the
    # filtered force still reads contact: then use the force direction as the normal
    has_n = jnp.linalg.norm(cnormal) > 0.5
    cnormal = jnp.where(has_n, cnormal, _unit(force))
    p_contact = tip - tip_radius * cnormal
    far = ~slow.contacted | (jnp.linalg.norm(tip - slow.last_contact) > cfg.free_margin)
    record = in_contact | far
    x = jnp.where(in_contact, p_contact, tip)
    y = jnp.where(in_contact, 0.0, 1.0).astype(dt)
    added = gpis.add(slow.gp, x, y)
    gp = jax.tree.map(lambda a, b: jnp.where(record, a, b), added, slow.gp)
    contacted = slow.contacted | (in_contact & (added.status == gpis.Status.OK))
    last = jnp.where(in_contact, p_contact, slow.last_contact)
    s = Slow(gp, contacted, last, slow.direction)
    # greedy step at the estimated surface point below the tip
    n = normal_estimate(s, cfg, tip)
    xq = tip - tip_radius * n
    d = greedy_direction(gp, xq, variance, cfg.alpha, fallback=slow.direction)
    d = jnp.where(contacted & jnp.all(jnp.isfinite(d)), d, slow.direction)
    return s._replace(direction=d), in_contact


def ik_refs(slow: Slow, cfg: RolloutConfig, q: jax.Array):
    """100 Hz IK references (q*, qdot*, n) of the sliding controller for the probe."""
    p = cfg.controller
    p = p._replace(v_n=jnp.where(slow.contacted, p.v_n, cfg.v_approach))
    d = jnp.where(slow.contacted, slow.direction, 0.0)
    refs = sliding_ik(
        q, lambda qq: qq[:3], lambda x: normal_estimate(slow, cfg, x), d, p,
        max_substeps=cfg.max_substeps,
    )
    return refs.q_star, refs.qdot_star, refs.n


def filter_force(f_filt, f_raw, cfg: RolloutConfig, dt):
    """One step of the force sensor's low-pass filter (backward Euler, stable for any tau)."""
    a = dt / (cfg.force_filter + dt)
    return f_filt + a * (f_raw - f_filt)


def pd(q, qdot, q_star, qdot_star, n, lf: LimitForceState, force, cfg: RolloutConfig, dt):
    """1 kHz compliant PD + limit force (eq. 20-23). Returns (u, new limit-force state)."""
    u, lf, _ = sliding_pd(
        q, qdot, q_star, qdot_star, lf, force, lambda qq: qq[:3], None, cfg.controller, dt, n=n
    )
    return u, lf
