"""Types of the GPIS core: status codes and errors, hyperparameters, the fixed-capacity state."""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgpis.kernels import Kernel, get_kernel

__all__ = ["STATUS_MESSAGES", "GPISError", "GPISParams", "GPISState", "Status"]


class Status(enum.IntEnum):
    """Result code of the last update, stored in ``GPISState.status``."""

    OK = 0
    FULL = 1  #: the buffer has no free slot (grow it with :func:`ensure_capacity`)
    NONFINITE = 2  #: NaN or inf in the input
    BAD_PIVOT = 3  #: non-positive (or numerically zero) new pivot, e.g. a duplicate with tiny noise
    BAD_INDEX = 4  #: ``remove`` index outside ``[0, n)``
    BAD_PRIOR = 5  #: the prior mean (:class:`jaxgpis.priors.PriorParams`) is NaN or inf


class GPISError(ValueError):
    """Raised at the boundary (eager calls) for bad input or a rejected update."""

    def __init__(self, message: str, status: Status | None = None):
        super().__init__(message)
        self.status = status


#: The message of every failure :class:`Status`, used by the eager errors.
STATUS_MESSAGES: dict[Status, str] = {
    Status.FULL: "the GPIS buffer is full; enlarge it with jaxgpis.ensure_capacity(state, n)",
    Status.NONFINITE: "the observation contains NaN or inf",
    Status.BAD_PIVOT: (
        "the new Cholesky pivot is not positive: the point is (numerically) a duplicate of the "
        "data for this noise level; increase `noise` or drop the point"
    ),
    Status.BAD_INDEX: "remove: index out of range",
    Status.BAD_PRIOR: "the prior mean is NaN or inf (at its parameters or at the data)",
}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GPISParams:
    """Hyperparameters (a pytree; the kernel is static, the numbers are leaves and can be vmapped).

    Defaults are the paper's: inverse-multiquadric kernel, ``l = 0.2``, ``sigma_n = 0.3``, prior
    mean ``m = 1`` (most of space is empty).

    Attributes:
        length_scale: kernel length scale ``l``.
        noise: observation noise standard deviation ``sigma_n``.
        prior_mean: constant prior mean ``m``.
        kernel: ``"imq"``, ``"se"``, ``"matern52"`` or a callable ``k(x1, x2, l) -> scalar``.
        gradient_noise: noise standard deviation of each gradient component in gradient
            (normal) observations (see :func:`add_gradient`); unused by value-only models. A row
            observing ``a f(x) + v . grad f(x)`` has noise variance
            ``a^2 noise^2 + |v|^2 gradient_noise^2``.
    """

    length_scale: Any = 0.2
    noise: Any = 0.3
    prior_mean: Any = 1.0
    kernel: Any = dataclasses.field(default="imq", metadata=dict(static=True))
    gradient_noise: Any = 0.1

    def __post_init__(self):
        get_kernel(self.kernel)  # validates the name
        for name in ("length_scale", "noise", "gradient_noise"):
            v = getattr(self, name)
            # validate host numbers only: unflattening passes placeholders inside
            # transformations, and reading a device array here would block on it at every
            # pytree reconstruction
            if isinstance(v, int | float | np.number) or (
                isinstance(v, np.ndarray) and v.ndim == 0
            ):
                v = float(v)
                if not math.isfinite(v) or v < 0 or (name == "length_scale" and v == 0):
                    raise GPISError(f"GPISParams.{name} must be positive and finite, got {v}")

    @property
    def kernel_fn(self) -> Kernel:
        return get_kernel(self.kernel)

    def cast(self, dtype) -> GPISParams:
        """The same parameters with the numeric leaves as ``dtype`` arrays."""
        return dataclasses.replace(
            self,
            length_scale=jnp.asarray(self.length_scale, dtype),
            noise=jnp.asarray(self.noise, dtype),
            prior_mean=jnp.asarray(self.prior_mean, dtype),
            gradient_noise=jnp.asarray(self.gradient_noise, dtype),
        )


class GPISState(NamedTuple):
    """Fixed-capacity GPIS state (a pytree). ``cap`` and ``d`` are static.

    Attributes:
        X: ``(cap, d)`` inputs; rows ``>= n`` are zero.
        y: ``(cap,)`` targets (0 on the surface, 1 in free space); zero padded.
        Lt: ``(cap, cap)`` upper Cholesky factor ``L^T`` of ``G``, identity in the padding.
        w: ``(cap,)`` ``L^{-1} (y - m_rows)`` (prior means of the rows), zero padded.
        n: int32 scalar, number of valid observations.
        status: int32 scalar, :class:`Status` of the last update.
        n_rejected: int32 scalar, number of rejected updates so far.
        params: :class:`GPISParams` with leaves in the state's dtype.
        coef: None for a value-only model (the fast path), else ``(cap, d + 1)``: row ``i``
            observes the linear functional ``coef[i, 0] f(X[i]) + coef[i, 1:] . grad f(X[i])``
            (``(1, 0, ..)`` a value, ``(0, e_k)`` a partial derivative; see :func:`add_gradient`).
            Create it with ``init(..., gradients=True)`` or :func:`enable_gradients`.
        prior: None for the constant prior mean ``params.prior_mean`` (the paper's model), else
            a :class:`jaxgpis.priors.PriorParams` prior mean function ``m(x)``: the GP models
            the residual ``y - m(X)`` and ``mu(x) = m(x) + kappa(x)^T G^{-1} (y - m_rows)``,
            where a row observing ``a f(x) + v . grad f(x)`` has prior ``a m(x) + v . grad m(x)``.
            ``y`` holds the raw targets either way. Swap it with :func:`set_prior`.
    """

    X: jax.Array
    y: jax.Array
    Lt: jax.Array
    w: jax.Array
    n: jax.Array
    status: jax.Array
    n_rejected: jax.Array
    params: GPISParams
    coef: Any = None
    prior: Any = None

    @property
    def capacity(self) -> int:
        return self.Lt.shape[-1]

    @property
    def dim(self) -> int:
        return self.X.shape[-1]

    @property
    def dtype(self):
        return self.X.dtype

    @property
    def has_gradients(self) -> bool:
        """True if the state can hold gradient observations (``coef`` is not None)."""
        return self.coef is not None
