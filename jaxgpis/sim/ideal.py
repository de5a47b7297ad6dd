"""The idealised world (paper sec. VII-A): the true object, contact and sensing, without physics.

The probe moves along a plan's reference and is projected back onto the true surface through
its signed distance function -- the ideal of what the compliant controller does. Everything here
is a pure JAX function of the world (the :class:`~jaxgpis.shapes.Shape`, a pytree: a mesh's
tables are arguments of the compiled programs, not constants baked into them) and numbers:

* :func:`slide_step`, :func:`project_to_surface`, :func:`approach` -- the geometry;
* :func:`greedy_slide` and :func:`path_slide` -- jitted sliding segments executing a
  ``GREEDY`` or ``PATH`` plan (:mod:`jaxgpis.strategies.policies`) one tactile sample per
  ``spacing`` of travel; both take and return a :class:`Slide` carry, so a segment split in two
  (e.g. at a metric checkpoint) continues exactly where it stopped;
* :func:`greedy_run` -- a whole greedy exploration (approach, first contact, sliding) as one pure
  function of its numeric settings, so ``jax.vmap`` sweeps explorations over step length,
  length scale, noise and start direction in one call.

The host-side driver that asks a policy for plans and observes metrics is
:func:`jaxgpis.sim.kinematic.explore`.
"""

from __future__ import annotations

import functools
import math
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis import gpis
from jaxgpis.acquisition import Acquisition, variance
from jaxgpis.gpis import GPISParams, GPISState
from jaxgpis.numerics import is_concrete
from jaxgpis.shapes import Shape
from jaxgpis.strategies.policies import greedy_reference, path_reference

__all__ = [
    "BLOCKED_LIMIT",
    "PROGRESS_MIN",
    "STALE_LIMIT",
    "GreedyRun",
    "Slide",
    "approach",
    "greedy_run",
    "greedy_slide",
    "observe_contact",
    "path_slide",
    "project_to_surface",
    "ray_cast",
    "run_capacity",
    "slide_step",
    "start_ray",
]

#: blocked steps in a row after which a sliding segment gives up (its plan is done)
BLOCKED_LIMIT = 8
#: steps in a row that bring the probe no closer to a path's next waypoint (by
#: :data:`PROGRESS_MIN` spacings) after which :func:`path_slide` skips that waypoint: the probe
#: circles it (measured: a banana run stepped back and forth between two points 1 cm apart for
#: 7 of its 8 m, a meat can run for 3 m, neither reaching nor skipping the waypoint)
STALE_LIMIT = 3
#: the least approach (in spacings) that counts as getting closer to a waypoint
PROGRESS_MIN = 0.1


def project_to_surface(shape: Shape, q: jax.Array, iters: int = 4) -> jax.Array:
    """Closest-point projection onto the zero level set of the true SDF (Newton steps)."""

    def body(_, p):
        g = jax.grad(shape.sdf)(p)
        g = g / jnp.maximum(jnp.linalg.norm(g), 1e-12)
        return p - shape.sdf(p) * g

    return jax.lax.fori_loop(0, iters, body, q)


def slide_step(
    shape: Shape,
    state: GPISState,
    p: jax.Array,
    d: jax.Array,
    step,
    iters: int = 24,
    retry: Any = True,
) -> jax.Array:
    """One ideal sliding step: move ``step`` along the unit tangent ``d``, then along the GP's
    inward normal until contact (what the normal-velocity task of eq. 11 does), so the probe
    wraps around convex edges instead of sticking to them; a final closest-point projection puts
    it exactly on the true surface. If that lands more than 1.5 steps away (a poor early normal),
    the closest-point projection of the stepped point is used instead.

    A step that does not move the probe (less than half a step: ``d``, in the GP's tangent
    plane, points into or out of the true surface where the GP's normal is far off) is taken
    again along ``d`` projected into the tangent plane of the sensed contact normal (the true
    normal at ``p``), so a wrong GP normal cannot pin the probe in place; ``retry`` (a bool, or
    a traced one) turns this on. The explorer turns it on only for a plan after one that went
    nowhere (:func:`greedy_slide`, :func:`path_slide`: ``retry``): a blocked step otherwise ends
    its plan, which then re-plans (measured: retrying every blocked step kept the global
    strategy sliding locally on the torus, median Hausdorff 8 % -> 35 % over 3 seeds)."""

    def one(d):
        q = p + step * d
        n = gpis.normal(state, q)
        n_true = jax.grad(shape.sdf)(q)
        n = jnp.where(
            jnp.linalg.norm(n) > 0.5, n, n_true / jnp.maximum(jnp.linalg.norm(n_true), 1e-12)
        )
        along = project_to_surface(
            shape, jax.lax.fori_loop(0, iters, lambda _, x: x - shape.sdf(x) * n, q)
        )
        closest = project_to_surface(shape, q)
        # a poor early normal can send the ray far across the object: keep steps local
        return jnp.where(jnp.linalg.norm(along - p) <= 1.5 * step, along, closest)

    def again():  # only for a pinned step: the sensed normal's grad stays off the hot path
        n_p = jax.grad(shape.sdf)(p)
        n_p = n_p / jnp.maximum(jnp.linalg.norm(n_p), 1e-12)
        t = d - jnp.dot(d, n_p) * n_p
        t_norm = jnp.linalg.norm(t)
        return jax.lax.cond(
            t_norm > 1e-6, lambda: one(t / jnp.maximum(t_norm, 1e-12)), lambda: first
        )

    first = one(d)
    pinned = jnp.asarray(retry) & (jnp.linalg.norm(first - p) < 0.5 * step)
    return jax.lax.cond(pinned, again, lambda: first)


def ray_cast(shape: Shape, origin, direction, max_distance: float = 3.0, tol: float = 1e-6):
    """Sphere tracing along a ray (host side). Returns ``(hit, t)``, the hit point
    ``origin + t d``."""
    o, d = jnp.asarray(origin, float), jnp.asarray(direction, float)
    hit, t = _trace_jit(shape, o, d, jnp.asarray(max_distance, o.dtype), tol)
    return bool(hit), float(t)


def _trace(shape: Shape, o, d, max_distance, tol: float = 1e-6, iters: int = 512):
    d = d / jnp.linalg.norm(d)

    def cond(c):
        t, i, hit = c
        return (~hit) & (i < iters) & (t <= max_distance)

    def body(c):
        t, i, _ = c
        s = shape.sdf(o + t * d)
        hit = s < tol
        return jnp.where(hit, t, t + jnp.maximum(s, tol)), i + 1, hit

    t, _, hit = jax.lax.while_loop(cond, body, (jnp.zeros((), o.dtype), 0, jnp.asarray(False)))
    return hit, t


# compiled once per shape (an eager while_loop would trace and compile on every call); the shape
# is a pytree argument, so a mesh's tables are inputs of the program, not constants in it
_trace_jit = jax.jit(_trace, static_argnums=(4, 5))


def observe_contact(
    state: GPISState, shape: Shape, p, normals: str, magnitude: float, free: tuple = ()
):
    """Record a contact at ``p`` (value 0) and, if the sensor gives them, its normal
    (``normals``: ``"none"``, ``"tangent"`` or ``"gradient"``, see :func:`jaxgpis.add_normal`;
    the idealised sensor reads the true shape's normal) and free space along it.

    ``free`` is a static tuple of ``(distance, value)`` pairs: for each, the point ``distance``
    metres out along the sensed normal is recorded with label ``value`` -- the free space the
    probe's own tip and shaft occupy (the controller holds the probe along the normal, eq. 11).
    A point that is not free (the shaft would meet another part of the object: the true distance
    is below half the offset) is not recorded, as a robot whose shaft touched would not.
    """
    zero = jnp.zeros((), p.dtype)
    if normals == "none":
        state = gpis.add(state, p, zero)
    else:
        n = shape.normal(p)
        mag = None if normals == "tangent" else magnitude
        state = gpis.add_normal(state, p, n, magnitude=mag, value=zero)
    if not free:
        return state
    n = shape.normal(p)
    for dist, value in free:
        q = p + jnp.asarray(dist, p.dtype) * n
        ok = shape.sdf(q) > 0.5 * dist
        label = jnp.asarray(value, p.dtype)
        state = jax.lax.cond(ok, lambda s, q=q, v=label: gpis.add(s, q, v), lambda s: s, state)
    return state


def start_ray(shape: Shape, direction, offset, margin: float):
    """``(origin, unit direction, reach)`` of the approach: the probe starts outside the
    object's bounds (plus ``margin``) and moves along ``direction`` through the bounds' centre
    shifted by ``offset``."""
    bounds = jnp.asarray(shape.bounds(margin=margin))
    d = jnp.asarray(direction)
    d = d / jnp.linalg.norm(d)
    centre = bounds.mean(0) + jnp.asarray(offset, d.dtype)
    # half the bounds' diagonal plus half the margin (0.1 m at the default 0.2): scales with
    # the object and the config
    reach = 0.5 * jnp.linalg.norm(bounds[1] - bounds[0]) + 0.5 * margin
    return centre - reach * d, d, reach


def approach(shape: Shape, origin, d, reach, spacing, free_min_distance, n_max: int):
    """Move along the start ray until the first contact (pure, jittable).

    Returns:
        ``(hit, contact, free, free_ok)``: whether the ray met the object within ``2 reach``,
        the ``(3,)`` contact point, ``(n_max, 3)`` free-space samples every ``spacing`` along the
        way and the ``(n_max,)`` mask of those recorded (before the contact and farther than
        ``free_min_distance`` from the surface).
    """
    hit, t = _trace(shape, origin, d, 2 * reach)
    t = jnp.where(hit, t, 2 * reach)
    s = jnp.arange(n_max, dtype=origin.dtype) * spacing
    free = origin[None] + s[:, None] * d[None]
    ok = (s < t) & (jax.vmap(shape.sdf)(free) > free_min_distance)
    return hit, origin + t * d, free, ok


class Slide(NamedTuple):
    """The carry of a sliding segment: everything a split segment needs to continue exactly.

    Attributes:
        state: the GPIS state.
        p: ``(3,)`` probe position (on the true surface).
        prev: ``(3,)`` previous step direction (the greedy fallback).
        travel: travel so far (m).
        blocked: steps in a row that could not move the probe.
        waypoint: index of the next waypoint (path segments).
        skipped: waypoints skipped because the probe could not move towards them: the step
            did not move it, or :data:`STALE_LIMIT` steps in a row brought it no closer
            (path segments; zero for a carry built without it).
        best: closest distance (m) to the next waypoint so far (path segments; ``inf`` when
            none yet, or None for a carry built without it).
        stale: steps in a row that brought the probe no closer to the next waypoint than
            ``best`` (path segments).
    """

    state: GPISState
    p: jax.Array
    prev: jax.Array
    travel: jax.Array
    blocked: jax.Array
    waypoint: jax.Array
    skipped: Any = 0
    best: Any = None
    stale: Any = 0

    @classmethod
    def start(cls, state: GPISState, p, prev=None, travel=0.0) -> Slide:
        p = jnp.asarray(p, state.dtype)
        prev = jnp.zeros(3, state.dtype) if prev is None else jnp.asarray(prev, state.dtype)
        zero = jnp.zeros((), jnp.int32)
        far = jnp.asarray(jnp.inf, state.dtype)
        return cls(state, p, prev, jnp.asarray(travel, state.dtype), zero, zero, zero, far, zero)

    def normalised(self) -> Slide:
        """The same carry with every optional field an array (one pytree structure for the
        jitted segments, whichever way the carry was built)."""
        best = jnp.inf if self.best is None else self.best
        return self._replace(
            skipped=jnp.asarray(self.skipped, jnp.int32),
            best=jnp.asarray(best, self.state.dtype),
            stale=jnp.asarray(self.stale, jnp.int32),
        )


class _Loop(NamedTuple):
    slide: Slide
    path: jax.Array  # (max_steps + 1, 3) contact samples of this call
    count: jax.Array  # samples written
    steps: jax.Array  # iterations of this call


def _steps_left(loop: _Loop, max_steps: int, limit) -> jax.Array:
    """Whether the loop may take another iteration: fewer than ``max_steps`` (the buffer) and,
    when given, fewer than the dynamic ``limit``."""
    more = loop.steps < max_steps
    return more if limit is None else more & (loop.steps < limit)


def _advance(
    loop: _Loop, shape, p_new, d, spacing, normals, magnitude, waypoint=None, free=()
) -> _Loop:
    """Take the step to ``p_new``; record a contact sample if the probe moved (samples are
    taken per distance travelled: a blocked step records nothing)."""
    sl = loop.slide
    step = jnp.linalg.norm(p_new - sl.p)
    moved = step >= 0.5 * spacing
    state = jax.lax.cond(
        moved,
        lambda s: observe_contact(s, shape, p_new, normals, magnitude, free),
        lambda s: s,
        sl.state,
    )
    path = loop.path.at[jnp.minimum(loop.count, loop.path.shape[0] - 1)].set(p_new)
    blocked = jnp.where(moved, 0, sl.blocked + 1)
    wp = sl.waypoint if waypoint is None else waypoint
    sl = sl._replace(
        state=state, p=p_new, prev=d, travel=sl.travel + step, blocked=blocked, waypoint=wp
    )
    return _Loop(sl, path, loop.count + moved.astype(jnp.int32), loop.steps + 1)


@partial(
    jax.jit,
    static_argnames=("acquisition", "max_steps", "normals", "magnitude", "free"),
)
def greedy_slide(
    slide: Slide,
    until,
    alpha,
    spacing,
    *,
    shape: Shape,
    acquisition: Acquisition = variance,
    max_steps: int,
    normals: str = "none",
    magnitude: float = 5.0,
    free: tuple = (),
    retry: Any = False,
    limit: Any = None,
) -> tuple[Slide, jax.Array, jax.Array]:
    """Greedy sliding (eq. 28) until ``travel >= until``, ``max_steps`` iterations, or
    :data:`BLOCKED_LIMIT` blocked steps in a row: one GP update and one step per sample
    (plus the free-space rows ``free`` of :func:`observe_contact`); ``retry``: a blocked step is
    retaken in the sensed tangent plane (:func:`slide_step`). ``limit`` (dynamic, optional):
    at most ``min(limit, max_steps)`` iterations, so calls with different step budgets share
    one compilation (``max_steps`` sizes the path buffer); the carry continues exactly in a
    next call.

    Returns:
        ``(slide, path, count)``: the carry, the ``(max_steps + 1, 3)`` contact samples of this
        call and how many were written.
    """

    def cond(c: _Loop):
        more = _steps_left(c, max_steps, limit)
        return (c.slide.travel < until) & more & (c.slide.blocked < BLOCKED_LIMIT)

    def body(c: _Loop):
        sl = c.slide
        d = greedy_reference(sl.state, sl.p, sl.prev, acquisition, alpha)
        p_new = slide_step(shape, sl.state, sl.p, d, spacing, retry=retry)
        return _advance(c, shape, p_new, d, spacing, normals, magnitude, free=free)

    dtype = slide.state.dtype
    slide = slide.normalised()
    c = _Loop(slide, jnp.zeros((max_steps + 1, 3), dtype), jnp.int32(0), jnp.int32(0))
    c = jax.lax.while_loop(cond, body, c)
    return c.slide, c.path, c.count


@partial(jax.jit, static_argnames=("max_steps", "normals", "magnitude", "free"))
def path_slide(
    slide: Slide,
    waypoints,
    n_waypoints,
    until,
    spacing,
    *,
    shape: Shape,
    max_steps: int,
    normals: str = "none",
    magnitude: float = 5.0,
    free: tuple = (),
    retry: Any = False,
    limit: Any = None,
) -> tuple[Slide, jax.Array, jax.Array]:
    """Slide towards successive waypoints (projected into the GP tangent plane) until all
    ``n_waypoints`` are reached, ``travel >= until`` or ``max_steps`` iterations (``limit``:
    as in :func:`greedy_slide`). A waypoint the probe cannot get closer to is skipped (and
    counted in ``slide.skipped``): when a step towards it does not move the probe (blocked by
    the true surface), or when :data:`STALE_LIMIT` steps in a row bring it no closer than it
    has been (by :data:`PROGRESS_MIN` spacings) -- where the estimate's tangent plane is far
    off the object's, the steps can circle the waypoint for ever, each moving the probe.

    Returns:
        ``(slide, path, count)`` as :func:`greedy_slide`; ``slide.waypoint`` is the next one.
    """

    def cond(c: _Loop):
        more = _steps_left(c, max_steps, limit)
        return (c.slide.waypoint < n_waypoints) & (c.slide.travel < until) & more

    def body(c: _Loop):
        sl = c.slide
        w = waypoints[jnp.minimum(sl.waypoint, waypoints.shape[0] - 1)]
        d, dist = path_reference(sl.state, sl.p, w)
        reached = dist < spacing
        p_new = jnp.where(reached, sl.p, slide_step(shape, sl.state, sl.p, d, spacing, retry=retry))
        moved = jnp.linalg.norm(p_new - sl.p) >= 0.5 * spacing
        # progress: closer to the waypoint than the probe has been since it became the next one
        # (Euclidean: the tangential ``dist`` is measured in a tangent plane that moves)
        here, dist_new = jnp.linalg.norm(w - sl.p), jnp.linalg.norm(w - p_new)
        closer = dist_new < jnp.minimum(sl.best, here) - PROGRESS_MIN * spacing
        stale = jnp.where(reached | ~moved | closer, 0, sl.stale + 1)
        circling = stale >= STALE_LIMIT
        passed = reached | ~moved | circling
        nxt = sl.waypoint + passed.astype(sl.waypoint.dtype)
        out = _advance(c, shape, p_new, d, spacing, normals, magnitude, waypoint=nxt, free=free)
        # reaching a waypoint is not a blocked step
        blocked = jnp.where(reached, sl.blocked, out.slide.blocked)
        skipped = out.slide.skipped + (~reached & (~moved | circling)).astype(jnp.int32)
        best = jnp.where(passed, jnp.inf, jnp.minimum(jnp.minimum(sl.best, here), dist_new))
        return out._replace(
            slide=out.slide._replace(
                blocked=blocked,
                prev=sl.prev,
                skipped=skipped,
                best=best.astype(sl.best.dtype),
                stale=jnp.where(passed, 0, stale).astype(jnp.int32),
            )
        )

    dtype = slide.state.dtype
    slide = slide.normalised()
    c = _Loop(slide, jnp.zeros((max_steps + 1, 3), dtype), jnp.int32(0), jnp.int32(0))
    c = jax.lax.while_loop(cond, body, c)
    return c.slide, c.path, c.count


# ---------------------------------------------------------------------------------------------
# a whole greedy exploration as one pure function


def run_capacity(budget: float, spacing: float, rows_per_contact: int = 1) -> int:
    """Buffer capacity for every sample of a run of ``budget`` metres (no growth inside jit)."""
    n_max = int(budget / spacing * 1.3) * rows_per_contact + 400
    return int(math.ceil(n_max / 128) * 128)


class GreedyRun(NamedTuple):
    """Outcome of :func:`greedy_run` (a pytree; batched under ``vmap``).

    Attributes:
        state: the final GPIS state.
        position: ``(3,)`` final probe position.
        travel: travel after the first contact (m).
        path: ``(max_steps + 1, 3)`` contact samples (first ``n_path`` valid).
        n_path: number of contact samples after the first contact.
        contact: whether the approach met the object.
        stalled: whether sliding stopped before the budget (blocked, or ``max_steps`` reached).
    """

    state: GPISState
    position: jax.Array
    travel: jax.Array
    path: jax.Array
    n_path: jax.Array
    contact: jax.Array
    stalled: jax.Array


def _greedy_run_impl(
    shape,
    param_leaves,
    direction,
    offset,
    budget,
    alpha,
    spacing,
    free_min_distance,
    *,
    capacity,
    max_steps,
    n_free,
    acquisition,
    normals,
    magnitude,
    margin,
    param_tree,
):
    # the parameters travel as leaves: a batching rule sees only arrays (GPISParams validates
    # host numbers when rebuilt, and JAX rebuilds trees of batching flags)
    params = jax.tree.unflatten(param_tree, param_leaves)
    dtype = jnp.result_type(direction)
    state = gpis.init(params, capacity, 3, dtype, gradients=normals != "none")
    origin, d, reach = start_ray(shape, direction, offset, margin)
    hit, contact, free, ok = approach(shape, origin, d, reach, spacing, free_min_distance, n_free)
    one = jnp.ones((), dtype)

    def add_free(i, s):
        return jax.lax.cond(ok[i], lambda s: gpis.add(s, free[i], one), lambda s: s, s)

    state = jax.lax.fori_loop(0, n_free, add_free, state)
    state = jax.lax.cond(
        hit, lambda s: observe_contact(s, shape, contact, normals, magnitude), lambda s: s, state
    )
    slide = Slide.start(state, contact)
    until = jnp.where(hit, budget, 0.0)
    slide, path, count = greedy_slide(
        slide,
        until,
        alpha,
        spacing,
        shape=shape,
        acquisition=acquisition,
        max_steps=max_steps,
        normals=normals,
        magnitude=magnitude,
    )
    stalled = hit & (slide.travel < budget)
    return GreedyRun(slide.state, slide.p, slide.travel, path, count, hit, stalled)


@functools.lru_cache(maxsize=32)
def _greedy_program(**static):
    """The jitted run for one set of static settings, with a batching rule: under ``vmap`` on
    XLA:CPU the runs of a batch execute one after another (``lax.map``), because batched LAPACK
    solves can deadlock the CPU thread pool (jaxlib 0.10.2, as many batched calls at once as
    there are cores); on other backends it is the ordinary ``vmap``. The shape is the first
    argument (a pytree): an unbatched shape is shared by every run, not broadcast."""
    run = functools.partial(_greedy_run_impl, **static)
    batched = jax.custom_batching.custom_vmap(run)

    @batched.def_vmap
    def _rule(axis_size, in_batched, shape, *args):
        def bcast(b, x):
            return x if b else jnp.broadcast_to(x, (axis_size, *jnp.shape(x)))

        shape_batched = any(jax.tree.leaves(in_batched[0]))
        if shape_batched:  # one shape per run (same structure): broadcast it like the numbers
            shape = jax.tree.map(bcast, in_batched[0], shape)
        args = jax.tree.map(bcast, list(in_batched[1:]), list(args))

        def one(a):
            return run(a[0], *a[1]) if shape_batched else run(shape, *a)

        every = (shape, tuple(args)) if shape_batched else tuple(args)
        if jax.default_backend() == "cpu":
            out = jax.lax.map(one, every)
        else:
            out = jax.vmap(one)(every)
        return out, jax.tree.map(lambda _: True, out)

    return jax.jit(batched)


def greedy_run(
    shape: Shape,
    params: GPISParams | None = None,
    start_direction=(-1.0, 0.0, -0.3),
    *,
    budget=4.0,
    alpha=0.04,
    spacing=0.01,
    start_offset=(0.0, 0.0, 0.0),
    free_min_distance=0.03,
    margin: float = 0.2,
    normals: str = "none",
    normal_magnitude: float = 5.0,
    acquisition: Acquisition = variance,
    capacity: int | None = None,
    max_steps: int | None = None,
    dtype=None,
) -> GreedyRun:
    """A whole greedy exploration (approach, first contact, eq.-28 sliding) as a pure function.

    The same world and the same sliding step as :func:`jaxgpis.sim.kinematic.explore` with
    ``strategy="greedy"``, without the host-side parts (metrics, and the global re-target when
    greedy stalls: here a stall ends the run and sets ``stalled``). Every numeric argument may be
    traced, so ``jax.vmap`` sweeps whole explorations::

        ls = jnp.array([0.1, 0.2, 0.3])
        runs = jax.vmap(lambda l, a: greedy_run(box, GPISParams(length_scale=l), budget=1.0,
                                                alpha=a))(ls, jnp.array([0.02, 0.04, 0.06]))
        runs.travel, runs.state.n      # (3,) each

    Args:
        shape: the true object (a pytree argument: compiled once per mesh instance or
            closed-form value).
        params: GPIS hyperparameters (the paper's by default; traceable leaves).
        start_direction: ``(3,)`` direction in which the object lies (traceable).
        budget: travel after the first contact (m).
        alpha: greedy step length (eq. 28).
        spacing: travel between tactile samples (m).
        start_offset: ``(3,)`` lateral offset of the start ray (m).
        free_min_distance: free-space samples only this far from the surface (m).
        margin: the approach starts outside the bounds plus this margin (m; static).
        normals: ``"none"``, ``"tangent"`` or ``"gradient"`` (static; see ``ExploreConfig``).
        normal_magnitude: gradient length for ``normals="gradient"`` (static).
        acquisition: ``a(state, x)`` (static).
        capacity: GP buffer rows (static). Default from ``budget / spacing`` (needs them
            concrete).
        max_steps: bound on sliding iterations (static). Default ``4 budget / spacing + 16``.
        dtype: float dtype (default: JAX's default float).

    Returns:
        A :class:`GreedyRun`.

    Raises:
        ValueError: if ``capacity``/``max_steps`` are needed from traced ``budget``/``spacing``.
    """
    params = params or GPISParams()
    rows = {"none": 1, "tangent": 3, "gradient": 4}.get(normals)
    if rows is None:
        raise ValueError(
            f"greedy_run: normals must be 'none', 'tangent' or 'gradient', got {normals!r}"
        )
    dtype = dtype or jnp.result_type(float)
    concrete = is_concrete(budget, spacing)
    if capacity is None or max_steps is None:
        if not concrete:
            raise ValueError(
                "greedy_run: pass capacity= and max_steps= when budget or spacing are traced"
            )
        b, sp = float(budget), float(spacing)
        if not (b > 0 and sp > 0 and math.isfinite(b) and math.isfinite(sp)):
            raise ValueError(f"greedy_run: budget and spacing must be positive, got {b}, {sp}")
        capacity = capacity or run_capacity(b, sp, rows) + 256
        max_steps = max_steps or int(4 * b / sp) + 16
    bounds = np.asarray(shape.bounds(margin=margin))
    n_free = int(np.linalg.norm(bounds[1] - bounds[0]) / 0.005) + 48  # approach samples bound
    as_f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    leaves, tree = jax.tree.flatten(params.cast(dtype))
    program = _greedy_program(
        param_tree=tree,
        capacity=int(capacity),
        max_steps=int(max_steps),
        n_free=n_free,
        acquisition=acquisition,
        normals=normals,
        magnitude=float(normal_magnitude),
        margin=float(margin),
    )
    return program(
        shape,
        leaves,
        as_f(start_direction),
        as_f(start_offset),
        as_f(budget),
        as_f(alpha),
        as_f(spacing),
        as_f(free_min_distance),
    )
