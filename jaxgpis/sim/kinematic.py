"""An idealised sliding simulator: the exploration strategies without physics (paper sec. VII-A).

The probe moves along the strategy's reference and is projected back onto the true surface through
its signed distance function -- the ideal of what the compliant controller does. Tactile data are
recorded every ``spacing`` metres of travel (the paper's 5 Hz loop at a sliding speed of
``5 * spacing`` m/s): contacts (``c = 0``) while sliding, free-space points (``c = 1``) while
approaching. A run starts the paper's way: only a direction in which the object lies is known, and
the probe moves along it until the first contact. It ends when the travel budget is spent or the
uncertainty measure (eq. 8) drops below ``u_threshold``.

Strategies: ``"greedy"`` (eq. 28, a fully jitted ``while_loop`` between metric checkpoints),
``"global"`` (eq. 29 on the mesh, receding horizon, host step between horizons),
``"random_probe"`` and ``"active_probe"`` (touch probing baselines charged the straight distance
plus ``lift_cost`` per touch), and ``"greedy_global"``, ours: greedy sliding that re-targets the
global variance maximum along a Dijkstra path whenever the local variance has dropped well below
it, so local detail is not bought at the price of coverage.
"""

from __future__ import annotations

import dataclasses
import math
import time
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis import gpis, metrics, surface
from jaxgpis.acquisition import Acquisition, variance
from jaxgpis.gpis import GPISParams, GPISState
from jaxgpis.shapes import Shape
from jaxgpis.strategies.global_path import global_path, truncate_path
from jaxgpis.strategies.greedy import greedy_direction, tangent_projector

STRATEGIES = ("greedy", "global", "random_probe", "active_probe", "greedy_global")
_MAX_WAYPOINTS = 512


@dataclasses.dataclass(frozen=True)
class ExploreConfig:
    """Settings of an exploration run (defaults follow the paper where it says).

    Attributes:
        alpha: greedy step length (m), eq. 28.
        spacing: travel between two tactile samples (m).
        start_direction: ``(3,)`` direction in which the object is known to lie; the probe
            starts outside the object's bounds and moves along it. Default ``(-1, 0, -0.3)``.
        start_offset: lateral offset of the start ray from the object centre (m).
        free_min_distance: free-space samples are recorded only this far (m) from the surface.
        approach_length: touch probes record free space along this last stretch of approach.
        lift_cost: travel charged per lift-off/touch-down of the probing baselines (m).
        checkpoint: travel between metric evaluations (m).
        checkpoints: explicit travel lengths (m) for the metric evaluations instead of a regular
            ``checkpoint`` spacing (e.g. ``(0.5, 1, 2, 4, 8)``); 0 is always recorded.
        mesh_resolution: grid cells per axis for the metric meshes.
        plan_resolution: grid cells per axis for planning meshes (global, active probe).
        t_star: fraction of each global path travelled before re-planning.
        min_horizon: shortest stretch travelled per global plan (m).
        retarget_ratio: greedy_global re-targets when V(probe) < ratio * max vertex variance.
        u_threshold: stop when the uncertainty measure falls below it (None: budget only).
        hausdorff_samples: samples of each surface for the Hausdorff distance.
        margin: metric/planning meshes cover the object's bounds plus this margin (m).
        normals: also record the surface normal at every contact (a sensor that measures
            normals, e.g. from the force direction): ``"none"`` (default, the paper),
            ``"tangent"`` (zero tangential derivatives, 2 extra GP rows per contact) or
            ``"gradient"`` (full gradient ``normal_magnitude * n``, 3 extra rows); see
            :func:`jaxgpis.add_normal`. The idealised sensor reads the true shape's normal.
        normal_magnitude: gradient length for ``normals="gradient"``.
    """

    alpha: float = 0.04
    spacing: float = 0.01
    start_direction: tuple = (-1.0, 0.0, -0.3)
    start_offset: tuple = (0.0, 0.0, 0.0)
    free_min_distance: float = 0.03
    approach_length: float = 0.10
    lift_cost: float = 0.20
    checkpoint: float = 0.25
    checkpoints: tuple | None = None
    mesh_resolution: int = 40
    plan_resolution: int = 32
    t_star: float = 0.5
    min_horizon: float = 0.05
    retarget_ratio: float = 0.5
    u_threshold: float | None = None
    hausdorff_samples: int = 4000
    margin: float = 0.2
    normals: str = "none"
    normal_magnitude: float = 5.0

    def __post_init__(self):
        if self.normals not in _NORMAL_MODES:
            raise ValueError(
                f"ExploreConfig.normals must be one of {sorted(_NORMAL_MODES)}, got "
                f"{self.normals!r}"
            )

    @property
    def rows_per_contact(self) -> int:
        """GP rows one contact sample takes (1 value + the normal rows)."""
        return _NORMAL_MODES[self.normals]


_NORMAL_MODES = {"none": 1, "tangent": 3, "gradient": 4}


def _observe_contact(state, shape, p, normals: str, magnitude: float):
    """Record a contact at ``p`` (value 0) and, if the sensor gives them, its normal."""
    zero = jnp.zeros((), p.dtype)
    if normals == "none":
        return gpis.add(state, p, zero)
    n = shape.normal(p)
    mag = None if normals == "tangent" else magnitude
    return gpis.add_normal(state, p, n, magnitude=mag, value=zero)


@dataclasses.dataclass
class ExploreResult:
    """Outcome of :func:`explore`; histories are recorded at every checkpoint.

    Attributes:
        strategy: the strategy name.
        status: ``"ok"``, ``"threshold"`` (stopped by ``u_threshold``), ``"stalled"`` (the
            strategy cannot move the probe any more, e.g. greedy at the maximum of a
            normal-finding acquisition, where the global re-plan has nowhere better to go) or
            ``"no_contact"``.
        travel: ``(K,)`` travel (m) at the checkpoints (0 = first contact).
        n_points: ``(K,)`` data points in the model.
        uncertainty: ``(K,)`` uncertainty measure (eq. 8).
        hausdorff: ``(K,)`` Hausdorff distance to the true surface (m).
        chamfer: ``(K,)`` Chamfer distance to the true surface (m).
        state: the final GPIS state.
        path: ``(T, 3)`` probe positions where samples were taken (approach and contacts).
        in_contact: ``(T,)`` bool, True where the sample was a contact (``c = 0``).
        touches: ``(P, 3)`` touch points of the probing baselines (empty when sliding).
        mesh: the final metric mesh (or None).
        seconds: wall time.
        message: a human-readable note (e.g. why there was no contact).
        normal_error: ``(K,)`` mean angle (degrees) between the GP normal and the true normal
            at the true-surface samples (:func:`jaxgpis.metrics.normal_error`).
    """

    strategy: str
    status: str
    travel: np.ndarray
    n_points: np.ndarray
    uncertainty: np.ndarray
    hausdorff: np.ndarray
    chamfer: np.ndarray
    state: GPISState
    path: np.ndarray
    in_contact: np.ndarray
    touches: np.ndarray
    mesh: Any
    seconds: float
    message: str = ""
    normal_error: np.ndarray | None = None

    def at(self, travel: float, field: str = "uncertainty") -> float:
        """``field`` at a travel length, linearly interpolated between checkpoints.

        NaN outside the recorded range (before the first contact or past the end of the run).
        Touch probes record only after each touch, so their checkpoints are irregular.
        """
        t = np.asarray(self.travel)
        if len(t) == 0 or travel < t[0] - 1e-9 or travel > t[-1] + 1e-9:
            return math.nan
        return float(np.interp(travel, t, np.asarray(getattr(self, field), float)))

    def history(self) -> metrics.History:
        return metrics.History(self.travel, self.n_points, self.uncertainty, self.hausdorff)


# ---------------------------------------------------------------------------------------------
# geometry of the true object (the ideal controller)


def project_to_surface(shape: Shape, q: jax.Array, iters: int = 4) -> jax.Array:
    """Closest-point projection onto the zero level set of the true SDF (Newton steps)."""

    def body(_, p):
        g = jax.grad(shape.sdf)(p)
        g = g / jnp.maximum(jnp.linalg.norm(g), 1e-12)
        return p - shape.sdf(p) * g

    return jax.lax.fori_loop(0, iters, body, q)


def slide_step(
    shape: Shape, state: GPISState, p: jax.Array, d: jax.Array, step: float, iters: int = 24
) -> jax.Array:
    """One ideal sliding step: move ``step`` along the unit tangent ``d``, then along the GP's
    inward normal until contact (what the normal-velocity task of eq. 11 does), so the probe
    wraps around convex edges instead of sticking to them; a final closest-point projection puts
    it exactly on the true surface. If that lands more than 1.5 steps away (a poor early normal),
    the closest-point projection of the stepped point is used instead."""
    q = p + step * d
    n = gpis.normal(state, q)
    n_true = jax.grad(shape.sdf)(q)
    n = jnp.where(jnp.linalg.norm(n) > 0.5, n, n_true / jnp.maximum(jnp.linalg.norm(n_true), 1e-12))
    along = project_to_surface(
        shape, jax.lax.fori_loop(0, iters, lambda _, x: x - shape.sdf(x) * n, q)
    )
    closest = project_to_surface(shape, q)
    # a poor early normal can send the ray far across the object: keep steps local
    return jnp.where(jnp.linalg.norm(along - p) <= 1.5 * step, along, closest)


def ray_cast(shape: Shape, origin, direction, max_distance: float = 3.0, tol: float = 1e-6):
    """Sphere tracing along a ray. Returns ``(hit, t)`` with the hit point ``origin + t d``."""
    o = np.asarray(origin, float)
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    t = 0.0
    for _ in range(512):
        s = float(shape.sdf(o + t * d))
        if s < tol:
            return True, t
        t += max(s, tol)
        if t > max_distance:
            break
    return False, t


# ---------------------------------------------------------------------------------------------
# jitted sliding segments


@partial(
    jax.jit,
    static_argnames=(
        "shape",
        "acquisition",
        "spacing",
        "alpha",
        "max_steps",
        "normals",
        "magnitude",
    ),
)
def _greedy_segment(
    state,
    p,
    prev,
    travel,
    target,
    path,
    count,
    *,
    shape,
    acquisition,
    spacing,
    alpha,
    max_steps,
    normals="none",
    magnitude=5.0,
):
    """Greedy sliding until ``travel >= target``: one GP update and one eq.-28 step per sample."""

    def cond(c):
        # stop at the target travel, the step budget, or when blocked for 8 steps in a row
        return (c[3] < target) & (c[7] < max_steps) & (c[6] < 8)

    def body(c):
        state, p, prev, travel, path, count, stall, it = c
        d = greedy_direction(state, p, acquisition, alpha, fallback=prev)
        dn = jnp.linalg.norm(d)
        # nothing to follow yet (first contact): any tangent of the estimated surface
        n = gpis.normal(state, p)
        axis = jnp.eye(3, dtype=p.dtype)[jnp.argmin(jnp.abs(n))]
        d = jnp.where(dn > 0, d, tangent_projector(n) @ axis)
        d = d / jnp.maximum(jnp.linalg.norm(d), 1e-12)
        p_new = slide_step(shape, state, p, d, spacing)
        step = jnp.linalg.norm(p_new - p)
        # samples are taken per distance travelled: a blocked step records nothing
        moved = step >= 0.5 * spacing
        state = jax.lax.cond(
            moved,
            lambda s: _observe_contact(s, shape, p_new, normals, magnitude),
            lambda s: s,
            state,
        )
        path = path.at[jnp.minimum(count, path.shape[0] - 1)].set(p_new)
        stall = jnp.where(moved, 0, stall + 1)
        return (state, p_new, d, travel + step, path, count + moved, stall, it + 1)

    c = (state, p, prev, travel, path, count, jnp.int32(0), jnp.int32(0))
    state, p, prev, travel, path, count, _, _ = jax.lax.while_loop(cond, body, c)
    return state, p, prev, travel, path, count


@partial(jax.jit, static_argnames=("shape", "spacing", "max_steps", "normals", "magnitude"))
def _follow_segment(
    state,
    p,
    waypoints,
    n_wp,
    travel,
    budget,
    path,
    count,
    *,
    shape,
    spacing,
    max_steps,
    normals="none",
    magnitude=5.0,
):
    """Slide towards successive waypoints (projected into the GP tangent plane), sampling."""

    def cond(c):
        return (c[2] < n_wp) & (c[3] < budget) & (c[6] < max_steps)

    def body(c):
        state, p, j, travel, path, count, it = c
        w = waypoints[jnp.minimum(j, waypoints.shape[0] - 1)]
        n = gpis.normal(state, p)
        delta = tangent_projector(n) @ (w - p)
        dist = jnp.linalg.norm(delta)
        reached = dist < spacing
        d = delta / jnp.maximum(dist, 1e-12)
        p_new = jnp.where(reached, p, slide_step(shape, state, p, d, spacing))
        step = jnp.linalg.norm(p_new - p)
        # a sample per `spacing` of travel; a waypoint the probe cannot get closer to (blocked
        # by the true surface) is skipped
        moved = step >= 0.5 * spacing
        state = jax.lax.cond(
            moved,
            lambda s: _observe_contact(s, shape, p_new, normals, magnitude),
            lambda s: s,
            state,
        )
        path = path.at[jnp.minimum(count, path.shape[0] - 1)].set(p_new)
        count = count + moved.astype(count.dtype)
        advance = reached | ~moved
        return (state, p_new, j + advance.astype(j.dtype), travel + step, path, count, it + 1)

    c = (state, p, jnp.int32(0), travel, path, count, jnp.int32(0))
    state, p, _, travel, path, count, _ = jax.lax.while_loop(cond, body, c)
    return state, p, travel, path, count


# ---------------------------------------------------------------------------------------------


class _Run:
    """Book-keeping shared by all strategies: data, metrics at checkpoints, progress output."""

    def __init__(self, shape, strategy, params, cfg, budget, key, progress, acquisition):
        self.shape, self.strategy, self.cfg, self.budget = shape, strategy, cfg, budget
        self.params, self.progress, self.acquisition = params, progress, acquisition
        self.key = key
        self.bounds = shape.bounds(margin=cfg.margin)
        # capacity for every sample of the whole budget (no growth inside the jitted loop)
        rows = cfg.rows_per_contact
        n_max = int(budget / cfg.spacing * 1.3) * rows + 400
        if strategy in ("random_probe", "active_probe"):
            per = rows + int(cfg.approach_length / cfg.spacing)
            n_max = int(budget / cfg.lift_cost + 2) * per + 400
        self.capacity = int(math.ceil(n_max / 128) * 128)
        dtype = jnp.result_type(float)
        self.state = gpis.init(params, self.capacity, 3, dtype, gradients=cfg.normals != "none")
        self.path: list[np.ndarray] = []
        self.contact: list[bool] = []
        self.touches: list[np.ndarray] = []
        keys = ("travel", "n_points", "uncertainty", "hausdorff", "chamfer", "normal_error")
        self.hist = {k: [] for k in keys}
        self.mesh = None
        self.next_checkpoint = 0.0
        self.idle_rounds = 0
        self.t0 = time.perf_counter()
        self.truth = shape.sample_surface(cfg.hausdorff_samples, key)
        self.truth_normals = np.asarray(shape.normal_batch(jnp.asarray(self.truth)))

    # -- data ---------------------------------------------------------------------------------
    def add_points(self, X, y):
        X = jnp.asarray(np.asarray(X), self.state.dtype)
        y = jnp.asarray(np.asarray(y), self.state.dtype)
        cfg = self.cfg
        for i in range(len(X)):
            if float(y[i]) == 0.0 and cfg.normals != "none":
                s = _contact_jit(self.state, self.shape, X[i], cfg.normals, cfg.normal_magnitude)
            else:
                s = _add_jit(self.state, X[i], y[i])
            if int(s.status) == gpis.Status.OK:
                self.state = s
            else:
                self.state = self.state._replace(n_rejected=s.n_rejected)

    def approach(self):
        """Move along the start direction until the first contact; record free space on the way."""
        cfg, shape = self.cfg, self.shape
        d = np.asarray(cfg.start_direction, float)
        d /= np.linalg.norm(d)
        centre = self.bounds.mean(0) + np.asarray(cfg.start_offset, float)
        reach = 0.5 * np.linalg.norm(self.bounds[1] - self.bounds[0]) + 0.1
        origin = centre - reach * d
        hit, t = ray_cast(shape, origin, d, max_distance=2 * reach)
        t = t if hit else 2 * reach
        free = [
            origin + s * d
            for s in np.arange(0.0, t, cfg.spacing)
            if float(shape.sdf(origin + s * d)) > cfg.free_min_distance
        ]
        self.add_points(np.array(free).reshape(-1, 3), np.ones(len(free)))
        if not hit:  # the probe went all the way and found free space only
            self.log(free, False)
            return None
        contact = origin + t * d
        self.add_points(contact[None], [0.0])
        self.log(free, False)
        self.log([contact], True)
        return contact

    def log(self, points, contact: bool):
        self.path.extend(np.asarray(points).reshape(-1, 3))
        self.contact.extend([contact] * len(points))

    # -- metrics ------------------------------------------------------------------------------
    def record(self, travel: float, force: bool = False) -> bool:
        """Metrics at a checkpoint; returns True when the run should stop on ``u_threshold``."""
        final = travel >= self.budget - 1e-9
        if not (force or final) and travel + 1e-9 < self.next_checkpoint:
            return False
        if self.hist["travel"] and travel <= self.hist["travel"][-1] + 1e-12:
            return False  # already recorded at this travel
        while self.next_checkpoint <= travel + 1e-9:
            self.next_checkpoint = self._after(self.next_checkpoint)
        mesh = surface.extract_mesh(self.state, self.bounds, self.cfg.mesh_resolution)
        if mesh.is_empty:
            U = H = C = A = math.nan
        else:
            U = surface.surface_average(mesh.vertices, mesh.faces, mesh.variance)
            H = metrics.hausdorff(mesh, self.truth, n_samples=self.cfg.hausdorff_samples)
            C = metrics.chamfer(mesh, self.truth, n_samples=self.cfg.hausdorff_samples)
            A = metrics.normal_error(self.state, self.truth, self.truth_normals)
        self.mesh = mesh
        for k, v in zip(self.hist, (travel, int(self.state.n), U, H, C, A), strict=True):
            self.hist[k].append(v)
        if self.progress:
            print(
                f"  [{self.strategy:>13}] travel {travel:5.2f}/{self.budget:.2f} m  "
                f"n={int(self.state.n):5d}  U={U:.4f}  H={H:.4f} m  "
                f"({time.perf_counter() - self.t0:5.1f} s)",
                flush=True,
            )
        thr = self.cfg.u_threshold
        return thr is not None and np.isfinite(U) and U < thr

    def stalled(self, before: float, travel: float) -> bool:
        """Count an outer round of a strategy loop; True after ``_MAX_IDLE_ROUNDS`` rounds in a
        row without travel (neither the greedy step nor a re-plan moves the probe, e.g. at the
        maximum of a normal-finding acquisition): the loop then stops instead of spinning."""
        self.idle_rounds = self.idle_rounds + 1 if travel <= before + 1e-6 else 0
        if self.idle_rounds < _MAX_IDLE_ROUNDS:
            return False
        self.record(travel, force=True)
        return True

    def _after(self, t: float) -> float:
        """The checkpoint following travel ``t`` (the budget when none is left)."""
        cps = self.cfg.checkpoints
        if cps is None:
            return t + self.cfg.checkpoint
        later = [c for c in sorted(cps) if c > t + 1e-9]
        return later[0] if later else max(self.budget, t) + 1.0

    def plan_mesh(self):
        return surface.extract_mesh(self.state, self.bounds, self.cfg.plan_resolution)

    def result(self, status: str, message: str = "") -> ExploreResult:
        h = {k: np.asarray(v, float) for k, v in self.hist.items()}
        return ExploreResult(
            strategy=self.strategy,
            status=status,
            travel=h["travel"],
            n_points=h["n_points"].astype(int),
            uncertainty=h["uncertainty"],
            hausdorff=h["hausdorff"],
            chamfer=h["chamfer"],
            state=self.state,
            path=np.array(self.path).reshape(-1, 3),
            in_contact=np.array(self.contact, bool),
            touches=np.array(self.touches).reshape(-1, 3),
            mesh=self.mesh,
            seconds=time.perf_counter() - self.t0,
            message=message,
            normal_error=h["normal_error"],
        )


#: public name of the jitted greedy sliding segment (pure; vmappable over start points, see
#: docs/sweeps.md)
greedy_segment = _greedy_segment

_add_jit = jax.jit(gpis._add_impl)
_contact_jit = jax.jit(_observe_contact, static_argnums=(1, 3, 4))


def _slide_greedy(run: _Run, p, travel, until, prev):
    cfg = run.cfg
    dtype = run.state.dtype
    max_steps = _bucket(int(math.ceil((until - travel) / cfg.spacing * 4)) + 8)
    state, p, prev, travel, buf, count = _greedy_segment(
        run.state,
        jnp.asarray(p, dtype),
        jnp.asarray(prev, dtype),
        jnp.asarray(travel, dtype),
        jnp.asarray(until, dtype),
        jnp.zeros((max_steps + 1, 3), dtype),
        jnp.int32(0),
        shape=run.shape,
        acquisition=run.acquisition,
        spacing=cfg.spacing,
        alpha=cfg.alpha,
        max_steps=max_steps,
        normals=cfg.normals,
        magnitude=cfg.normal_magnitude,
    )
    run.state = state
    run.log(np.asarray(buf[: int(count)]), True)
    return np.asarray(p), float(travel), np.asarray(prev)


def _bucket(k: int) -> int:
    """Round a static loop bound up to a power of two so segments share compilations."""
    return 1 << max(4, int(k - 1).bit_length())


def _slide_path(run: _Run, p, travel, points, budget):
    cfg = run.cfg
    dtype = run.state.dtype
    pts = np.asarray(points)[:_MAX_WAYPOINTS]
    wp = np.zeros((_MAX_WAYPOINTS, 3))
    wp[: len(pts)] = pts
    length = float(np.linalg.norm(np.diff(np.vstack([p, pts]), axis=0), axis=1).sum())
    max_steps = _bucket(int(3 * length / cfg.spacing) + len(pts) + 8)
    state, p, travel, buf, count = _follow_segment(
        run.state,
        jnp.asarray(p, dtype),
        jnp.asarray(wp, dtype),
        jnp.int32(len(pts)),
        jnp.asarray(travel, dtype),
        jnp.asarray(budget, dtype),
        jnp.zeros((max_steps + 1, 3), dtype),
        jnp.int32(0),
        shape=run.shape,
        spacing=cfg.spacing,
        max_steps=max_steps,
        normals=cfg.normals,
        magnitude=cfg.normal_magnitude,
    )
    run.state = state
    run.log(np.asarray(buf[: int(count)]), True)
    return np.asarray(p), float(travel)


_MAX_IDLE_ROUNDS = 3  # outer rounds without travel before a run gives up ("stalled")


def _explore_greedy(run: _Run, p, retarget: bool):
    cfg, travel = run.cfg, 0.0
    prev = np.zeros(3)
    while travel < run.budget - 1e-9:
        start = travel
        until = min(run.next_checkpoint, run.budget)
        if retarget:
            until = min(until, travel + cfg.checkpoint)
        p, travel_new, prev = _slide_greedy(run, p, travel, until, prev)
        stuck = travel_new <= travel + 1e-6
        travel = travel_new
        if run.record(travel):
            return "threshold"
        if retarget or stuck:
            # a local maximum of the acquisition (or a weak gradient): re-target globally to the
            # mesh vertex of largest acquisition
            mesh = run.plan_mesh()
            if not mesh.is_empty:
                v_here = float(gpis.variance(run.state, jnp.asarray(p, run.state.dtype)))
                if stuck or v_here < cfg.retarget_ratio * float(mesh.variance.max()):
                    plan = global_path(run.state, p, mesh, run.acquisition)
                    p, travel = _slide_path(run, p, travel, plan.points, run.budget)
                    prev = np.zeros(3)
                    if run.record(travel):
                        return "threshold"
        if run.stalled(start, travel):
            return "stalled"
    return "ok"


def _explore_global(run: _Run, p):
    cfg, travel = run.cfg, 0.0
    while travel < run.budget - 1e-9:
        before = travel
        mesh = run.plan_mesh()
        if not mesh.is_empty:
            plan = global_path(run.state, p, mesh, run.acquisition)
            pts = truncate_path(plan.points, cfg.t_star, cfg.min_horizon)
            if len(pts) < 2 and plan.length < cfg.spacing:
                pts = plan.points
            p, travel = _slide_path(run, p, travel, pts, min(run.budget, run.next_checkpoint))
        if travel <= before + 1e-6:
            # no mesh on the planning grid yet, or the plan led nowhere: a greedy stretch
            p, travel, _ = _slide_greedy(
                run, p, travel, min(travel + cfg.min_horizon, run.budget), np.zeros(3)
            )
        if run.record(travel):
            return "threshold"
        if run.stalled(before, travel):
            return "stalled"
    return "ok"


def _explore_probe(run: _Run, p, active: bool, rng: np.random.Generator):
    cfg, shape, travel = run.cfg, run.shape, 0.0
    n_free = int(round((cfg.approach_length - cfg.free_min_distance) / cfg.spacing)) + 1
    while travel < run.budget - 1e-9:
        if active:
            mesh = run.plan_mesh()
            if mesh.is_empty:
                target = shape.sample_surface(1, int(rng.integers(1 << 31)))[0]
            else:
                k = int(np.argmax(mesh.variance))
                v, n = mesh.vertices[k].astype(float), mesh.normals[k].astype(float)
                hit, t = ray_cast(shape, v + 0.2 * n, -n, max_distance=0.6)
                target = (
                    v + (0.2 - t) * n
                    if hit
                    else np.asarray(project_to_surface(shape, jnp.asarray(v)))
                )
        else:
            target = shape.sample_surface(1, int(rng.integers(1 << 31)))[0]
        n_true = np.asarray(shape.normal(jnp.asarray(target)))
        free = (
            target[None]
            + np.linspace(cfg.approach_length, cfg.free_min_distance, n_free)[:, None]
            * n_true[None]
        )
        travel += float(np.linalg.norm(target - p)) + cfg.lift_cost
        run.add_points(free, np.ones(len(free)))
        run.add_points(target[None], [0.0])
        run.touches.append(target)
        run.log(free, False)
        run.log([target], True)
        p = target
        if run.record(travel):
            return "threshold"
    return "ok"


def explore(
    shape: Shape,
    strategy: str = "greedy",
    budget: float = 4.0,
    params: GPISParams | None = None,
    key: Any = None,
    config: ExploreConfig | None = None,
    acquisition: Acquisition = variance,
    progress: bool = False,
    **overrides,
) -> ExploreResult:
    """Explore ``shape`` with one strategy until ``budget`` metres of travel are spent.

    Args:
        shape: the true object (:mod:`jaxgpis.shapes`).
        strategy: one of ``"greedy"``, ``"global"``, ``"random_probe"``, ``"active_probe"``,
            ``"greedy_global"``.
        budget: travel length (m) after the first contact.
        params: GPIS hyperparameters (the paper's by default).
        key: ``jax.random`` key or int seed (random probing, metric sampling).
        config: :class:`ExploreConfig`; keyword ``overrides`` replace single fields.
        acquisition: ``a(state, x)`` for greedy/global (variance by default; e.g.
            :func:`jaxgpis.acquisition.normal_finding`).
        progress: print a line per checkpoint.

    Returns:
        An :class:`ExploreResult`; ``status == "no_contact"`` (with empty histories and a message)
        if the start ray never meets the object.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r}; use one of {STRATEGIES}")
    if not (budget > 0 and math.isfinite(budget)):
        raise ValueError(f"budget must be a positive number of metres, got {budget}")
    cfg = dataclasses.replace(config or ExploreConfig(), **overrides)
    params = params or GPISParams()
    seed = (
        key
        if isinstance(key, int)
        else (0 if key is None else int(jax.random.randint(key, (), 0, 2**31 - 1)))
    )
    rng = np.random.default_rng(seed)
    run = _Run(shape, strategy, params, cfg, float(budget), seed, progress, acquisition)
    p = run.approach()
    if p is None:
        return run.result(
            "no_contact",
            "the start ray along start_direction never meets the object: no contact within reach",
        )
    run.record(0.0, force=True)
    if strategy == "greedy":
        status = _explore_greedy(run, p, retarget=False)
    elif strategy == "greedy_global":
        status = _explore_greedy(run, p, retarget=True)
    elif strategy == "global":
        status = _explore_global(run, p)
    else:
        status = _explore_probe(run, p, strategy == "active_probe", rng)
    return run.result(status)
