"""Validation at the boundary of the GPIS updates, and failure reported as data inside ``jit``.

Called eagerly (outside any transformation), an update checks its input on the host and raises
:class:`GPISError`; under ``jit``/``vmap`` it never raises and reports a :class:`Status` code in
the returned state instead. :func:`guarded` is that one eager-validate-then-jit wrapper, and
:func:`first_failure` the one status selection of the traced code.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis.gpis.types import STATUS_MESSAGES, GPISError, GPISState, Status
from jaxgpis.numerics import is_concrete
from jaxgpis.priors import PriorParams

__all__ = [
    "NO_COEF_MESSAGE",
    "check_points",
    "check_prior",
    "first_failure",
    "guarded",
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
    """Relative pivot tolerance: a pivot ``d^2 <= pivot_rtol * G_ii`` is rejected (``100 eps``)."""
    return 100.0 * float(jnp.finfo(dtype).eps)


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


def check_points(X: Any, dim: int | None, where: str, batch: bool) -> jax.Array:
    """Shape and dtype check of query or data points (works on tracers: shapes are static).

    Args:
        X: ``(d,)`` point (``batch=False``) or ``(k, d)`` points (``batch=True``).
        dim: required ``d``, or None for any.
        where: name of the calling function, for the message.
        batch: whether a batch of points is expected.

    Returns:
        ``X`` as a JAX array (real dtype, not yet cast).

    Raises:
        GPISError: for a wrong rank, ``d``, or a non-real dtype.
    """
    if not isinstance(X, jax.Array):
        X = np.asarray(X)
        if X.dtype.kind not in "fiu":
            raise GPISError(f"{where}: points must be a real array, got dtype {X.dtype}")
    X = jnp.asarray(X)
    want = 2 if batch else 1
    if X.ndim != want or (dim is not None and X.shape[-1] != dim):
        shape = "(k, d)" if batch else "(d,)"
        raise GPISError(f"{where}: points must have shape {shape} with d={dim}, got {X.shape}")
    if not jnp.issubdtype(X.dtype, jnp.floating) and not jnp.issubdtype(X.dtype, jnp.integer):
        raise GPISError(f"{where}: points must be a real array, got dtype {X.dtype}")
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
