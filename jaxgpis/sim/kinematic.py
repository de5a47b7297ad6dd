"""The idealised sliding simulator's driver: any policy explored without physics (sec. VII-A).

:func:`explore` asks a policy (:mod:`jaxgpis.strategies.policies`) for plans and executes them
in the idealised world (:mod:`jaxgpis.sim.ideal`): the probe follows the plan's reference and is
projected back onto the true surface through its signed distance function. Tactile data are
recorded every ``spacing`` metres of travel (the paper's 5 Hz loop at a sliding speed of
``5 * spacing`` m/s): contacts (``c = 0``) while sliding, free-space points (``c = 1``) while
approaching. A run starts the paper's way: only a direction in which the object lies is known, and
the probe moves along it until the first contact. It ends when the travel budget is spent or the
uncertainty measure (eq. 8) drops below ``u_threshold``.

Metrics are an observer: they are evaluated at the checkpoints, and a plan split by a checkpoint
continues exactly where it stopped, so the checkpoint spacing never changes a run's path (only
``u_threshold``, a stopping rule evaluated at the checkpoints, reads them).

Strategies (each a policy): ``"greedy"`` (eq. 28, jitted ``while_loop`` segments),
``"global"`` (eq. 29 on the mesh, receding horizon, host re-plan between horizons),
``"random_probe"`` and ``"active_probe"`` (touch probing baselines charged the straight distance
plus ``lift_cost`` per touch), and ``"greedy_global"``, ours: greedy sliding that re-targets the
global variance maximum along a Dijkstra path whenever the local variance has dropped well below
it, so local detail is not bought at the price of coverage.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
import warnings
from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis import gpis, metrics, priors, surface
from jaxgpis.acquisition import SURFACE_STD_GRAD_FLOOR, Acquisition, surface_std, variance
from jaxgpis.gpis import GPISParams
from jaxgpis.numerics import pad_rows
from jaxgpis.shapes import Shape
from jaxgpis.sim import ideal
from jaxgpis.sim.explore_config import (  # noqa: F401  (public names of this module)
    MAX_RESOLUTION,
    MAX_ROWS,
    MIN_SPACING,
    MODELS,
    RECOMMENDED_MODEL,
    RECOMMENDED_STRATEGY,
    REFERENCE_DIAGONAL,
    STRATEGIES,
    ExploreConfig,
    ExploreResult,
    ModelSpec,
    SizeMismatchWarning,
    model_params,
    model_spec,
    scale_params,
    size_mismatch,
)
from jaxgpis.sim.ideal import (  # noqa: F401  (public names of this module since round 1)
    GreedyRun,
    greedy_run,
    project_to_surface,
    ray_cast,
    slide_step,
)
from jaxgpis.strategies import coverage, policies
from jaxgpis.strategies.policies import Observation, Plan, PlanKind, Policy

FLOAT32_RESOLUTION_RATIO = 0.25
"""In float32, :func:`explore` refuses an object whose coordinates are resolved more coarsely
than ``FLOAT32_RESOLUTION_RATIO * spacing``: the rule is ``eps32 * max|x| > 0.25 * spacing``
over the workspace bounds (``eps32 = 1.19e-7``), i.e. farther than about 21 km from the origin
at the default 1 cm spacing. Measured on the paper's box (greedy, 1 m,
``benchmarks/results/float32_offset.json``): at 10 km (``eps32 |x| = 0.12 spacing``) the
Hausdorff error is that of a run at the origin (0.27 m against 0.22-0.28 m from 0 to 1 km); at
100 km (1.2 spacing) the run did not finish in 900 s; at 1000 km (12 spacing) it ends "ok" with
0.69 m. Enable float64 or move the world frame near the object."""

_MAX_WAYPOINTS = 512
_MAX_IDLE_PLANS = 3  # plans in a row without travel before a run gives up ("stalled")
#: ``"global_touch"``: a path that ended more than this many ``spacing`` from its last
#: waypoint is followed by a touch at its target (:class:`policies.GlobalPolicy`)
TOUCH_MISSED_SPACINGS = 3.0


@functools.lru_cache(maxsize=16)
def _level_set_acquisition(length_unit: float) -> Acquisition:
    """:func:`~jaxgpis.acquisition.surface_std` with its gradient floor (per metre, at the
    paper's scale by default) per ``length_unit``; one function per unit, so its jitted
    callers compile once."""
    if length_unit == 1.0:
        return surface_std
    return partial(surface_std, grad_floor=SURFACE_STD_GRAD_FLOOR / length_unit)


def make_policy(strategy: str, cfg: ExploreConfig, acquisition: Acquisition = variance) -> Policy:
    """The policy of a strategy name, with its settings from ``cfg`` (its own lengths --
    the tabu radius and travel of failed targets, the coverage cost offset, the level-set
    gradient floor -- at the paper's values times ``cfg.length_unit``)."""
    u = cfg.length_unit
    G = policies.GlobalPolicy  # its own defaults are the paper-scale values
    tabu = dict(tabu_radius=G.tabu_radius * u, tabu_travel=G.tabu_travel * u)
    # the receding-horizon settings every mesh planner shares (GlobalPolicy's positional fields)
    horizon = (cfg.t_star, cfg.min_horizon, cfg.plan_resolution, cfg.spacing)
    if strategy == "greedy":
        return policies.Greedy(acquisition, plan_resolution=cfg.plan_resolution)
    if strategy == "global":
        return policies.GlobalPolicy(acquisition, *horizon, **tabu)
    if strategy == "global_touch":
        touch = TOUCH_MISSED_SPACINGS * cfg.spacing
        return policies.GlobalPolicy(
            acquisition, *horizon, touch_missed=touch, name="global_touch", **tabu
        )
    if strategy == "greedy_global":
        return policies.GreedyGlobal(
            acquisition, cfg.retarget_ratio, cfg.retarget_distance, cfg.plan_resolution
        )
    if strategy == "level_set":
        level = _level_set_acquisition(u)
        return policies.GlobalPolicy(level, *horizon, name="level_set", **tabu)
    if strategy == "coverage":
        d0 = coverage.CoveragePolicy.d0 * u
        return coverage.CoveragePolicy(acquisition, *horizon, d0=d0, **tabu)
    if strategy == "random_probe":
        return policies.RandomProbe()
    if strategy == "active_probe":
        return policies.ActiveProbe(plan_resolution=cfg.plan_resolution)
    raise ValueError(f"unknown strategy {strategy!r}; use one of {STRATEGIES}")


_add_jit = jax.jit(gpis.add)
_contact_jit = jax.jit(ideal.observe_contact, static_argnums=(3, 4, 5))


class Recorder:
    """The observer of one run: metrics at the checkpoints, progress output; it never changes
    the run."""

    def __init__(self, run: Run):
        cfg, shape = run.cfg, run.shape
        self.run = run
        self.truth = shape.sample_surface(cfg.hausdorff_samples, run.seed)
        self.truth_normals = np.asarray(shape.normal_batch(jnp.asarray(self.truth)))
        keys = ("travel", "n_points", "uncertainty", "hausdorff", "chamfer", "normal_error")
        self.hist: dict[str, list] = {k: [] for k in keys}
        self.mesh = None
        self.next = 0.0

    def _after(self, t: float) -> float:
        """The checkpoint following travel ``t`` (past the budget when none is left)."""
        cps, budget = self.run.cfg.checkpoints, self.run.budget
        if cps is None:
            return t + self.run.cfg.checkpoint
        later = [c for c in sorted(cps) if c > t + 1e-9]
        return later[0] if later else max(budget, t) + 1.0

    def due(self, travel: float) -> bool:
        return travel + 1e-9 >= self.next

    def record(self, travel: float) -> bool:
        """Metrics now; True when the run should stop on ``u_threshold``."""
        if self.hist["travel"] and travel <= self.hist["travel"][-1] + 1e-12:
            return False  # already recorded at this travel
        while self.next <= travel + 1e-9:
            self.next = self._after(self.next)
        run, cfg = self.run, self.run.cfg
        mesh = surface.extract_mesh(run.state, run.bounds, cfg.mesh_resolution)
        if mesh.is_empty:
            U = H = C = A = math.nan
        else:
            U = surface.surface_average(mesh.vertices, mesh.faces, mesh.variance)
            H = metrics.hausdorff(mesh, self.truth, n_samples=cfg.hausdorff_samples)
            C = metrics.chamfer(mesh, self.truth, n_samples=cfg.hausdorff_samples)
            A = metrics.normal_error(run.state, self.truth, self.truth_normals)
        self.mesh = mesh
        values = (travel, int(run.state.n), U, H, C, A)
        for k, v in zip(self.hist, values, strict=True):
            self.hist[k].append(v)
        if run.on_checkpoint is not None:
            run.on_checkpoint(dict(zip(self.hist, values, strict=True)))
        if run.progress:
            print(
                f"  [{run.strategy:>13}] travel {travel:5.2f}/{run.budget:.2f} m  "
                f"n={int(run.state.n):5d}  U={U:.4f}  H={H:.4f} m  "
                f"({time.perf_counter() - run.t0:5.1f} s)",
                flush=True,
            )
        thr = cfg.u_threshold
        return thr is not None and np.isfinite(U) and U < thr


#: how far inside the object (m, at the paper's scale) the re-aimed approach goes
_INSIDE_DEPTH = 0.01
#: how far out along the estimated normal (m, at the paper's scale) a touch's ray starts
_TOUCH_RAY_START = 0.2


def _inside_point_near(shape: Shape, c: np.ndarray, dtype, depth: float = _INSIDE_DEPTH):
    """A point of the object near ``c``: the nearest of 2000 surface samples, then ``depth``
    (m) inwards along its normal (or 30 % of it, for thin walls) where that is inside; None
    where no such point is found. (Sampling rather than projecting along the SDF's gradient,
    which vanishes on a medial axis, e.g. at the centre of a torus.)"""
    P = np.asarray(shape.sample_surface(2000, 0), float)
    p = jnp.asarray(P[np.argmin(np.linalg.norm(P - np.asarray(c)[None], axis=1))], dtype)
    n = shape.normal(p)
    for s in (depth, 0.3 * depth):
        q = p - s * n
        if bool(jnp.all(jnp.isfinite(q))) and float(shape.sdf(q)) < 0:
            return np.asarray(q, float)
    return None


class Run:
    """The idealised world of one run: the true shape, the data, the probe, travel, sensing and
    the model events (prior re-fits); :func:`drive` executes a policy's plans in it."""

    def __init__(self, shape, strategy, params, cfg, budget, seed, progress, on_checkpoint=None):
        self.shape, self.strategy, self.cfg, self.budget = shape, strategy, cfg, budget
        self.params, self.progress, self.seed = params, progress, seed
        self.on_checkpoint = on_checkpoint
        self.rng = np.random.default_rng(seed)
        self.bounds = shape.bounds(margin=cfg.margin)
        rows = cfg.rows_per_contact
        if strategy in ("random_probe", "active_probe"):
            per = rows + int(cfg.approach_length / cfg.spacing)
            n_max = int(budget / cfg.lift_cost + 2) * per + 400
            self.capacity = int(math.ceil(n_max / 128) * 128)
        else:
            self.capacity = ideal.run_capacity(budget, cfg.spacing, rows)
        if self.capacity > MAX_ROWS:
            gib = self.capacity**2 * 8 / 2**30
            raise ValueError(
                f"explore: budget {budget:g} m at spacing {cfg.spacing:g} m needs "
                f"{self.capacity} GP rows ({gib:.1f} GiB of factor), more than the limit of "
                f"{MAX_ROWS}: lower budget or raise spacing"
            )
        dtype = jnp.result_type(float)
        check_float32_resolution(self.bounds, cfg.spacing, dtype)
        self.state = gpis.init(params, self.capacity, 3, dtype, gradients=cfg.normals != "none")
        self.path: list[np.ndarray] = []
        self.contact: list[bool] = []
        self.touches: list[np.ndarray] = []
        self.next_refit = 0.0 if cfg.spec.prior else math.inf
        self.switched = False  # whether the model has switched to its GP (ModelSpec.params)
        self.full = False  # the buffers reached MAX_ROWS: later samples were not recorded
        # the last plan went (almost) nowhere: blocked steps are retaken in the sensed tangent
        # plane (ideal.slide_step) until a plan makes progress again
        self.escape = False
        self.t0 = time.perf_counter()

    # -- data ---------------------------------------------------------------------------------
    def add_points(self, X, y, free: bool = True):
        """Add samples; a contact (``y = 0``) is observed by the sensor (its normal and, with
        ``free``, the model's free space along it: :func:`jaxgpis.sim.ideal.observe_contact`)."""
        self.ensure_room(len(np.asarray(y).reshape(-1)) * self.cfg.rows_per_contact)
        X = jnp.asarray(np.asarray(X), self.state.dtype)
        y = jnp.asarray(np.asarray(y), self.state.dtype)
        cfg = self.cfg
        rows = cfg.free_rows if free else ()
        for i in range(len(X)):
            if float(y[i]) == 0.0 and (cfg.normals != "none" or rows):
                s = _contact_jit(
                    self.state, self.shape, X[i], cfg.normals, cfg.normal_magnitude, rows
                )
            else:
                s = _add_jit(self.state, X[i], y[i])
            if int(s.status) == gpis.Status.OK:
                self.state = s
            else:
                self.state = self.state._replace(n_rejected=s.n_rejected)

    def ensure_room(self, rows: int) -> None:
        """Grow the model's buffers (by 1.5x, up to :data:`MAX_ROWS`) so that ``rows`` more
        rows fit. The capacity a run starts with is an estimate (``ideal.run_capacity``); a
        run that samples more densely (a model with many rows per contact on an object with
        many short path segments: measured on the cracker box with ``"sensed"``, which filled
        its 5,120 rows before 4 m and then learned nothing more) grows instead. Where even
        :data:`MAX_ROWS` is too few, ``self.full`` is set and the run ends ``"full"``."""
        need = int(self.state.n) + int(rows)
        if need <= self.capacity:
            return
        if self.capacity >= MAX_ROWS:
            self.full = True
            return
        target = min(max(need, int(self.capacity * 1.5)), MAX_ROWS)
        self.state = gpis.ensure_capacity(self.state, target, growth=1.0)
        self.capacity = int(self.state.capacity)
        if need > self.capacity:
            self.full = True

    def refit_prior(self, travel: float) -> None:
        """Fit the superquadric prior to the contacts so far (model ``"prior"``) and swap it
        into the state: one forward solve, the factor is untouched."""
        cfg = self.cfg
        while self.next_refit <= travel + 1e-9:
            self.next_refit += cfg.prior_refit_distance
        path = np.array(self.path).reshape(-1, 3)
        contact = np.array(self.contact, bool)
        X = path[contact]
        if len(X) < max(cfg.prior_min_contacts, 4):
            return
        free = [path[~contact]]
        if cfg.prior_offsets:
            sel = X[::2]
            n = np.asarray(self.shape.normal_batch(jnp.asarray(sel)))
            free += [sel + d * n for d in cfg.prior_offsets]
        F = np.vstack(free)
        # padded to powers of two (at least 512 contacts and 1024 free points), so a run of up
        # to about 4 m compiles the fit once (a 3 m box run: 6 compilations, 7.9 s, before);
        # the masked rows cost the 40 Gauss-Newton steps little
        Xp, mask = pad_rows(X, 512)
        Fp, fmask = pad_rows(F, 1024)
        dtype = self.state.dtype
        spec = cfg.spec
        prior = prior_fit(
            jnp.asarray(Xp, dtype),
            jnp.asarray(mask),
            jnp.asarray(Fp, dtype),
            jnp.asarray(fmask),
            jnp.asarray(cfg.free_slope, dtype),
            jnp.asarray(spec.prior_fit_scale, dtype),
        )
        # the gate's free space: the model's free rows, and the fit's own free points (the
        # path off the surface and the points out along the sensed normals)
        seen_free = (
            np.vstack([self.free_rows(), F])
            if spec.prior_max_free_inside < 1.0
            else np.zeros((0, 3))
        )
        accepted = spec.accepts(prior, seen_free)
        if self.progress:
            print(
                f"  [{self.strategy:>13}] prior fit at {travel:.2f} m: cost "
                f"{float(prior.cost):.2g} m^2, free inside "
                f"{spec.free_inside(prior, seen_free):.3f}: {'used' if accepted else 'rejected'}",
                flush=True,
            )
        switch = spec.start_params != spec.params and not self.switched
        contradicted = (
            switch
            and not accepted
            and spec.switch_when_contradicted < 1.0
            and self.free_inside_estimate(seen_free if len(seen_free) else F)
            > spec.switch_when_contradicted
        )
        if contradicted and self.progress:
            print(f"  [{self.strategy:>13}] the start model contradicts its free space", flush=True)
        if switch and (accepted or spec.switch_without_prior or contradicted):
            # the first fit: switch from the start GP to the model's GP (one refactorisation
            # of the n rows so far; every later fit is one forward solve)
            X, y = gpis.valid_data(self.state)
            coef = self.state.coef
            coef = None if coef is None else np.asarray(coef)[: len(X)]
            state = gpis.fit(
                spec.params.cast(dtype),
                X,
                y,
                self.capacity,
                coef=coef,
                prior=prior if accepted else None,
            )
            if int(state.status) == gpis.Status.OK:
                self.state, self.switched = state, True
            return
        if switch:
            return  # no acceptable shape yet: stay with the model before the prior
        if not accepted:
            if self.state.prior is None or spec.keep_prior_on_reject:
                return  # no acceptable shape: keep the prior mean the state has
            prior = priors.constant_prior(float(self.state.params.prior_mean), dtype)
        state = _set_prior_jit(self.state, prior)
        if int(state.status) == gpis.Status.OK:
            self.state = state

    def free_inside_estimate(self, free: np.ndarray) -> float:
        """Fraction of the ``(k, 3)`` free-space points ``free`` inside the current estimate
        (posterior mean below 0)."""
        F = np.asarray(free, np.float64).reshape(-1, 3)
        if len(F) == 0:
            return 0.0
        return float(np.mean(surface.evaluate_mean(self.state, F) < 0.0))

    def free_rows(self) -> np.ndarray:
        """``(k, 3)`` inputs of the model's free-space value rows (target > 0)."""
        X, y = gpis.valid_data(self.state)
        free = X[y > 0]
        if self.state.coef is not None:
            c = np.asarray(self.state.coef)[: len(y)][y > 0]
            free = free[(c[:, 0] == 1) & np.all(c[:, 1:] == 0, axis=1)]
        return free

    def log(self, points, contact: bool):
        self.path.extend(np.asarray(points).reshape(-1, 3))
        self.contact.extend([contact] * len(points))

    def approach(self):
        """Move along the start direction until the first contact; record free space on the way.

        The ray passes through the centre of the object's bounds plus ``start_offset``. Where
        that misses the object (a banana, or a ring along its axis: the centre is outside it),
        the probe, having recorded the free space it went through, approaches again along the
        same direction through a point just inside the object nearest the centre, shifted by
        the same ``start_offset``; ``None`` when that misses too (an offset that aims beside
        the object).
        """
        contact = self._approach(self.cfg.start_offset)
        if contact is not None:
            return contact
        centre = np.asarray(self.shape.bounds(margin=self.cfg.margin)).mean(0)
        aim = _inside_point_near(
            self.shape, centre, self.state.dtype, depth=_INSIDE_DEPTH * self.cfg.length_unit
        )
        if aim is None:
            return None
        return self._approach(aim - centre + np.asarray(self.cfg.start_offset))

    def _approach(self, offset):
        cfg, shape = self.cfg, self.shape
        dtype = self.state.dtype
        origin, d, reach = ideal.start_ray(
            shape,
            jnp.asarray(cfg.start_direction, dtype),
            jnp.asarray(offset, dtype),
            cfg.margin,
        )
        if float(shape.sdf(origin)) <= 0.0:
            raise ValueError(
                "explore: the start point of the approach lies inside the object: change "
                "start_offset or margin"
            )
        n_free = int(math.ceil(2 * float(reach) / cfg.spacing)) + 1
        hit, contact, free, ok = _approach_jit(
            origin,
            d,
            reach,
            jnp.asarray(cfg.spacing, dtype),
            cfg.free_min_distance,
            shape=shape,
            n_max=n_free,
        )
        free = np.asarray(free)[np.asarray(ok)]
        # distance-valued models label them by the distance along the ray to the contact
        dist = np.linalg.norm(free - np.asarray(contact)[None], axis=1) if bool(hit) else 1e3
        self.add_points(free, cfg.free_value(np.broadcast_to(dist, (len(free),))))
        self.log(free, False)
        if not bool(hit):  # the probe went all the way and found free space only
            return None
        contact = np.asarray(contact)
        self.add_points(contact[None], [0.0])
        self.log([contact], True)
        return contact

    # -- executing plans ----------------------------------------------------------------------
    def slide(self, plan: Plan, slide: ideal.Slide, until: float) -> ideal.Slide:
        """Execute a GREEDY or PATH plan until ``travel >= until`` (or the plan is done)."""
        cfg = self.cfg
        dtype = self.state.dtype
        kw = dict(
            shape=self.shape,
            normals=cfg.normals,
            magnitude=cfg.normal_magnitude,
            free=cfg.free_rows,
            retry=jnp.asarray(self.escape),
        )
        togo = until - float(slide.travel)
        until_ = jnp.asarray(until, dtype)
        spacing = jnp.asarray(cfg.spacing, dtype)
        if plan.kind == PlanKind.GREEDY:
            steps = int(math.ceil(togo / cfg.spacing * 4)) + 8
            run = partial(ideal.greedy_slide, acquisition=plan.acquisition, **kw)
            args = (until_, jnp.asarray(cfg.alpha, dtype), spacing)

            def done(slide):
                return int(slide.blocked) >= ideal.BLOCKED_LIMIT

        else:
            pts = plan.waypoints[:_MAX_WAYPOINTS]
            wp = jnp.asarray(np.pad(pts, ((0, _MAX_WAYPOINTS - len(pts)), (0, 0))), dtype)
            rest = np.vstack([np.asarray(slide.p)[None], pts[int(slide.waypoint) :]])
            length = float(np.linalg.norm(np.diff(rest, axis=0), axis=1).sum())
            steps = int(3 * min(length, togo) / cfg.spacing) + len(pts) + 8
            run = partial(ideal.path_slide, **kw)
            args = (wp, jnp.int32(len(pts)), until_, spacing)

            def done(slide):
                return int(slide.waypoint) >= len(pts)

        # chunks of at most SLIDE_CHUNK iterations, one compilation whatever the plan's length;
        # the carry continues exactly from chunk to chunk
        while steps > 0:
            limit = min(steps, SLIDE_CHUNK)
            self.ensure_room(limit * cfg.rows_per_contact)
            slide = slide._replace(state=self.state)
            slide, buf, count = run(slide, *args, max_steps=SLIDE_CHUNK, limit=jnp.int32(limit))
            self.state = slide.state
            self.log(np.asarray(buf)[: int(count)], True)  # host slice: no compile per count
            steps -= limit
            if float(slide.travel) >= until or done(slide) or int(count) == 0:
                break
        return slide

    def touch(self, plan: Plan, p: np.ndarray, travel: float) -> tuple[np.ndarray, float]:
        """Execute a TOUCH plan: lift off, move, touch down; returns the contact and travel."""
        cfg, shape = self.cfg, self.shape
        if plan.target is None:
            target = shape.sample_surface(1, int(self.rng.integers(1 << 31)))[0]
        else:
            v, n = plan.target, plan.normal
            out = _TOUCH_RAY_START * cfg.length_unit
            hit, t = ray_cast(shape, v + out * n, -n, max_distance=3 * out)
            target = (
                v + (out - t) * n if hit else np.asarray(project_to_surface(shape, jnp.asarray(v)))
            )
        n_true = np.asarray(shape.normal(jnp.asarray(target)))
        n_free = int(round((cfg.approach_length - cfg.free_min_distance) / cfg.spacing)) + 1
        offsets = np.linspace(cfg.approach_length, cfg.free_min_distance, n_free)
        free = target[None] + offsets[:, None] * n_true[None]
        travel += float(np.linalg.norm(target - p)) + cfg.lift_cost
        self.add_points(free, cfg.free_value(offsets))
        # the touch's own approach along the normal is its free space
        self.add_points(target[None], [0.0], free=False)
        self.touches.append(target)
        self.log(free, False)
        self.log([target], True)
        return target, travel

    def result(self, rec: Recorder | None, status: str, message: str = "") -> ExploreResult:
        hist = rec.hist if rec is not None else {k: [] for k in _HIST_KEYS}
        h = {k: np.asarray(v, float) for k, v in hist.items()}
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
            mesh=rec.mesh if rec is not None else None,
            seconds=time.perf_counter() - self.t0,
            message=message,
            normal_error=h["normal_error"],
        )


def check_float32_resolution(bounds: np.ndarray, spacing: float, dtype) -> None:
    """Refuse a float32 run whose coordinates are too coarse for the spacing (see
    :data:`FLOAT32_RESOLUTION_RATIO`)."""
    if jnp.dtype(dtype) != jnp.float32:
        return
    far = float(np.abs(bounds).max())
    resolution = float(jnp.finfo(jnp.float32).eps) * far
    if resolution > FLOAT32_RESOLUTION_RATIO * spacing:
        raise ValueError(
            f"explore: in float32 the coordinates of this workspace (up to {far:.3g} m from the "
            f"origin) are resolved to {resolution:.3g} m, coarser than "
            f"{FLOAT32_RESOLUTION_RATIO:g} * spacing = {FLOAT32_RESOLUTION_RATIO * spacing:.3g} m: "
            "enable float64 (jax.config.update('jax_enable_x64', True)), place the object "
            "nearer the origin, or raise spacing"
        )


def fit_prior_padded(X, mask, F, free_mask, slope=10.0, scale=0.02) -> priors.PriorParams:
    """The simulator's prior fit: :func:`jaxgpis.priors.fit_prior` of padded contacts ``X``
    and free points ``F`` with their validity masks (one program per padded size), with the
    prior's ``slope`` (1/m) and the Cauchy ``scale`` (m) of a run's config
    (``ExploreConfig.free_slope``, ``ModelSpec.prior_fit_scale``); :data:`prior_fit` is its
    jitted form, which the runs call."""
    return priors.fit_prior(X, mask, F, free_mask, slope=slope, scale=scale)


prior_fit = jax.jit(fit_prior_padded)
_set_prior_jit = jax.jit(lambda state, prior: gpis.set_prior(state, prior))
_HIST_KEYS = ("travel", "n_points", "uncertainty", "hausdorff", "chamfer", "normal_error")
_approach_jit = jax.jit(
    lambda o, d, r, sp, fm, *, shape, n_max: ideal.approach(shape, o, d, r, sp, fm, n_max),
    static_argnames=("n_max",),
)


SLIDE_CHUNK = 128
"""Iterations of one jitted slide call (its static path buffer); longer plans run in chunks."""


def drive(run: Run, rec: Recorder, policy: Policy, p: np.ndarray) -> str:
    """Ask ``policy`` for plans and execute them until the budget is spent; metrics are taken
    by ``rec`` at its checkpoints (splitting a plan there without changing it)."""
    pstate = policy.init(run.seed)
    travel, stalled, idle = 0.0, False, 0
    slide = ideal.Slide.start(run.state, p)
    last_kind, skipped = None, 0
    while travel < run.budget - 1e-9:
        obs = Observation(run.state, np.asarray(p), travel, stalled, run.bounds, skipped)
        plan, pstate = policy.plan(pstate, obs)
        start = travel
        if plan.kind == PlanKind.TOUCH:
            p, travel = run.touch(plan, np.asarray(p), travel)
            if travel + 1e-9 >= run.next_refit:
                run.refit_prior(travel)
            slide = ideal.Slide.start(run.state, p, travel=travel)
            if rec.due(travel) or travel >= run.budget - 1e-9:
                if rec.record(travel):
                    return "threshold"
        else:
            # a new plan: the greedy fallback direction restarts after a path
            prev = None if last_kind == PlanKind.PATH else slide.prev
            slide = ideal.Slide.start(run.state, p, prev=prev, travel=travel)
            end = min(travel + plan.replan_after, run.budget)
            while True:
                before = travel
                slide = run.slide(plan, slide, min(end, rec.next, run.next_refit, run.budget))
                travel, p = float(slide.travel), np.asarray(slide.p)
                if travel + 1e-9 >= run.next_refit:  # a model event, on its own schedule
                    run.refit_prior(travel)
                    slide = slide._replace(state=run.state)
                if rec.due(travel) or travel >= run.budget - 1e-9:
                    if rec.record(travel):
                        return "threshold"
                done = (
                    travel >= end - 1e-9
                    or int(slide.blocked) >= ideal.BLOCKED_LIMIT
                    or (plan.kind == PlanKind.PATH and int(slide.waypoint) >= len(plan.waypoints))
                    or travel <= before + 1e-12  # a segment that went nowhere ends its plan
                )
                if done or float(slide.travel) >= run.budget - 1e-9:
                    break
        last_kind = plan.kind
        skipped = int(slide.skipped) if plan.kind == PlanKind.PATH else 0
        run.escape = plan.kind != PlanKind.TOUCH and travel - start < run.cfg.spacing
        stalled = travel <= start + 1e-6
        idle = idle + 1 if stalled else 0
        if idle >= _MAX_IDLE_PLANS:
            rec.record(travel)
            return "stalled"
    return "ok"


def _warn_if_out_of_scale(shape: Shape, cfg: ExploreConfig) -> None:
    """A :class:`SizeMismatchWarning` (a ``UserWarning``) when the object is more than twice
    or less than half the size its lengths are made for (:data:`REFERENCE_DIAGONAL` times
    ``cfg.length_unit``): the paper's kernel length scale and sample spacing on a 10 cm object
    see one blob."""
    diag = float(shape.characteristic_size)
    ratio = size_mismatch(diag, cfg.length_unit)
    if ratio is None:
        return
    warnings.warn(
        f"explore: the object's diagonal is {diag:.3g} m, {ratio:.2g} x the "
        f"{REFERENCE_DIAGONAL * cfg.length_unit:.3g} m this config's lengths are made for "
        "(kernel length scale, sample "
        "spacing, step length): pass config=ExploreConfig().scaled("
        f"{diag / REFERENCE_DIAGONAL:.3g}) (and scale budget alike) to scale them to the object",
        SizeMismatchWarning,
        stacklevel=3,
    )


def explore(
    shape: Shape,
    strategy: str | Policy | None = None,
    budget: float = 4.0,
    params: GPISParams | None = None,
    key: Any = None,
    config: ExploreConfig | None = None,
    acquisition: Acquisition = variance,
    progress: bool = False,
    on_checkpoint: Callable[[dict], None] | None = None,
    **overrides,
) -> ExploreResult:
    """Explore ``shape`` with one strategy until ``budget`` metres of travel are spent.

    Args:
        shape: the true object (:mod:`jaxgpis.shapes`).
        strategy: one of :data:`STRATEGIES` (``"greedy"``, ``"global"``, ``"random_probe"``,
            ``"active_probe"``, ``"greedy_global"``, ``"coverage"``, ``"level_set"``), or any
            policy object (:mod:`jaxgpis.strategies.policies`). ``None`` (the default): the
            recommended configuration measured by ``benchmarks/shapes.py``,
            :data:`RECOMMENDED_STRATEGY` with :data:`RECOMMENDED_MODEL` (unless ``config`` or a
            ``model=`` override names the model). Naming a strategy keeps the config's model,
            the paper's by default: ``explore(shape, "greedy")`` is the paper's configuration.
        budget: travel length (m) after the first contact.
        params: GPIS hyperparameters (the paper's by default).
        key: ``jax.random`` key or int seed (random probing, metric sampling).
        config: :class:`ExploreConfig`; keyword ``overrides`` replace single fields.
        acquisition: ``a(state, x)`` for greedy/global (variance by default; e.g.
            :func:`jaxgpis.acquisition.normal_finding`).
        progress: print a line per checkpoint.
        on_checkpoint: ``f(row)`` called at every checkpoint as it is recorded, with ``row`` a
            dict of the histories' new entries (``travel``, ``n_points``, ``uncertainty``,
            ``hausdorff``, ``chamfer``, ``normal_error``): e.g. to log a long run to disk as it
            goes. An observer: it never changes the run.

    Returns:
        An :class:`ExploreResult`; ``status == "no_contact"`` (with empty histories and a message)
        if the start ray never meets the object.

    Raises:
        ValueError: bad settings (naming the field), a run beyond ``MAX_ROWS``, a start point
            inside the object, or a float32 run too far from the origin
            (:data:`FLOAT32_RESOLUTION_RATIO`), all before the exploration starts.
    """
    if strategy is None:
        strategy = RECOMMENDED_STRATEGY
        if config is None and "model" not in overrides:
            overrides = {**overrides, "model": RECOMMENDED_MODEL}
    if isinstance(strategy, str) and strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r}; use one of {STRATEGIES}")
    if not (budget > 0 and math.isfinite(budget)):
        raise ValueError(f"budget must be a positive number of metres, got {budget}")
    cfg = dataclasses.replace(config or ExploreConfig(), **overrides)
    _warn_if_out_of_scale(shape, cfg)
    # the prior model starts as the paper's GPIS and switches at its first prior fit
    params = params or cfg.spec.start_params
    policy = make_policy(strategy, cfg, acquisition) if isinstance(strategy, str) else strategy
    name = getattr(policy, "name", type(policy).__name__)
    seed = (
        key
        if isinstance(key, int)
        else (0 if key is None else int(jax.random.randint(key, (), 0, 2**31 - 1)))
    )
    run = Run(shape, name, params, cfg, float(budget), seed, progress, on_checkpoint)
    p = run.approach()
    if p is None:
        return run.result(
            None,
            "no_contact",
            "the start ray along start_direction never meets the object: no contact within reach",
        )
    if cfg.spec.prior:
        run.refit_prior(0.0)
    rec = Recorder(run)
    rec.record(0.0)
    status = drive(run, rec, policy, p)
    # full: the buffers could not grow and did fill (room is reserved per chunk for the worst
    # case, so a run near MAX_ROWS that still had room for what it sampled stays "ok")
    if status == "ok" and run.full and int(run.state.n) + run.cfg.rows_per_contact > run.capacity:
        return run.result(
            rec,
            "full",
            f"the model reached {MAX_ROWS} rows (MAX_ROWS) before the budget was spent: later "
            "samples were not recorded; lower budget or raise spacing",
        )
    if status == "ok" and (rec.mesh is None or rec.mesh.is_empty):
        return run.result(
            rec,
            "no_surface",
            "the final model has no zero level set inside the bounds (its mean does not change "
            "sign there): there is no learned surface to measure",
        )
    return run.result(rec, status)


def greedy_segment(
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
    """Greedy sliding until ``travel >= target`` (the round-1 signature, kept for callers;
    new code uses :func:`jaxgpis.sim.ideal.greedy_slide` or :func:`greedy_run`).

    Returns ``(state, p, prev, travel, path, count)`` with the samples appended to ``path``.
    """
    slide = ideal.Slide(
        state, p, prev, jnp.asarray(travel, state.dtype), jnp.int32(0), jnp.int32(0)
    )
    slide, buf, n = ideal.greedy_slide(
        slide,
        target,
        alpha,
        spacing,
        shape=shape,
        acquisition=acquisition,
        max_steps=max_steps,
        normals=normals,
        magnitude=magnitude,
    )
    idx = jnp.minimum(count + jnp.arange(buf.shape[0]), path.shape[0] - 1)
    keep = jnp.arange(buf.shape[0]) < n
    path = path.at[idx].set(jnp.where(keep[:, None], buf, path[idx]))
    return slide.state, slide.p, slide.prev, slide.travel, path, count + n
