"""The outcome of a physics exploration run: :class:`RolloutResult`, its status codes, the
per-step contact statistics of the MJX loop (:class:`ContactStats`, :func:`stats_update`) and
:func:`add_metrics` (uncertainty, eq. 8, and Hausdorff distance at checkpoints; host-side).

Both loops (:mod:`~jaxgpis.sim.physics.mjx_loop`, :mod:`~jaxgpis.sim.physics.c_loop`) return it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis import gpis
from jaxgpis.gpis import GPISState

if TYPE_CHECKING:  # pragma: no cover
    from jaxgpis.sim.physics.config import RolloutConfig
    from jaxgpis.sim.physics.scene import Scene

__all__ = [
    "DIVERGED",
    "DIVERGED_FORCE",
    "DIVERGED_PENETRATION",
    "DIVERGED_STATUSES",
    "NO_CONTACT",
    "OK",
    "STALLED",
    "STATUS_NAMES",
    "ContactStats",
    "RolloutResult",
    "add_metrics",
    "final_status",
    "stats_init",
    "stats_update",
]

#: Status codes. ``diverged`` (the state became non-finite), ``diverged_penetration`` (the tip
#: went deeper than ``max_penetration``) and ``diverged_force`` (the filtered force exceeded
#: ``force_bound * f_max``): the run is frozen at its last good 5 Hz tick. ``stalled``: the run
#: touched but the tip travelled less than ``stall_fraction`` of ``alpha`` per 5 Hz tick over
#: the last ``stall_window`` seconds. ``no_contact``: nothing was ever touched.
OK, DIVERGED, NO_CONTACT, STALLED, DIVERGED_PENETRATION, DIVERGED_FORCE = 0, 1, 2, 3, 4, 5
STATUS_NAMES = ("ok", "diverged", "no_contact", "stalled", "diverged_penetration", "diverged_force")
DIVERGED_STATUSES = (DIVERGED, DIVERGED_PENETRATION, DIVERGED_FORCE)


def final_status(
    reason: Any,
    contacted: Any,
    travel: Any,
    travel_end: Any,
    sensed: Any,
    alpha: Any,
    stall_fraction: Any,
    window: int,
) -> Any:
    """The status of a run from its end state (jnp or numpy inputs; jittable).

    Args:
        reason: () int, the freeze reason (OK or one of :data:`DIVERGED_STATUSES`).
        contacted: () bool, a contact was recorded.
        travel: (T5,) travel at the start of each 5 Hz tick; travel_end: () at the end.
        sensed: (T5,) bool, contact sensed at each tick.
        alpha: () greedy step length; stall_fraction: ().
        window: stall window in 5 Hz ticks (static).

    Returns:
        () int32: ``reason`` if it is a divergence, else ``no_contact`` without contact, else
        ``stalled`` if the travel over the last ``window`` ticks is below ``stall_fraction *
        alpha * window`` and the first sensed contact came at least ``window`` ticks before the
        end, else ``ok``.
    """
    xp = np if isinstance(travel, np.ndarray) else jnp
    T = travel.shape[0]
    w = min(max(int(window), 1), T)
    first = xp.argmax(sensed)  # first sensed tick (0 if none; contacted covers that case)
    judged = xp.any(sensed) & (first <= T - w)
    moved = travel_end - travel[T - w]
    stalled = judged & (moved < stall_fraction * alpha * w)
    status = xp.where(stalled, STALLED, OK)
    status = xp.where(contacted, status, NO_CONTACT)
    return xp.where(reason != OK, reason, status).astype(xp.int32)


class ContactStats(NamedTuple):
    """Contact statistics over the physics steps of a run (all () arrays)."""

    touched: jax.Array  # bool: the force has exceeded the threshold at least once
    t_first: jax.Array  # time of the first touch [s] (inf before it)
    n_after: jax.Array  # physics steps since (and including) the first touch
    n_contact: jax.Array  # physics steps in contact
    f_sum: jax.Array  # sum of the force norm over the steps in contact [N]
    f_peak: jax.Array  # largest force norm since the first touch [N]
    pen: jax.Array  # deepest penetration [m]
    f_impact: jax.Array  # largest force norm within the impact window after the first touch


def stats_init(dtype: Any) -> ContactStats:
    """Statistics before the first physics step."""
    z = jnp.zeros((), dtype)
    return ContactStats(jnp.asarray(False), jnp.asarray(jnp.inf, dtype), z, z, z, z, z, z)


def stats_update(
    s: ContactStats,
    fn: jax.Array,
    pen: jax.Array,
    thr: jax.Array,
    time: jax.Array,
    impact_window: float = float("inf"),
) -> ContactStats:
    """Per physics step: contact statistics for the force norm ``fn``, penetration ``pen``,
    contact threshold ``thr`` and simulation time ``time`` (all ()); ``f_impact`` is the peak
    over the ``impact_window`` seconds from the first touch on."""
    inc = fn > thr
    touched = s.touched | inc
    a = touched.astype(fn.dtype)
    t_first = jnp.where(inc & ~s.touched, time, s.t_first)
    in_window = touched & (time <= t_first + impact_window)
    return ContactStats(
        touched,
        t_first,
        s.n_after + a,
        s.n_contact + inc.astype(fn.dtype),
        s.f_sum + jnp.where(inc, fn, 0.0),
        jnp.maximum(s.f_peak, a * fn),
        jnp.maximum(s.pen, pen),
        jnp.maximum(s.f_impact, jnp.where(in_window, fn, 0.0)),
    )


class RolloutResult(NamedTuple):
    """Outcome of one run (leading batch axis on every field for :func:`batch_rollout`).

    History fields are per 5 Hz tick (T5 = duration * 5), sampled after that tick's sensing.
    Fields are jax arrays from the MJX loop and numpy arrays (scalars: Python floats) from the C
    MuJoCo loop or after ``jax.tree.map(np.asarray, res)``.

    Attributes:
        status: () int: 0 ok, 1 diverged (non-finite), 2 no_contact, 3 stalled,
            4 diverged_penetration, 5 diverged_force (:data:`STATUS_NAMES`).
        t: (T5,) time of each 5 Hz tick [s].
        travel: (T5,) tip path length since the first recorded contact [m].
        n_points: (T5,) data points in the GPIS.
        uncertainty: (T5,) uncertainty measure (eq. 8), NaN except at metric checkpoints.
        hausdorff: (T5,) Hausdorff distance to the true shape [m], NaN except at checkpoints.
        sensed: (T5,) bool, contact sensed at that tick.
        contact_fraction: () fraction of physics steps in contact after the first touch.
        peak_force: () largest (filtered) tip force norm after the first touch [N], impacts
            included.
        impact_force: () peak (filtered) tip force norm during the first ``impact_window``
            seconds after the first touch [N]: the first impact.
        mean_force: () mean tip force norm over the physics steps in contact [N].
        max_penetration: () deepest tip penetration [m].
        first_contact_time: () time of the first touch [s] (inf if none).
        tip: (T100, 3) tip centre at the end of each 100 Hz tick.
        force: (T100,) tip force norm at the end of each 100 Hz tick [N].
        in_contact: (T100,) bool, force > threshold.
        q: (T100, n) joint positions at the end of each 100 Hz tick.
        query: (T5, 3) estimated surface point below the tip where the strategy's step was
            computed at that tick.
        target: (T5, 3) the strategy's target point, ``query`` plus the greedy step (eq. 28).
        gp: the final GPIS state (data in recording order: ``gp.X[:n]``, ``gp.y[:n]``).
    """

    status: jax.Array | np.ndarray
    t: jax.Array | np.ndarray
    travel: jax.Array | np.ndarray
    n_points: jax.Array | np.ndarray
    uncertainty: jax.Array | np.ndarray
    hausdorff: jax.Array | np.ndarray
    sensed: jax.Array | np.ndarray
    contact_fraction: jax.Array | np.ndarray | float
    peak_force: jax.Array | np.ndarray | float
    impact_force: jax.Array | np.ndarray | float
    mean_force: jax.Array | np.ndarray | float
    max_penetration: jax.Array | np.ndarray | float
    first_contact_time: jax.Array | np.ndarray | float
    tip: jax.Array | np.ndarray
    force: jax.Array | np.ndarray
    in_contact: jax.Array | np.ndarray
    q: jax.Array | np.ndarray
    query: jax.Array | np.ndarray
    target: jax.Array | np.ndarray
    gp: GPISState

    def status_name(self) -> str | list[str]:
        """The :data:`STATUS_NAMES` entry (a list for a batched result)."""
        s = np.asarray(self.status)
        return STATUS_NAMES[int(s)] if s.ndim == 0 else [STATUS_NAMES[int(v)] for v in s]

    def take(self, i: int) -> RolloutResult:
        """Run ``i`` of a batched result."""
        return jax.tree.map(lambda a: a[i], self)


def add_metrics(
    scene: Scene,
    config: RolloutConfig,
    res: RolloutResult,
    n_checkpoints: int = 4,
    resolution: int = 32,
    samples: int = 2000,
    margin: float = 0.05,
    ticks: Any = None,
) -> RolloutResult:
    """Fill ``uncertainty``/``hausdorff`` at ``n_checkpoints`` ticks after the first contact by
    fitting a GPIS to the data prefix recorded by then (host-side; one unbatched run).

    Args:
        scene: the run's scene (its ``shape`` is the ground truth).
        config: the run's configuration (unused; kept for symmetry with the loops).
        res: one run's result.
        n_checkpoints: ticks from the first sensed contact to the end, evenly spaced.
        resolution: marching-cubes grid per axis of the extracted mesh.
        samples: points sampled on the true surface (and on the mesh) for the Hausdorff
            distance.
        margin: bounds margin of the mesh grid around ``scene.shape`` [m].
        ticks: explicit 5 Hz ticks to evaluate at instead of ``n_checkpoints`` (e.g. where the
            travel first reaches given lengths; ticks before the first contact are skipped).

    Returns:
        ``res`` with ``uncertainty`` (eq. 8, the surface average of the variance) and
        ``hausdorff`` [m] filled at the checkpoints (NaN elsewhere, and everywhere unless the
        run is ``ok`` or ``stalled``).
    """
    from jaxgpis import metrics, surface

    n = np.asarray(res.n_points)
    X, y = np.asarray(res.gp.X), np.asarray(res.gp.y)
    U = np.full(n.shape, np.nan)
    H = np.full(n.shape, np.nan)
    first = np.flatnonzero(np.asarray(res.sensed))
    if int(res.status) in (OK, STALLED) and len(first):
        if ticks is None:
            ticks = np.linspace(first[0], len(n) - 1, n_checkpoints).round().astype(int)
        ticks = np.unique(np.asarray(ticks, int))
        ticks = ticks[(ticks >= first[0]) & (ticks < len(n))]
        gp_p = res.gp.params
        params = gpis.GPISParams(
            float(gp_p.length_scale), float(gp_p.noise), float(gp_p.prior_mean), gp_p.kernel
        )
        bounds = scene.shape.bounds(margin)
        truth = scene.shape.sample_surface(samples, 0)
        for k in ticks:
            st = gpis.fit(params, X[: n[k]], y[: n[k]])
            mesh = surface.extract_mesh(st, bounds, resolution)
            if not mesh.is_empty:
                U[k] = surface.surface_average(mesh.vertices, mesh.faces, mesh.variance)
                H[k] = metrics.hausdorff(mesh, truth, n_samples=samples)
    return res._replace(uncertainty=U, hausdorff=H)
