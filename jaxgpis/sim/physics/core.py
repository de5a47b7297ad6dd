"""Pure pieces of a physics exploration run, shared by the MJX loop and the C MuJoCo loop.

Rates (:mod:`~jaxgpis.sim.physics.config`): physics and :func:`pd` at the scene timestep
(1 kHz), :func:`ik_refs` every ``IK_EVERY`` physics steps (100 Hz), :func:`slow_tick` (sensing +
GP update + greedy strategy, eq. 28) every ``SLOW_EVERY`` IK ticks (5 Hz). Everything here is a
pure function of arrays so that :func:`~jaxgpis.sim.physics.mjx_loop.rollout` (MJX,
``lax.scan``) and :func:`~jaxgpis.sim.physics.c_loop.rollout_c` (C MuJoCo, Python loop calling
these jitted) run the same controller.

Robots (:class:`Robot`, from :func:`robot_of`): the probe (end-effector map ``pos(q) = q[:3]``,
slide joints = tip centre, controller :func:`jaxgpis.control.sliding_ik`) and the 7-joint arm
(forward kinematics of :mod:`jaxgpis.sim.physics.arm`, controller
:func:`jaxgpis.sim.physics.arm.arm_ik` with the joint-limit and tool-down tasks of the paper's
robot experiment).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis import gpis
from jaxgpis.acquisition import height_limit, penalized, variance
from jaxgpis.control import LimitForceState, sliding_ik, sliding_pd
from jaxgpis.gpis import GPISParams, GPISState
from jaxgpis.numerics import safe_unit, value_and_jacfwd
from jaxgpis.sim.physics import arm
from jaxgpis.sim.physics.config import RolloutConfig
from jaxgpis.strategies.greedy import greedy_direction
from jaxgpis.strategies.policies import greedy_reference, path_reference

__all__ = [
    "PathPlan",
    "Robot",
    "Slow",
    "acquisition_of",
    "approach_speed",
    "check_scene",
    "filter_force",
    "gp_params",
    "ik_refs",
    "normal_estimate",
    "path_step",
    "pd",
    "robot_of",
    "slow_init",
    "slow_tick",
]


@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """Static description of the robot a run drives (hashed by identity: a jit static argument).

    Attributes:
        name: ``"probe"`` or ``"arm"``.
        n_joints: n.
        q_min, q_max: (n,) joint ranges (the arm's joint-limit task).
        kin: :class:`~jaxgpis.sim.physics.arm.ArmKinematics` (arm only; None for the probe).
        tip_radius: radius of the tip sphere [m] (the approach's distance to the predicted
            surface is measured from the sphere, not its centre).
    """

    name: str
    n_joints: int
    q_min: np.ndarray
    q_max: np.ndarray
    kin: arm.ArmKinematics | None = None
    tip_radius: float = 0.0

    def pos(self, q: jax.Array) -> jax.Array:
        """(3,) tip centre for joint positions q (n,)."""
        return q[:3] if self.kin is None else arm.forward_kinematics(self.kin, q)[0]

    def rot(self, q: jax.Array) -> jax.Array:
        """(3, 3) tip frame (arm only)."""
        return arm.forward_kinematics(self.kin, q)[1]

    def task_to_joint(self, q: jax.Array, v: jax.Array) -> jax.Array:
        """(n,) joint vector whose tip displacement (or velocity) is the (3,) ``v`` at q.

        Probe: ``(v, 0, 0, 0)`` exactly; arm: the least-squares solution ``J^T (J J^T)^-1 v``.
        """
        if self.kin is None:
            return jnp.concatenate([v, jnp.zeros(self.n_joints - 3, v.dtype)])
        J = jax.jacfwd(self.pos)(q)
        return J.T @ jnp.linalg.solve(J @ J.T + 1e-9 * jnp.eye(3, dtype=q.dtype), v)


def check_scene(scene: Any) -> None:
    """Raises ``ValueError`` unless ``scene`` drives a robot the exploration loops support."""
    if scene.robot not in ("probe", "arm"):
        raise ValueError(f"rollout supports the 'probe' and 'arm' robots, got {scene.robot!r}")


@functools.lru_cache(maxsize=32)
def robot_of(scene: Any) -> Robot:
    """The :class:`Robot` of a scene (cached per scene, so jitted functions are shared)."""
    if scene.robot not in ("probe", "arm"):
        raise ValueError(f"unknown robot {scene.robot!r}")
    kin = arm.arm_kinematics(scene) if scene.robot == "arm" else None
    return Robot(
        scene.robot,
        int(scene.n_joints),
        np.asarray(scene.q_min),
        np.asarray(scene.q_max),
        kin,
        float(scene.tip_radius),
    )


class Slow(NamedTuple):
    """5 Hz state: the GP and the exploration bookkeeping."""

    gp: GPISState
    contacted: jax.Array  # () bool: a contact has been recorded (exploration mode)
    last_contact: jax.Array  # (3,) last recorded contact point
    direction: jax.Array  # (3,) current greedy step d (zeros before contact)
    query: jax.Array  # (3,) estimated surface point the step was computed at
    origin: jax.Array  # (3,) tip centre at the start (the approach runs along a line from it)
    wp_index: jax.Array  # () int32: next waypoint of the current PATH plan (see PathPlan)


class PathPlan(NamedTuple):
    """A ``PATH`` plan of :mod:`jaxgpis.strategies.policies` as fixed-size arrays for the jitted
    5 Hz tick (:func:`slow_tick`); a host-side policy sets it between jitted segments.

    Attributes:
        active: () bool: follow the waypoints (False: the greedy strategy).
        waypoints: (K, 3) path points, padded by repeating the last one.
        count: () int32: the number of real waypoints (<= K).
    """

    active: jax.Array
    waypoints: jax.Array
    count: jax.Array


def acquisition_of(cfg: RolloutConfig):
    """The strategy's acquisition ``a(state, x)``: variance (eq. 9) or normal finding (eq. 30,
    the same as :func:`jaxgpis.acquisition.normal_finding` of ``cfg.n_desired``), penalised
    below ``z_limit`` by eq. 32 (eq. 31)."""
    if cfg.acquisition == "variance":
        base = variance
    else:
        # eq. 30 with n_d a leaf of the config (acquisition.normal_finding takes a host vector)
        def base(state: GPISState, x: jax.Array) -> jax.Array:
            n_d = safe_unit(jnp.asarray(cfg.n_desired, x.dtype))
            return jnp.dot(n_d, gpis.normal_or_zero(state, x))  # 0 where undefined

    return penalized(base, height_limit(cfg.z_limit, cfg.height_c))


def gp_params(cfg: RolloutConfig) -> GPISParams:
    """The GPIS hyperparameters of a run (length scale, noise, prior mean, kernel)."""
    return GPISParams(cfg.length_scale, cfg.noise, cfg.prior_mean, kernel=cfg.kernel)


def slow_init(
    cfg: RolloutConfig, key: jax.Array, capacity: int, dtype: Any
) -> tuple[Slow, jax.Array]:
    """(initial 5 Hz state, (3,) start offset of the tip: ``start_offset`` plus the jitter drawn
    from the run's key). The caller sets
    ``origin`` to the tip centre at the start (after the offset)."""
    k1, k2 = jax.random.split(key)
    gp = gpis.init(gp_params(cfg).cast(dtype), capacity, 3, dtype)
    # first tangent direction (seeded), projected at the first contact; 1e-3 stays above the
    # "vanishing" threshold of greedy_direction in float32 (eps^0.75 = 6e-6) as in float64
    fallback = jax.random.normal(k2, (3,), dtype)
    offset = jnp.asarray(cfg.start_offset, dtype) + cfg.start_jitter * jax.random.normal(
        k1, (3,), dtype
    )
    z = jnp.zeros(3, dtype)
    return Slow(gp, jnp.asarray(False), z, fallback * 1e-3, z, z, jnp.zeros((), jnp.int32)), offset


def normal_estimate(slow: Slow, cfg: RolloutConfig, x: jax.Array) -> jax.Array:
    """GP normal after the first contact; before it ``-start_direction`` (so the normal-velocity
    task drives the probe along the start direction)."""
    n_gp = gpis.normal(slow.gp, x)
    n_start = -safe_unit(jnp.asarray(cfg.start_direction, x.dtype))
    ok = slow.contacted & (jnp.linalg.norm(n_gp) > 0.5)
    return jnp.where(ok, n_gp, n_start)


def path_step(
    gp: GPISState, xq: jax.Array, plan: PathPlan, index: jax.Array, reach: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One 5 Hz step along a :class:`PathPlan` from the estimated surface point ``xq``.

    The next waypoint is the one after the last waypoint (from ``index`` on) within ``reach`` of
    ``xq``; the direction towards it is :func:`jaxgpis.strategies.policies.path_reference`
    (projected into the estimated tangent plane, eq. 15).

    Returns:
        (unit direction (3,), new index () int32, () bool: still following, i.e. waypoints left).
    """
    K = plan.waypoints.shape[0]
    ks = jnp.arange(K, dtype=jnp.int32)
    near = jnp.linalg.norm(plan.waypoints - xq, axis=-1) < reach
    near = near & (ks >= index) & (ks < plan.count)
    index = jnp.maximum(index, jnp.max(jnp.where(near, ks + 1, 0))).astype(jnp.int32)
    following = plan.active & (index < plan.count)
    u, _ = path_reference(gp, xq, plan.waypoints[jnp.clip(index, 0, K - 1)])
    return u, index, following


def slow_tick(
    slow: Slow,
    cfg: RolloutConfig,
    tip: jax.Array,
    force: jax.Array,
    cnormal: jax.Array,
    tip_radius: float,
    plan: PathPlan | None = None,
) -> tuple[Slow, jax.Array]:
    """Sensing + GP update + strategy step (5 Hz).

    The step is the greedy one (eq. 28) by
    :func:`jaxgpis.strategies.policies.greedy_reference`: where the projected gradient vanishes
    (the symmetric first contact) the previous direction, else a tangent of the estimated
    surface. With ``normal_source="sensed"`` and in contact, the gradient is projected onto the
    measured tangent plane (the contact normal) instead. With a :class:`PathPlan` that is
    active and has waypoints left, the step follows the path instead (:func:`path_step`, length
    ``alpha``).

    Args:
        tip: (3,) tip centre; force: (3,) contact force on the tip; cnormal: (3,) unit contact
            normal (out of the object), zeros without contact.
        plan: None (greedy; static) or the current :class:`PathPlan`.

    Returns:
        (new state, () bool: a contact was sensed).
    """
    dt = tip.dtype
    in_contact = jnp.linalg.norm(force) > cfg.contact_threshold
    # the soft contact chatters, so the contact slot may be empty at this very step while the
    # filtered force still reads contact: then use the force direction as the normal
    has_n = jnp.linalg.norm(cnormal) > 0.5
    cnormal = jnp.where(has_n, cnormal, safe_unit(force))
    p_contact = tip - tip_radius * cnormal
    far = ~slow.contacted | (jnp.linalg.norm(tip - slow.last_contact) > cfg.free_margin)
    record = in_contact | far
    x = jnp.where(in_contact, p_contact, tip)
    y = jnp.where(in_contact, 0.0, 1.0).astype(dt)
    added = gpis.add(slow.gp, x, y)
    gp = jax.tree.map(lambda a, b: jnp.where(record, a, b), added, slow.gp)
    contacted = slow.contacted | (in_contact & (added.status == gpis.Status.OK))
    last = jnp.where(in_contact, p_contact, slow.last_contact)
    s = slow._replace(gp=gp, contacted=contacted, last_contact=last)
    # greedy step at the estimated surface point below the tip
    n = normal_estimate(s, cfg, tip)
    xq = tip - tip_radius * n
    if cfg.normal_source == "sensed":  # in contact: the measured contact point
        xq = jnp.where(in_contact, p_contact, xq)
    acq = acquisition_of(cfg)
    d = cfg.alpha * greedy_reference(gp, xq, slow.direction, acq, cfg.alpha)
    if cfg.normal_source == "sensed":
        # eq. 28 in the measured tangent plane: where the GPIS normal is far off the contact
        # normal (a thin lip), its tangent step would point into or out of the surface
        d_s = greedy_direction(gp, xq, acq, cfg.alpha, fallback=slow.direction, normal=cnormal)
        d = jnp.where(in_contact & (jnp.linalg.norm(d_s) > 0), d_s, d)
    index = slow.wp_index
    if plan is not None:
        u, index, following = path_step(gp, xq, plan, slow.wp_index, cfg.alpha)
        d = jnp.where(following, cfg.alpha * u, d)
    d = jnp.where(contacted & jnp.all(jnp.isfinite(d)), d, slow.direction)
    return s._replace(direction=d, query=xq, wp_index=index), in_contact


def approach_speed(cfg: RolloutConfig, x: jax.Array, tip_radius: float = 0.0) -> jax.Array:
    """() approach speed at tip centre x (3,): ``v_approach`` farther than ``slow_distance``
    from the predicted surface, falling linearly to ``v_contact`` at it.

    The predicted surface of the first approach is the boundary of ``cfg.approach_box`` (the
    robot's prior box of the object): before its first contact the paper's GPIS (prior mean 1,
    free-space data only) has mean exactly 1 everywhere, so it predicts no surface yet. The
    distance is the Euclidean one from the tip sphere to the box (<= the distance to the object
    inside it, so the slow-down always comes in time; inside the box it is 0: ``v_contact``).
    The impact's impulse is the tip's effective mass times the speed at contact (probe ~0.6 kg,
    the arm ~4 kg along z at its home pose), which the 10 ms force filter spreads into a peak of
    about impulse / 10 ms: ``v_contact`` sets the first-contact peak.
    """
    box = jnp.asarray(cfg.approach_box, x.dtype)
    gap = jnp.maximum(jnp.maximum(box[0] - x, x - box[1]), 0.0)
    dist = jnp.sqrt(jnp.sum(gap * gap)) - tip_radius
    ramp = jnp.clip(dist / jnp.maximum(cfg.slow_distance, 1e-9), 0.0, 1.0)
    return cfg.v_contact + (cfg.v_approach - cfg.v_contact) * ramp


def ik_refs(
    slow: Slow,
    cfg: RolloutConfig,
    q: jax.Array,
    robot: Robot | None = None,
    force: jax.Array | None = None,
    n_sensed: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """100 Hz IK references (q* (n,), qdot* (n,), normal (3,)) of the sliding controller at
    joint positions q (n,) (probe when ``robot`` is None or the probe; the arm adds its
    joint-limit and tool-down tasks, :func:`jaxgpis.sim.physics.arm.arm_ik`; eq. 11-19).

    Before the first contact the normal task moves the tip along ``start_direction`` at
    :func:`approach_speed` (slowing down near the predicted surface) and the tangential position
    reference pulls it back onto the straight line from ``slow.origin`` (without it, velocity
    tracking errors of the arm's joints would bend the approach by several degrees). The
    approach is a guarded move: while the filtered tip force ``force`` (3,) (None: zeros)
    exceeds ``touch_force`` the tip holds its tangential position and presses at the
    controller's ``v_n`` (the limit force caps the push at ``f_max``) until the 5 Hz tick
    records the contact; from then on the step is the strategy's.

    The tasks' normal is the GPIS normal (:func:`normal_estimate`), or with
    ``cfg.normal_source == "sensed"`` the last measured contact normal ``n_sensed`` (3,) (zeros:
    none yet) once the GPIS has a contact.
    """
    p = cfg.controller
    x = q[:3] if robot is None else robot.pos(q)
    pressed = False if force is None else jnp.linalg.norm(force) > cfg.touch_force
    r = 0.0 if robot is None else robot.tip_radius
    approaching = ~slow.contacted & ~pressed
    p = p._replace(v_n=jnp.where(approaching, approach_speed(cfg, x, r), p.v_n))
    u = safe_unit(jnp.asarray(cfg.start_direction, q.dtype))
    off = x - slow.origin
    back = -(off - jnp.dot(off, u) * u)  # back onto the approach line
    d = jnp.where(slow.contacted, slow.direction, jnp.where(pressed, 0.0, back))
    normal_fn = lambda x: normal_estimate(slow, cfg, x)
    if cfg.normal_source == "sensed" and n_sensed is not None:
        use = slow.contacted & (jnp.linalg.norm(n_sensed) > 0.5)
        normal_fn = lambda x: jnp.where(use, n_sensed, normal_estimate(slow, cfg, x))
    if robot is not None and robot.kin is not None:
        lim = (jnp.asarray(robot.q_min, q.dtype), jnp.asarray(robot.q_max, q.dtype))
        return arm.arm_ik(
            q, robot.pos, robot.rot, normal_fn, d, p, lim, max_substeps=cfg.max_substeps
        )
    refs = sliding_ik(q, lambda qq: qq[:3], normal_fn, d, p, max_substeps=cfg.max_substeps)
    return refs.q_star, refs.qdot_star, refs.n


def filter_force(f_filt: jax.Array, f_raw: jax.Array, cfg: RolloutConfig, dt: float) -> jax.Array:
    """One step of the force sensor's low-pass filter (backward Euler, stable for any tau).

    Args:
        f_filt: (3,) filtered force so far; f_raw: (3,) raw force of this step.
        cfg: supplies the time constant ``force_filter`` [s].
        dt: physics timestep [s].
    """
    a = dt / (cfg.force_filter + dt)
    return f_filt + a * (f_raw - f_filt)


def pd(
    q: jax.Array,
    qdot: jax.Array,
    q_star: jax.Array,
    qdot_star: jax.Array,
    n: jax.Array,
    lf: LimitForceState,
    force: jax.Array,
    cfg: RolloutConfig,
    dt: float,
    robot: Robot | None = None,
) -> tuple[jax.Array, LimitForceState]:
    """1 kHz compliant PD + limit force (eq. 20-23). Returns (u (n,), new limit-force state).

    ``q``, ``qdot`` (n,) the joint state; ``q_star``, ``qdot_star``, ``n`` the references of
    :func:`ik_refs`; ``force`` (3,) the filtered tip force; ``dt`` the physics timestep [s].

    Probe: :func:`jaxgpis.control.sliding_pd` with the diagonal joint gains and eq. 22's
    compliance along ``p = J^T n`` (J = [I 0], so that is exactly the tip's normal direction).

    Arm: the same law with configuration-dependent base gains built at the tip,

        Kp = J^T K_x J + diag(kp_joint),  K_x = tip_stiffness (I - gamma n n^T),
        Kd = tip_damping J^T J + diag(kd_joint),

    (J the (3, 7) tip Jacobian; the diagonal terms hold the null space) and ``gamma`` = 0 inside
    ``sliding_pd``: eq. 22's compliance is applied to the tip stiffness, along n itself. For this
    arm J J^T is far from isotropic (eigenvalues 0.065, 0.65, 0.69 m^2 at the home pose above the
    bowl), so eq. 22 in joint space (compliance along ``p = J^T n``, which moves the tip along
    J J^T n: 34 deg off n = +z there) with diagonal gains softens the wrong direction, turns
    tangential references into normal forces and stalls the sliding (measured on the bowl's
    inner wall with diagonal gains kp 100, kd 20, gamma 0.9: the tip stuck after 4 cm).
    """
    pos_fn = (lambda qq: qq[:3]) if robot is None else robot.pos
    p = cfg.controller
    if robot is not None and robot.kin is not None:
        dt_ = q.dtype
        x0, J = value_and_jacfwd(robot.pos, q)
        pos_fn = lambda qq: x0 + J @ (qq - q)  # same value and Jacobian at q, one FK pass
        eye = jnp.eye(q.shape[0], dtype=dt_)
        gamma = jnp.asarray(p.gamma, dt_)
        # J^T (I - gamma n n^T) J and J^T J as broadcast sums (tiny dots are slow on XLA:CPU)
        JtJ = (J[:, :, None] * J[:, None, :]).sum(0)
        Jn = (J * n[:, None]).sum(0)
        p = p._replace(
            kp_joint=cfg.tip_stiffness * (JtJ - gamma * Jn[:, None] * Jn[None, :])
            + eye * jnp.asarray(p.kp_joint, dt_),
            kd_joint=cfg.tip_damping * JtJ + eye * jnp.asarray(p.kd_joint, dt_),
            gamma=jnp.zeros((), dt_),
        )
    u, lf, _ = sliding_pd(q, qdot, q_star, qdot_star, lf, force, pos_fn, None, p, dt, n=n)
    return u, lf
