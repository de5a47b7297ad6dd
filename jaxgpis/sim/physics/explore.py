"""Physics exploration runs with the idealised explorer's outputs: :func:`explore_physics` runs a
sliding strategy in the MJX loop or the C MuJoCo loop and returns the same
:class:`~jaxgpis.sim.kinematic.ExploreResult` as :func:`jaxgpis.sim.kinematic.explore` (metric
histories at travel checkpoints, data points, final mesh), plus the run's joint trajectory
(:class:`Trajectory`, for replaying it in the MuJoCo viewer) and the raw
:class:`~jaxgpis.sim.physics.result.RolloutResult`.

A physics run lasts a simulated time, not a travel length: it runs for the approach plus
``budget / SLIDE_SPEED * DURATION_MARGIN`` seconds and its records are cut at the first 5 Hz tick
whose travel reaches ``budget`` (a run that slides slower ends short of it; its histories end
where it stopped). Metrics observe the run afterwards: at each checkpoint the GPIS is refitted to
the data recorded by then, meshed and compared with the true shape, exactly as the idealised
driver's :class:`~jaxgpis.sim.kinematic.Recorder` does.

Strategies: the sliding ones (``"greedy"``, ``"global"``, ``"greedy_global"``), all as host-side
policies between jitted segments (:mod:`~jaxgpis.sim.physics.planning`), so every strategy and
seed of one scene, duration and capacity share one compiled program (greedy's plan is the jitted
eq.-28 step). Touch probing needs lift-off, which the sliding controller does not do.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxgpis import gpis, metrics, surface
from jaxgpis.sim.explore_config import ExploreConfig, ExploreResult, model_params
from jaxgpis.sim.physics.config import IK_EVERY, SLOW_EVERY, RolloutConfig, approach_time
from jaxgpis.sim.physics.result import STATUS_NAMES, RolloutResult
from jaxgpis.sim.physics.scene import Scene, make_scene

__all__ = [
    "DURATION_MARGIN",
    "LOOPS",
    "SLIDE_SPEED",
    "SLIDING_STRATEGIES",
    "PhysicsRun",
    "Trajectory",
    "explore_physics",
    "physics_policy",
    "qpos_names",
    "run_duration",
    "seed_direction",
]

#: The strategies the sliding controller can execute (no lift-off, so no touch probing).
SLIDING_STRATEGIES = ("greedy", "global", "greedy_global")
#: The physics loops: ``"mjx"`` (:func:`~jaxgpis.sim.physics.mjx_loop.rollout`) and ``"c"``
#: (:func:`~jaxgpis.sim.physics.c_loop.rollout_c`).
LOOPS = ("mjx", "c")
#: Typical sliding speed of the probe [m/s] (measured: 0.20-0.21 m in 2 s of greedy sliding on
#: a 0.15 m sphere, both loops); it sets how long a run of a given travel budget lasts.
SLIDE_SPEED = 0.1
#: A run lasts ``DURATION_MARGIN * budget / SLIDE_SPEED`` seconds after the approach.
DURATION_MARGIN = 1.5


class Trajectory(NamedTuple):
    """The joint trajectory of a run, at the 100 Hz controller ticks.

    Attributes:
        t: ``(T,)`` simulated time [s] at the end of each tick.
        qpos: ``(T, nq)`` the model's whole ``qpos`` (robot joints as recorded, every other
            coordinate at the home pose), in the order of ``mj_model.qpos``.
        names: ``nq`` column names (joint names; ``name_i`` for joints with several
            coordinates).
    """

    t: np.ndarray
    qpos: np.ndarray
    names: tuple[str, ...]


class PhysicsRun(NamedTuple):
    """What :func:`explore_physics` returns: the metrics-observed result, the trajectory and
    the loop's own result (cut at the budget like the other two)."""

    result: ExploreResult
    trajectory: Trajectory
    rollout: RolloutResult


def qpos_names(m: mujoco.MjModel) -> tuple[str, ...]:
    """Names of the ``m.nq`` qpos coordinates (joint names, ``name_i`` for multi-coordinate
    joints such as free and ball joints)."""
    width = {
        int(mujoco.mjtJoint.mjJNT_FREE): 7,
        int(mujoco.mjtJoint.mjJNT_BALL): 4,
        int(mujoco.mjtJoint.mjJNT_SLIDE): 1,
        int(mujoco.mjtJoint.mjJNT_HINGE): 1,
    }
    names = [f"qpos{i}" for i in range(m.nq)]
    for j in range(m.njnt):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}"
        adr, w = int(m.jnt_qposadr[j]), width[int(m.jnt_type[j])]
        for i in range(w):
            names[adr + i] = name if w == 1 else f"{name}_{i}"
    return tuple(names)


def seed_direction(scene: Scene, seed: int) -> np.ndarray:
    """(3,) unit start direction of seed ``seed``: from the probe's home tip towards a random
    point in the central half of the object's bounding box (seed 0: its centre)."""
    if scene.robot != "probe":
        raise ValueError("explore_physics drives the probe; use rollout() for the arm")
    lo, hi = (np.asarray(b, np.float64) for b in scene.shape.bounds(0.0))
    target = 0.5 * (lo + hi)
    if seed:
        u = np.random.default_rng(10_000 + int(seed)).uniform(-1.0, 1.0, 3)
        target = target + 0.25 * u * (hi - lo)
    d = target - np.asarray(scene.home_qpos[scene.qpos_adr[:3]], np.float64)
    return d / np.linalg.norm(d)


def run_duration(scene: Scene, budget: float, seeds=(0,), v_approach: float = 0.1) -> float:
    """Simulated seconds of a run with ``budget`` metres of travel: the slowest approach over
    ``seeds`` plus ``DURATION_MARGIN * budget / SLIDE_SPEED`` (one duration for all the seeds,
    so that they share one compiled program)."""
    dirs = np.stack([seed_direction(scene, s) for s in seeds])
    return approach_time(scene, dirs, v_approach) + DURATION_MARGIN * budget / SLIDE_SPEED


def physics_policy(strategy: str, config: ExploreConfig | None = None):
    """The policy object of a sliding strategy name (settings from ``config``)."""
    from jaxgpis.sim.kinematic import make_policy

    if strategy not in SLIDING_STRATEGIES:
        raise ValueError(
            f"strategy {strategy!r} cannot run in the physics loops (no lift-off): use one of "
            f"{SLIDING_STRATEGIES}"
        )
    return make_policy(strategy, config or ExploreConfig())


def _cut(res: RolloutResult, budget: float) -> tuple[RolloutResult, int]:
    """The result up to the first 5 Hz tick whose travel reaches ``budget`` (its index K: the
    5 Hz fields keep ticks 0..K, the 100 Hz fields the ticks before K's motion)."""
    travel = np.asarray(res.travel)
    k = np.flatnonzero(travel >= budget)
    K = int(k[0]) if len(k) else len(travel) - 1
    per = SLOW_EVERY
    slow = ("t", "travel", "n_points", "uncertainty", "hausdorff", "sensed", "query", "target")
    fast = ("tip", "force", "in_contact", "q")
    rep = {f: np.asarray(getattr(res, f))[: K + 1] for f in slow}
    rep |= {f: np.asarray(getattr(res, f))[: max(K, 1) * per] for f in fast}
    return res._replace(**rep), K


def explore_physics(
    shape: Any,
    strategy: str = "greedy",
    budget: float = 0.5,
    key: int = 0,
    *,
    loop: str = "mjx",
    scene: Scene | None = None,
    duration: float | None = None,
    config: ExploreConfig | None = None,
    rollout_config: RolloutConfig | None = None,
    progress: bool = False,
    **overrides: Any,
) -> PhysicsRun:
    """Explore ``shape`` with the probe in MuJoCo until ``budget`` metres of travel.

    Args:
        shape: the true object (its scene is ``make_scene(shape)`` unless ``scene`` is given).
        strategy: one of :data:`SLIDING_STRATEGIES`.
        budget: travel (m) after the first contact.
        key: int seed: the start direction (:func:`seed_direction`) and the run's key.
        loop: ``"mjx"`` or ``"c"``.
        scene: a probe scene of ``shape`` (reuse one across runs: compiled programs are cached
            per scene object).
        duration: simulated seconds (default :func:`run_duration` of this seed).
        config: :class:`ExploreConfig` for the metrics (``checkpoint``/``checkpoints``,
            ``mesh_resolution``, ``hausdorff_samples``, ``margin``) and the policies; keyword
            ``overrides`` replace single fields. ``model`` must be ``"paper"`` and ``normals``
            ``"none"`` (the physics loops have neither the prior model nor normal rows).
        rollout_config: base :class:`RolloutConfig` (its ``start_direction``, ``duration``,
            ``alpha`` and GP hyperparameters are set here).
        progress: print a line when the loop is done.

    Returns:
        :class:`PhysicsRun`. ``result.status`` is the loop's status name (``"ok"``,
        ``"stalled"``, ``"no_contact"``, ``"diverged*"``); ``result.path``/``in_contact`` are
        the GPIS data in recording order (contacts ``c = 0``, free space ``c = 1``).

    Raises:
        ValueError: an unknown loop or strategy, a bad budget, the prior model or normals.
    """
    if loop not in LOOPS:
        raise ValueError(f"loop must be one of {LOOPS}, got {loop!r}")
    if not (isinstance(budget, int | float) and math.isfinite(budget) and budget > 0):
        raise ValueError(f"budget must be a positive number of metres, got {budget}")
    cfg = ExploreConfig(**{**_fields(config), **overrides})
    if cfg.model != "paper" or cfg.normals != "none":
        raise ValueError(
            "the physics loops model the surface with the paper's GPIS only: model must be "
            f"'paper' and normals 'none' (got {cfg.model!r}, {cfg.normals!r})"
        )
    policy = physics_policy(strategy, cfg)
    seed = int(key)
    scene = make_scene(shape) if scene is None else scene
    duration = run_duration(scene, budget, (seed,)) if duration is None else float(duration)
    params = model_params("paper")
    base = rollout_config or RolloutConfig()
    rcfg = dataclasses.replace(
        base,
        duration=duration,
        start_direction=tuple(float(v) for v in seed_direction(scene, seed)),
        alpha=cfg.alpha,
        length_scale=float(params.length_scale),
        noise=float(params.noise),
        prior_mean=float(params.prior_mean),
    )
    t0 = time.perf_counter()
    if loop == "mjx":
        from jaxgpis.sim.physics.mjx_loop import rollout

        res = rollout(scene, rcfg, jax.random.key(seed), policy=policy)
    else:
        from jaxgpis.sim.physics.c_loop import rollout_c

        res = rollout_c(scene, rcfg, jax.random.key(seed), policy=policy)
    res, K = _cut(jax.tree.map(np.asarray, res), budget)
    if progress:
        print(
            f"[jaxgpis]   {loop} loop: {duration:.1f} s simulated in "
            f"{time.perf_counter() - t0:.1f} s, travel {float(res.travel[-1]):.3f} m",
            flush=True,
        )
    result = _observe(scene, res, cfg, budget, seed, getattr(policy, "name", strategy), t0)
    m = scene.mj_model
    h = float(m.opt.timestep)
    q = np.broadcast_to(np.asarray(scene.home_qpos), (len(res.q), m.nq)).copy()
    q[:, scene.qpos_adr] = res.q
    t = (np.arange(len(q)) + 1) * IK_EVERY * h
    return PhysicsRun(result, Trajectory(t, q, qpos_names(m)), res)


def _fields(config: ExploreConfig | None) -> dict:
    return {} if config is None else dataclasses.asdict(config)


def _checkpoint_ticks(res: RolloutResult, cfg: ExploreConfig) -> list[int]:
    """5 Hz ticks at which metrics are observed: the first sensed contact (travel 0), then the
    first tick at or past each checkpoint travel, and the last tick."""
    sensed = np.asarray(res.sensed)
    travel = np.asarray(res.travel)
    first = int(np.argmax(sensed))
    end = float(travel[-1])
    if cfg.checkpoints is not None:
        marks = sorted(c for c in cfg.checkpoints if 0 < c < end)
    else:
        marks = list(np.arange(1, int(end / cfg.checkpoint + 1e-9) + 1) * cfg.checkpoint)
    ticks = [first]
    for c in marks:
        k = first + int(np.argmax(travel[first:] >= c - 1e-9))
        if travel[k] >= c - 1e-9 and k > ticks[-1]:
            ticks.append(k)
    if len(travel) - 1 > ticks[-1]:
        ticks.append(len(travel) - 1)
    return ticks


@jax.jit
def _prefix(state: gpis.GPISState, n: jax.Array) -> gpis.GPISState:
    """The GPIS of the first ``n`` rows of ``state`` (one factorisation of the masked buffers,
    the same as ``gpis.fit`` of those rows; one compiled program for every ``n``)."""
    st = state._replace(n=jnp.asarray(n, jnp.asarray(state.n).dtype))
    f = gpis.factorize(st.params, st.X, st.y, st.coef, gpis.valid_mask(st), st.prior)
    return st._replace(Lt=f.Lt, w=f.w, status=f.status)


def _observe(scene, res, cfg, budget, seed, name, t0) -> ExploreResult:
    """Metrics at the checkpoints (the GPIS refitted to the data recorded by then)."""
    n_all = int(np.asarray(res.n_points)[-1])
    X = np.asarray(res.gp.X)[:n_all]
    y = np.asarray(res.gp.y)[:n_all]
    status = STATUS_NAMES[int(res.status)]
    empty = np.zeros(0)
    if status not in ("ok", "stalled") or not np.any(res.sensed):
        message = (
            "the probe never touched the object along its start direction"
            if status == "no_contact"
            else f"the physics run ended {status}"
        )
        return ExploreResult(
            strategy=name, status=status, travel=empty, n_points=empty.astype(int),
            uncertainty=empty, hausdorff=empty, chamfer=empty, state=None, path=X,
            in_contact=y == 0, touches=np.zeros((0, 3)), mesh=None,
            seconds=time.perf_counter() - t0, message=message, normal_error=empty,
        )  # fmt: skip
    bounds = scene.shape.bounds(margin=cfg.margin)
    truth = scene.shape.sample_surface(cfg.hausdorff_samples, seed)
    truth_normals = np.asarray(scene.shape.normal_batch(jnp.asarray(truth)))
    hist: dict[str, list] = {k: [] for k in ("travel", "n_points", "U", "H", "C", "A")}
    mesh = state = None
    for k in _checkpoint_ticks(res, cfg):
        n = int(np.asarray(res.n_points)[k])
        state = _prefix(res.gp, n)
        mesh = surface.extract_mesh(state, bounds, cfg.mesh_resolution)
        if mesh.is_empty:
            U = H = C = A = math.nan
        else:
            U = surface.surface_average(mesh.vertices, mesh.faces, mesh.variance)
            H = metrics.hausdorff(mesh, truth, n_samples=cfg.hausdorff_samples)
            C = metrics.chamfer(mesh, truth, n_samples=cfg.hausdorff_samples)
            A = metrics.normal_error(state, truth, truth_normals)
        for key, v in zip(hist, (float(res.travel[k]), n, U, H, C, A), strict=True):
            hist[key].append(v)
    h = {k: np.asarray(v, float) for k, v in hist.items()}
    reached = float(res.travel[-1]) >= budget - 1e-9
    return ExploreResult(
        strategy=name,
        status=status,
        travel=h["travel"],
        n_points=h["n_points"].astype(int),
        uncertainty=h["U"],
        hausdorff=h["H"],
        chamfer=h["C"],
        state=state,
        path=X,
        in_contact=y == 0,
        touches=np.zeros((0, 3)),
        mesh=mesh,
        seconds=time.perf_counter() - t0,
        message="" if reached else f"slid {float(res.travel[-1]):.3f} m of the {budget:g} m",
        normal_error=h["A"],
    )
