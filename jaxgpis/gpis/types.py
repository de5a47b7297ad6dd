"""Types of the GPIS core: status codes and errors, hyperparameters, the fixed-capacity state."""

from __future__ import annotations

import dataclasses
import enum
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxgpis.kernels import Kernel, get_kernel
from jaxgpis.numerics import check_array, is_concrete

__all__ = ["PARAM_RANGES", "STATUS_MESSAGES", "GPISError", "GPISParams", "GPISState", "Status"]


class Status(enum.IntEnum):
    """Result code of the last update, stored in ``GPISState.status``."""

    OK = 0
    FULL = 1  #: the buffer has no free slot (grow it with :func:`ensure_capacity`)
    NONFINITE = 2  #: NaN or inf in the input
    BAD_PIVOT = 3  #: non-positive (or numerically zero) new pivot, e.g. a duplicate with tiny noise
    BAD_INDEX = 4  #: ``remove`` index outside ``[0, n)``
    BAD_PRIOR = 5  #: the prior mean (``GPISParams.prior_mean`` or ``state.prior``) is NaN or inf
    BAD_PARAMS = 6  #: a hyperparameter is NaN, inf or out of range (traced, e.g. under ``vmap``)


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
    Status.BAD_PARAMS: (
        "a hyperparameter is out of range: GPISParams needs length_scale in (0, inf) and "
        "noise, gradient_noise in [0, inf)"
    ),
}

#: allowed range ``(lo, lo_open)`` of each numeric field of :class:`GPISParams` (all finite)
PARAM_RANGES: dict[str, tuple[float | None, bool]] = {
    "length_scale": (0, True),
    "noise": (0, False),
    "prior_mean": (None, False),
    "gradient_noise": (0, False),
}


@dataclasses.dataclass(frozen=True)
class GPISParams:
    """Hyperparameters (a pytree; the kernel is static, the numbers are leaves and can be vmapped).

    Defaults are the paper's: inverse-multiquadric kernel, ``l = 0.2``, ``sigma_n = 0.3``, prior
    mean ``m = 1`` (most of space is empty).

    Construction validates every concrete value (Python and NumPy numbers, and concrete JAX
    scalars or arrays, e.g. a batch of length scales for ``vmap``): ``length_scale`` in
    ``(0, inf)``, ``noise`` and ``gradient_noise`` in ``[0, inf)``, ``prior_mean`` finite
    (:data:`PARAM_RANGES`); a bad one raises :class:`GPISError` naming the field and the range.
    Traced values (built inside ``jit``/``vmap``) cannot be checked here: the updates and
    :func:`~jaxgpis.gpis.fit` check them and report ``Status.BAD_PARAMS`` (``BAD_PRIOR`` for
    the prior mean) in the state instead, and the predictions of such a state are NaN.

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
    kernel: Any = "imq"
    gradient_noise: Any = 0.1

    def __post_init__(self):
        get_kernel(self.kernel)  # validates the name
        for name, (lo, lo_open) in PARAM_RANGES.items():
            v = getattr(self, name)
            # None appears in vmap in_axes specs; tracers are checked by the updates (status)
            if v is None or not is_concrete(v):
                continue
            code = Status.BAD_PRIOR if name == "prior_mean" else Status.BAD_PARAMS
            check_array(
                v,
                f"GPISParams.{name}",
                lo=lo,
                lo_open=lo_open,
                error=lambda msg, code=code: GPISError(msg, code),
            )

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


_PARAM_LEAVES = ("length_scale", "noise", "prior_mean", "gradient_noise")


def _params_flatten_with_keys(p: GPISParams):
    keys = tuple((jax.tree_util.GetAttrKey(f), getattr(p, f)) for f in _PARAM_LEAVES)
    return keys, p.kernel


def _params_flatten(p: GPISParams):
    return tuple(getattr(p, f) for f in _PARAM_LEAVES), p.kernel


def _params_unflatten(kernel, leaves) -> GPISParams:
    # rebuilt by JAX (outputs of jit, inside transformations): no validation, which would read
    # (and block on) device values at every reconstruction; the values were checked when the
    # user built the parameters, and traced ones are checked by the updates
    p = object.__new__(GPISParams)
    object.__setattr__(p, "kernel", kernel)
    for f, v in zip(_PARAM_LEAVES, leaves, strict=True):
        object.__setattr__(p, f, v)
    return p


jax.tree_util.register_pytree_with_keys(
    GPISParams, _params_flatten_with_keys, _params_unflatten, _params_flatten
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
