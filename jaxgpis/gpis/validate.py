"""Validation at the boundary of the GPIS updates, and failure reported as data inside ``jit``.

Called eagerly (outside any transformation), an update checks its input on the host and raises
:class:`GPISError`; under ``jit``/``vmap`` it never raises and reports a :class:`Status` code in
the returned state instead. :func:`guarded` is that one eager-validate-then-jit wrapper, and
:func:`first_failure` the one status selection of the traced code.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis.gpis.types import (
    PARAM_RANGES,
    STATUS_MESSAGES,
    GPISError,
    GPISParams,
    GPISState,
    Status,
)
from jaxgpis.numerics import is_concrete
from jaxgpis.priors import PriorParams

__all__ = [
    "NO_COEF_MESSAGE",
    "all_passed",
    "check_points",
    "check_prior",
    "first_failure",
    "guarded",
    "param_checks",
    "params_ok",
    "pivot_rtol",
    "prior_is_finite",
    "raise_for",
    "require_room",
]

#: Raised when gradient rows are added to a value-only state where it cannot be extended.
NO_COEF_MESSAGE = (
    "this GPIS state holds values only; create it with init(..., gradients=True) or "
    "enable_gradients(state) before adding gradient observations"
)


def pivot_rtol(dtype) -> float:
    """Relative pivot tolerance: a pivot ``d^2 <= pivot_rtol * G_ii`` is rejected (``eps^(2/3)``).

    ``2.4e-5`` in float32, ``3.7e-11`` in float64. Every update computes its new pivot
    ``d^2 = G_ii - |l|^2`` from a triangular solve with the factor so far, whose error grows
    with the factor's conditioning (about ``eps sqrt(G_ii / min d^2)`` relative); at
    ``eps^(2/3)`` that error stays below the pivot itself, so an accepted pivot is a real one.
    Below it (``100 eps`` before) a pivot could be pure round-off and be accepted: with noise
    ``1e-8`` and near-duplicate points the condition number reached ``~1e16`` and the mean was
    wrong by up to ``5e-3`` in float64 with status OK. With this tolerance the mean of an
    accepted model is accurate to about ``eps^(1/3)`` of the targets' scale (measured: ``3e-5``
    in float64, ``4e-3`` in float32 over 120 random ill-conditioned models against an
    ``mpmath`` reference; ``benchmarks/results/reliability_core.json``, docs/architecture.md).
    The noise floor ``noise^2 / G_ii`` of the paper's model (``0.09 / 5``) is far above it.
    """
    return float(jnp.finfo(dtype).eps) ** (2.0 / 3.0)


def param_checks(params: GPISParams) -> list[tuple[jax.Array, Status]]:
    """Traceable range checks of the hyperparameters, as ``(passed, status)`` pairs.

    ``length_scale`` in ``(0, inf)``, ``noise`` and ``gradient_noise`` in ``[0, inf)``
    (``BAD_PARAMS``), ``prior_mean`` finite (``BAD_PRIOR``): the ranges of
    :data:`~jaxgpis.gpis.types.PARAM_RANGES`. Concrete parameters were already checked when
    built; these catch traced ones (e.g. a ``vmap`` over length scales containing a negative
    one), which the kernels would otherwise use as ``|l|``. For :func:`first_failure`.
    """
    ranges = []
    for name, (lo, lo_open) in PARAM_RANGES.items():
        v = jnp.asarray(getattr(params, name))
        ok = jnp.isfinite(v)
        if lo is not None:
            ok = ok & ((v > lo) if lo_open else (v >= lo))
        ranges.append((name, jnp.all(ok)))
    good = [ok for name, ok in ranges if name != "prior_mean"]
    prior = [ok for name, ok in ranges if name == "prior_mean"]
    return [
        (functools.reduce(jnp.logical_and, good), Status.BAD_PARAMS),
        (prior[0], Status.BAD_PRIOR),
    ]


def params_ok(params: GPISParams) -> jax.Array:
    """bool scalar: every hyperparameter is in range (:func:`param_checks` all pass)."""
    a, b = param_checks(params)
    return a[0] & b[0]


def all_passed(checks: list[tuple[jax.Array, Status]]) -> jax.Array:
    """bool scalar: every ``(passed, status)`` check of a list passed (traceable)."""
    return functools.reduce(jnp.logical_and, [passed for passed, _ in checks])


def first_failure(*checks: tuple[jax.Array, Status]) -> jax.Array:
    """int32 :class:`Status` of the first failed check, ``Status.OK`` if all pass (traceable).

    Args:
        *checks: ``(passed, status)`` pairs in priority order; ``passed`` is a boolean scalar.

    Returns:
        int32 scalar, e.g. ``first_failure((~full, FULL), (finite, NONFINITE), (ok, BAD_PIVOT))``.
    """
    status = jnp.int32(Status.OK)
    for passed, code in reversed(checks):
        status = jnp.where(passed, status, jnp.int32(code))
    return status


def raise_for(status: Any, where: str) -> None:
    """Host-side: raise :class:`GPISError` with the message of ``status`` unless it is OK."""
    status = Status(int(status))
    if status != Status.OK:
        raise GPISError(f"{where}: {STATUS_MESSAGES[status]}", status)


def require_room(state: GPISState, rows: int, where: str) -> None:
    """Host-side: raise ``Status.FULL`` unless ``rows`` more observations fit in the buffer."""
    if int(state.n) + rows > state.capacity:
        raise GPISError(f"{where}: {STATUS_MESSAGES[Status.FULL]}", Status.FULL)


def check_points(
    X: Any, dim: int | None, where: str, batch: bool, name: str = "points"
) -> jax.Array:
    """Shape and dtype check of query or data points (works on tracers: shapes are static).

    The one point check of the core: every public function that takes points calls it, so a
    wrong shape raises the same clear error eagerly and at trace time inside ``jit``/``vmap``.

    Args:
        X: ``(d,)`` point (``batch=False``) or ``(k, d)`` points (``batch=True``).
        dim: required ``d``, or None for any.
        where: name of the calling function, for the message.
        batch: whether a batch of points is expected.
        name: the argument's name, for the message.

    Returns:
        ``X`` as a JAX array (real dtype, not yet cast).

    Raises:
        GPISError: for a wrong rank, ``d``, or a non-real dtype; the message names the
            function, the argument, the expected and the given shape.
    """
    if not isinstance(X, jax.Array):
        try:
            X = np.asarray(X)
        except (TypeError, ValueError):
            raise GPISError(f"{where}: {name} must be a real array, got {X!r}") from None
        if X.dtype.kind not in "fiu":
            raise GPISError(f"{where}: {name} must be a real array, got dtype {X.dtype}")
    X = jnp.asarray(X)
    want = 2 if batch else 1
    if X.ndim != want or (dim is not None and X.shape[-1] != dim):
        d = "d" if dim is None else str(dim)
        shape = f"(k, {d})" if batch else f"({d},)"
        hint = ""
        if batch and X.ndim == 1:
            hint = " (one point: pass x[None])"
        elif not batch and X.ndim == 2:
            hint = " (a batch: use jax.vmap over the points, or predict)"
        raise GPISError(f"{where}: {name} must have shape {shape}, got {X.shape}{hint}")
    if not (jnp.issubdtype(X.dtype, jnp.floating) or jnp.issubdtype(X.dtype, jnp.integer)):
        raise GPISError(f"{where}: {name} must be a real array, got dtype {X.dtype}")
    return X


#: shapes of the fields of an (unbatched) :class:`PriorParams`; ``cost`` is a diagnostic only
_PRIOR_SHAPES = {
    "center": (3,),
    "rotation": (3, 3),
    "axes": (3,),
    "eps": (2,),
    "slope": (),
    "weight": (),
    "m0": (),
    "cost": (),
}


def prior_is_finite(prior: PriorParams) -> jax.Array:
    """bool scalar: every parameter of ``prior`` except its diagnostic ``cost`` is finite."""
    return jnp.all(
        jnp.stack([jnp.isfinite(getattr(prior, f)).all() for f in _PRIOR_SHAPES if f != "cost"])
    )


def check_prior(prior: Any, dim: int, dtype, where: str) -> PriorParams | None:
    """Type, shape (and, eagerly, finiteness) check of a prior mean; cast to ``dtype``.

    Args:
        prior: None (the constant ``params.prior_mean``) or a :class:`PriorParams`.
        dim: input dimension of the GPIS (a superquadric prior needs 3).
        dtype: the state's float dtype.
        where: name of the calling function, for the message.

    Returns:
        ``prior`` with its leaves as ``dtype`` arrays (None stays None).

    Raises:
        GPISError: a wrong type, dimension or shape; eagerly also a NaN/inf parameter (the
            message names it, e.g. ``prior.axes``; ``Status.BAD_PRIOR``). Under ``jit`` a
            non-finite prior is reported in ``status`` by the update instead.
    """
    if prior is None:
        return None
    if not isinstance(prior, PriorParams):
        raise GPISError(
            f"{where}: prior must be a jaxgpis.priors.PriorParams or None, got "
            f"{type(prior).__name__}"
        )
    if dim != 3:
        raise GPISError(f"{where}: a superquadric prior needs a 3-D GPIS, got dim={dim}")
    prior = PriorParams(*(jnp.asarray(a).astype(dtype) for a in prior))
    for f, shape in _PRIOR_SHAPES.items():
        if getattr(prior, f).shape != shape:
            raise GPISError(
                f"{where}: prior.{f} must have shape {shape}, got {getattr(prior, f).shape}"
            )
    if is_concrete(prior):
        for f in _PRIOR_SHAPES:
            if f != "cost" and not np.all(np.isfinite(np.asarray(getattr(prior, f)))):
                raise GPISError(f"{where}: prior.{f} contains NaN or inf", Status.BAD_PRIOR)
    return prior


def guarded(
    where: str,
    impl: Callable[..., GPISState],
    jitted: Callable[..., GPISState],
    state: GPISState,
    *args: Any,
    check: Callable[[], None] | None = None,
) -> GPISState:
    """Run an update: traced ``impl`` under a transformation, validated ``jitted`` eagerly.

    Under ``jit``/``vmap`` (any leaf of ``state`` or ``args`` is a tracer) this is
    ``impl(state, *args)``, which reports failure in ``status``. Eagerly it raises
    :class:`GPISError` for NaN/inf in ``args``, then runs ``check()``
    (which raises for other host-side conditions, e.g. :func:`require_room`), then
    ``jitted(state, *args)``, and raises for its status.

    Args:
        where: name of the public function, for the messages.
        impl: the traceable update ``impl(state, *args) -> state``.
        jitted: ``jax.jit(impl)``, compiled once per shape.
        state: current state.
        *args: the update's arrays.
        check: optional host-side check run after the finiteness check.

    Returns:
        The new state.
    """
    if not is_concrete(state, args):
        return impl(state, *args)
    if not all(bool(jnp.isfinite(a).all()) for a in args):
        raise GPISError(f"{where}: {STATUS_MESSAGES[Status.NONFINITE]}", Status.NONFINITE)
    if check is not None:
        check()
    new = jitted(state, *args)
    raise_for(new.status, where)
    return new
