"""Normal finding in steps (paper sec. VII-B.2): greedy sliding with the normal-finding acquisition
(eq. 30) for a desired normal n_d1 until a(x) converges, then for n_d2, ... in one physics run.

The paper's PR2 looks for ``n_d1 = (0, -1, 0.1)`` on the salad bowl, and after convergence for
``n_d2 = (0, 1, 0.1)``; "the required travel length was approximately the shortest path (obtained
with a tape measure)". :func:`find_normals` runs the MJX loop in segments
(:func:`~jaxgpis.sim.physics.segments.run_segments`, or the C MuJoCo loop) and after each
segment evaluates ``a(x) = <n_d, n_F(x)>`` under the current GPIS at the point the strategy works at
(``slow.query``, the estimated surface point below the tip); when it exceeds ``threshold``, or
has converged below it (:func:`converged`: a local maximum of a(x), e.g. where the GP cannot
resolve the bowl's 6 mm lip), the step is done and the next desired normal takes over
(``n_desired`` is a leaf of the config: the same compiled program). :func:`surface_geodesic`
measures the shortest path on the true surface between two points (a k-nearest-neighbour
graph of dense surface samples whose edges stay on the surface, Dijkstra), the tape measure of
the comparison.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis import gpis
from jaxgpis.numerics import check_number, safe_unit
from jaxgpis.sim.physics.config import RolloutConfig
from jaxgpis.sim.physics.result import RolloutResult
from jaxgpis.sim.physics.segments import SegmentState, run_segments

if TYPE_CHECKING:  # pragma: no cover
    from jaxgpis.sim.physics.scene import Scene

__all__ = ["NormalStep", "NormalSteps", "converged", "find_normals", "surface_geodesic"]


class NormalStep(NamedTuple):
    """One desired normal of :func:`find_normals`.

    Attributes:
        n_desired: (3,) unit desired normal.
        found: the step converged within the run (``criterion`` says how).
        t: time of the check at which it did [s] (NaN if not found).
        travel: tip travel during this step [m] (from the previous step's end, or from the
            first contact for the first step).
        start, point: (3,) the estimated surface point (``slow.query``) where the step began
            (the first contact point for the first step) and where it ended.
        a: a(point) under the GPIS at that check (eq. 30).
        true_cos: <n_d, true outward normal of the shape at the point's surface projection>.
        criterion: what ended the step: ``"threshold"`` (a(x) > ``threshold``), ``"plateau"``
            (converged: a(x) above ``plateau_min`` and no higher than ``plateau_tol`` over its
            best before for ``plateau_window`` seconds) or ``""`` (not found).
    """

    n_desired: np.ndarray
    found: bool
    t: float
    travel: float
    start: np.ndarray
    point: np.ndarray
    a: float
    true_cos: float
    criterion: str = ""


def converged(
    t: np.ndarray,
    a: np.ndarray,
    threshold: float,
    plateau_window: float,
    plateau_tol: float,
    plateau_min: float,
) -> str:
    """Whether the checks ``(t, a)`` of one step (times [s] and a(x), oldest first) have
    converged: ``"threshold"`` when the last a exceeds ``threshold``; ``"plateau"`` when the
    step has run for ``plateau_window`` seconds, its best a is above ``plateau_min``, and the
    best a within the last ``plateau_window`` seconds is at most ``plateau_tol`` above the best
    before them (gradient ascent on a(x) has reached a local maximum below the threshold: e.g. a
    thin lip that the GP cannot resolve caps a); ``""`` otherwise."""
    t, a = np.asarray(t, np.float64), np.asarray(a, np.float64)
    if len(a) == 0:
        return ""
    if a[-1] > threshold:
        return "threshold"
    recent = t > t[-1] - plateau_window
    if recent.all():  # not yet a window long (always, for plateau_window = inf)
        return ""
    best_before, best_recent = a[~recent].max(), a[recent].max()
    if max(best_before, best_recent) > plateau_min and best_recent <= best_before + plateau_tol:
        return "plateau"
    return ""


class NormalSteps(NamedTuple):
    """Result of :func:`find_normals`: the run, one :class:`NormalStep` per desired normal, and
    the evolution of the acquisition at the checks (the paper's Fig. 5a): ``history`` has
    ``t`` (m,) [s], ``travel`` (m,) [m], ``step`` (m,) (index of the desired normal), ``a``
    (m,) and ``point`` (m, 3), one row per check after the first contact."""

    result: RolloutResult
    steps: list[NormalStep]
    history: dict[str, np.ndarray]


@jax.jit
def _acq(gp: Any, x: jax.Array, n_d: jax.Array) -> jax.Array:
    return jnp.dot(safe_unit(n_d), gpis.normal_or_zero(gp, x))  # 0 where undefined


def find_normals(
    scene: Scene,
    config: RolloutConfig,
    key: jax.Array,
    normals: Any = ((0.0, -1.0, 0.1), (0.0, 1.0, 0.1)),
    *,
    threshold: float = 0.95,
    plateau_window: float = 4.0,
    plateau_tol: float = 0.005,
    plateau_min: float = 0.9,
    segment_ticks: int = 2,
    loop: str = "mjx",
    explore: float = 0.0,
) -> NormalSteps:
    """Normal finding for each desired normal in turn, in one MJX run (see module docstring).

    Args:
        scene: a probe or arm scene.
        config: a :class:`~jaxgpis.sim.physics.config.RolloutConfig` with
            ``acquisition="normal"``; its duration (default: approach + ``explore_time``) is the
            budget for all steps; the run stops when the last normal is found.
        key: the run's key.
        normals: (k, 3) desired normals, in order (default: the paper's n_d1, n_d2).
        threshold: a step is done when a(x) > threshold at a check (the paper: a -> 1).
        plateau_window, plateau_tol, plateau_min: ... or when it has converged below the
            threshold (:func:`converged`: a(x) > ``plateau_min`` and not increased by more than
            ``plateau_tol`` over ``plateau_window`` seconds); ``plateau_window=inf``: the
            threshold only. Each step records which criterion ended it.
        segment_ticks: 5 Hz ticks between checks.
        loop: ``"mjx"`` (:func:`~jaxgpis.sim.physics.segments.run_segments`) or ``"c"``
            (:func:`~jaxgpis.sim.physics.c_loop.rollout_c` with ``between``).
        explore: seconds of shape exploration (the variance acquisition, eq. 9, with the
            config's other settings) after the first contact before the first step, as in the
            paper (normal finding on the GPIS learned by exploration); 0: the steps start at
            the first contact. The first step's travel and start point are counted from the
            end of the exploration; the duration must cover both. The switch of acquisition
            compiles the tick (MJX: the segment program) once more.

    Raises:
        ValueError: if ``config.acquisition`` is not ``"normal"`` or a normal is not a finite
            non-zero 3-vector.
    """
    if loop not in ("mjx", "c"):
        raise ValueError(f'loop must be "mjx" or "c", got {loop!r}')
    if config.acquisition != "normal":
        raise ValueError('find_normals needs a config with acquisition="normal"')
    nds = np.asarray(normals, np.float64).reshape(-1, 3)
    norms = np.linalg.norm(nds, axis=1)
    if not (np.all(np.isfinite(nds)) and np.all(norms > 0)):
        raise ValueError(f"find_normals: normals must be finite non-zero 3-vectors, got {nds}")
    nds = nds / norms[:, None]
    explore = check_number(explore, "find_normals: explore [s]", lo=0.0)
    config = dataclasses.replace(config, n_desired=tuple(nds[0]))
    if explore > 0:
        config = dataclasses.replace(config, acquisition="variance")
    steps: list[dict] = []
    hist: list[tuple] = []
    cur = dict(k=0, travel0=None, start=None, explore_until=None)

    def between(st: SegmentState):
        slow, travel = st.slow, float(st.travel)
        if not bool(slow.contacted):
            return None
        x = slow.query
        if explore > 0:
            if cur["explore_until"] is None:
                cur["explore_until"] = float(st.time) + explore
            if float(st.time) < cur["explore_until"]:
                return None
            if cur["start"] is None:  # exploration over: normal finding starts here
                cur.update(start=np.asarray(x), travel0=travel)
                cfg = dataclasses.replace(
                    st.cfg, acquisition="normal", n_desired=jnp.asarray(nds[0], x.dtype)
                )
                return slow, cfg, st.plan, False
        if cur["start"] is None:  # the first contact point
            n = int(slow.gp.n)
            X, y = np.asarray(slow.gp.X)[:n], np.asarray(slow.gp.y)[:n]
            cur["start"] = X[np.flatnonzero(y == 0)[0]] if np.any(y == 0) else np.asarray(x)
            cur["travel0"] = 0.0
        k = cur["k"]
        a = float(_acq(slow.gp, x, jnp.asarray(nds[k], x.dtype)))
        hist.append((float(st.time), travel, k, a, *np.asarray(x, np.float64)))
        mine = [h for h in hist if h[2] == k]
        why = converged(
            [h[0] for h in mine],
            [h[3] for h in mine],
            threshold,
            plateau_window,
            plateau_tol,
            plateau_min,
        )
        if not why:
            return None
        steps.append(
            dict(
                t=float(st.time),
                travel=travel - cur["travel0"],
                start=cur["start"],
                point=np.asarray(x),
                a=a,
                criterion=why,
            )
        )
        cur.update(k=k + 1, travel0=travel, start=np.asarray(x))
        if k + 1 == len(nds):
            return slow, st.cfg, st.plan, True
        cfg = dataclasses.replace(st.cfg, n_desired=jnp.asarray(nds[k + 1], x.dtype))
        return slow, cfg, st.plan, False

    if loop == "mjx":
        res = run_segments(scene, config, key, between, segment_ticks=segment_ticks)
    else:
        from jaxgpis.sim.physics.c_loop import rollout_c

        res = rollout_c(scene, config, key, between=between, segment_ticks=segment_ticks)
    out = []
    shape = scene.shape
    for k, n_d in enumerate(nds):
        if k < len(steps):
            s = steps[k]
            p = s["point"]
            n_true = np.asarray(shape.normal(jnp.asarray(p)), np.float64)
            out.append(
                NormalStep(
                    n_d,
                    True,
                    s["t"],
                    s["travel"],
                    s["start"],
                    p,
                    s["a"],
                    float(n_true @ n_d),
                    s["criterion"],
                )
            )
        else:
            nan3 = np.full(3, np.nan)
            start = cur["start"] if k == len(steps) and cur["start"] is not None else nan3
            out.append(NormalStep(n_d, False, np.nan, np.nan, start, nan3, np.nan, np.nan))
    h = np.asarray(hist, np.float64).reshape(-1, 7)
    history = dict(t=h[:, 0], travel=h[:, 1], step=h[:, 2].astype(int), a=h[:, 3], point=h[:, 4:])
    return NormalSteps(res, out, history)


def surface_geodesic(
    shape: Any,
    a: Any,
    b: Any,
    *,
    n_samples: int = 40000,
    k: int = 10,
    z_min: float = -np.inf,
    seed: int = 0,
) -> float:
    """Length of the shortest path on the true surface of ``shape`` from ``a`` to ``b`` (3,).

    ``n_samples`` surface samples (``shape.sample_surface``) plus the two points projected onto
    the surface form a graph: each point is joined to its ``k`` nearest neighbours by a straight
    edge if the edge's midpoint lies within an eighth of the edge length of the surface (so
    edges do not cut through a thin wall or across a gap); Dijkstra gives the shortest graph
    path, which overestimates the geodesic by ~4 % at these densities (zig-zag); pulling it
    taut on the surface (inner vertices moved towards the surface projection of their
    neighbours' midpoints) removes most of that (measured on a sphere's quarter great circle:
    +4.5 % from the graph, +0.02 % after; over a box edge +3 % remain, the projection cannot
    put a vertex on the edge). The surface includes every face of the shape: a bowl's outside
    bottom (on the table) too, so pass ``z_min`` for the part a robot can reach.

    Args:
        shape: a ``jaxgpis.shapes`` shape.
        a, b: (3,) points on or near the surface.
        n_samples, k, seed: graph density, neighbours per node, sampling seed.
        z_min: use only surface points above this height (e.g. a height restriction, or the
            table).

    Returns:
        The path length [m]; inf if no path exists in the graph.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    pts = np.asarray(shape.sample_surface(n_samples, seed), np.float64)
    ends = np.stack([np.asarray(a, np.float64), np.asarray(b, np.float64)])
    sdf = np.asarray(shape.sdf_batch(jnp.asarray(ends)), np.float64)
    nrm = np.asarray(shape.normal_batch(jnp.asarray(ends)), np.float64)
    ends = ends - sdf[:, None] * nrm  # onto the surface
    pts = pts[pts[:, 2] >= z_min]
    P = np.concatenate([ends, pts])
    k = min(k, len(P) - 1)
    dist, idx = cKDTree(P).query(P, k=k + 1)
    i = np.repeat(np.arange(len(P)), k)
    j, w = idx[:, 1:].ravel(), dist[:, 1:].ravel()
    mid = 0.5 * (P[i] + P[j])
    off = np.abs(np.asarray(shape.sdf_batch(jnp.asarray(mid)), np.float64))
    keep = off <= w / 8 + 1e-6
    g = coo_matrix((w[keep], (i[keep], j[keep])), shape=(len(P), len(P))).tocsr()
    d, pred = dijkstra(g, directed=False, indices=0, return_predecessors=True)
    if not np.isfinite(d[1]):
        return float("inf")
    path = [1]
    while path[-1] != 0:
        path.append(int(pred[path[-1]]))
    return min(float(d[1]), _pull_string(shape, P[path[::-1]]))


def _pull_string(shape: Any, pts: np.ndarray, iters: int = 300) -> float:
    """Length of a surface path after shortening it: each inner vertex moves halfway to the
    surface projection of its neighbours' midpoint (ends fixed), which removes the graph path's
    zig-zag. inf if a segment of the result leaves the surface (midpoint off it by more than an
    eighth of its length): then the caller keeps the graph length."""
    pts = np.array(pts, np.float64)
    if len(pts) < 3:
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    length = np.inf
    for it in range(iters):
        mid = 0.5 * (pts[:-2] + pts[2:])
        f = np.asarray(shape.sdf_batch(jnp.asarray(mid)), np.float64)
        nrm = np.asarray(shape.normal_batch(jnp.asarray(mid)), np.float64)
        pts[1:-1] = 0.5 * pts[1:-1] + 0.5 * (mid - f[:, None] * nrm)
        if it % 10 == 9:  # converged?
            new = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
            if length - new < 1e-6 * new:
                break
            length = new
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    mid = 0.5 * (pts[1:] + pts[:-1])
    off = np.abs(np.asarray(shape.sdf_batch(jnp.asarray(mid)), np.float64))
    return float(seg.sum()) if np.all(off <= seg / 8 + 1e-6) else float("inf")
