"""Gaussian process implicit surface (paper sec. III, eq. 2-6) with an incremental Cholesky factor.

The model keeps, in fixed-capacity buffers, the inputs ``X``, targets ``y`` and the Cholesky
factor of ``G = K + sigma_n^2 I``. The factor is stored *transposed* (the upper factor ``L^T`` in a
row-major buffer): XLA:CPU hands LAPACK column-major matrices, and a row-major ``L^T`` is exactly a
column-major ``L``, so every triangular solve is a free reinterpretation rather than an n x n copy
(see DESIGN.md). Unused slots hold an identity block, so full-capacity solves are exact for the
valid part and give zeros in the padding.

Instead of the weights ``b = G^{-1}(y - m)`` the state keeps ``w = L^{-1}(y - m)``, which extends in
O(n) when a row is appended, so :func:`add` costs one triangular solve. Then

* mean:      ``mu(x) = m + kappa(x)^T L^{-T} w`` (one back-solve per call, shared by ``vmap``),
* variance:  ``V(x) = k(x, x) - ||L^{-1} kappa(x)||^2``,
* joint:     ``v = L^{-1} kappa`` gives ``mu = m + v.w`` and ``V = k - v.v`` (see ``predict``).

Every function is pure and works under ``jit`` and ``vmap``. Called eagerly (outside any
transformation) the updates validate their input and raise :class:`GPISError`; inside ``jit`` they
never raise: a rejected update returns the state unchanged except for ``status`` (a
:class:`Status` code) and the ``n_rejected`` counter.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.scipy.linalg import solve_triangular

from jaxgpis.kernels import (
    Kernel,
    functional_covariance,
    get_kernel,
    kernel_vector,
)


class Status(enum.IntEnum):
    """Result code of the last update, stored in ``GPISState.status``."""

    OK = 0
    FULL = 1  #: the buffer has no free slot (grow it with :func:`ensure_capacity`)
    NONFINITE = 2  #: NaN or inf in the input
    BAD_PIVOT = 3  #: non-positive (or numerically zero) new pivot, e.g. a duplicate with tiny noise
    BAD_INDEX = 4  #: ``remove`` index outside ``[0, n)``


class GPISError(ValueError):
    """Raised at the boundary (eager calls) for bad input or a rejected update."""

    def __init__(self, message: str, status: Status | None = None):
        super().__init__(message)
        self.status = status


_STATUS_MESSAGES = {
    Status.FULL: "the GPIS buffer is full; enlarge it with jaxgpis.ensure_capacity(state, n)",
    Status.NONFINITE: "the observation contains NaN or inf",
    Status.BAD_PIVOT: (
        "the new Cholesky pivot is not positive: the point is (numerically) a duplicate of the "
        "data for this noise level; increase `noise` or drop the point"
    ),
    Status.BAD_INDEX: "remove: index out of range",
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
        w: ``(cap,)`` ``L^{-1} (y - m)``, zero padded.
        n: int32 scalar, number of valid observations.
        status: int32 scalar, :class:`Status` of the last update.
        n_rejected: int32 scalar, number of rejected updates so far.
        params: :class:`GPISParams` with leaves in the state's dtype.
        coef: None for a value-only model (the fast path), else ``(cap, d + 1)``: row ``i``
            observes the linear functional ``coef[i, 0] f(X[i]) + coef[i, 1:] . grad f(X[i])``
            (``(1, 0, ..)`` a value, ``(0, e_k)`` a partial derivative; see :func:`add_gradient`).
            Create it with ``init(..., gradients=True)`` or :func:`enable_gradients`.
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


# ----------------------------------------------------------------------------------------------
# helpers


def _is_concrete(*trees) -> bool:
    """True when no leaf is a tracer, i.e. we are not inside jit/vmap/grad."""
    leaves = jax.tree_util.tree_leaves(trees)
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)


def _float_dtype(*arrays):
    dt = jnp.result_type(*arrays)
    if not jnp.issubdtype(dt, jnp.floating):
        dt = jnp.result_type(float)
    return dt


def _pivot_rtol(dtype) -> float:
    return 100.0 * float(jnp.finfo(dtype).eps)


def _raise_for(status: int, where: str) -> None:
    status = Status(int(status))
    if status != Status.OK:
        raise GPISError(f"{where}: {_STATUS_MESSAGES[status]}", status)


def _check_points(X, dim: int | None, where: str, batch: bool):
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


def _valid_mask(state: GPISState) -> jax.Array:
    return jnp.arange(state.capacity) < state.n


def kappa(state: GPISState, x: jax.Array) -> jax.Array:
    """Cross-covariance ``kappa(x) = (k(x, x_i))_i`` over the buffer, zero in the padding.

    Args:
        state: the GPIS state.
        x: ``(d,)`` query point.

    Returns:
        ``(cap,)`` vector.
    """
    p = state.params
    if state.coef is None:
        k = kernel_vector(p.kernel_fn, x, state.X, p.length_scale)
    else:
        k = functional_covariance(p.kernel_fn, state.X, state.coef, x[None], None, p.length_scale)
        k = k[:, 0]
    return jnp.where(_valid_mask(state), k, 0.0)


def kappa_matrix(state: GPISState, Xq: jax.Array) -> jax.Array:
    """``(cap, m)`` cross-covariances of the buffer with ``(m, d)`` queries, zero in the padding."""
    p = state.params
    K = functional_covariance(p.kernel_fn, state.X, state.coef, Xq, None, p.length_scale)
    return jnp.where(_valid_mask(state)[:, None], K, 0.0)


def gram(params: GPISParams, X: jax.Array, coef: jax.Array | None = None) -> jax.Array:
    """``G = K + noise`` of ``(n, d)`` observations (values, or linear functionals ``coef``)."""
    K = functional_covariance(params.kernel_fn, X, coef, X, coef, params.length_scale)
    return K + jnp.diag(noise_variance(params, coef, X.shape[0], X.dtype))


def noise_variance(params: GPISParams, coef: jax.Array | None, n: int, dtype) -> jax.Array:
    """``(n,)`` observation noise variances: ``a^2 sigma_n^2 + |v|^2 sigma_g^2`` per row."""
    if coef is None:
        return jnp.full((n,), params.noise**2, dtype)
    a2 = coef[:, 0] ** 2
    v2 = jnp.sum(coef[:, 1:] ** 2, axis=-1)
    return a2 * params.noise**2 + v2 * params.gradient_noise**2


def prior_values(params: GPISParams, coef: jax.Array | None, n: int, dtype) -> jax.Array:
    """``(n,)`` prior means of the observations: ``m`` for values, ``0`` for derivatives."""
    if coef is None:
        return jnp.full((n,), params.prior_mean, dtype)
    return coef[:, 0] * params.prior_mean


def _value_coef(k: int, dim: int, dtype) -> jax.Array:
    return jnp.zeros((k, dim + 1), dtype).at[:, 0].set(1.0)


def _forward(state: GPISState, b: jax.Array) -> jax.Array:
    """``L^{-1} b`` for ``b`` of shape (cap,) or (cap, m); free reinterpretation of ``Lt``."""
    return solve_triangular(state.Lt.T, b, lower=True)


def weights(state: GPISState) -> jax.Array:
    """The GP weights ``b = G^{-1}(y - m)`` of eq. 2 (zero in the padding), one back-solve.

    Compute once and pass to :func:`mean_with_weights` when evaluating many points in separate
    calls; under ``vmap`` of :func:`mean` over points it is computed once automatically.
    """
    return solve_triangular(state.Lt.T, state.w, lower=True, trans="T")


# ----------------------------------------------------------------------------------------------
# construction


def init(
    params: GPISParams, capacity: int, dim: int = 3, dtype=None, gradients: bool = False
) -> GPISState:
    """An empty GPIS with room for ``capacity`` observations.

    Args:
        params: hyperparameters.
        capacity: static buffer size (the cost of updates follows it; see :func:`ensure_capacity`).
            A gradient observation takes ``d`` rows.
        dim: input dimension.
        dtype: float dtype; default is JAX's default float (float32, or float64 with x64 enabled).
        gradients: allocate the ``coef`` buffer so the model can take gradient (normal)
            observations besides values (:func:`add_gradient`, :func:`add_normal`).

    Returns:
        A state with ``n = 0`` (mean = prior mean everywhere, variance = ``k(x, x)``).
    """
    if int(capacity) < 1 or int(dim) < 1:
        raise GPISError(f"init: capacity and dim must be >= 1, got {capacity}, {dim}")
    dtype = jnp.dtype(dtype) if dtype is not None else jnp.result_type(float)
    capacity = int(capacity)
    return GPISState(
        X=jnp.zeros((capacity, dim), dtype),
        y=jnp.zeros((capacity,), dtype),
        Lt=jnp.eye(capacity, dtype=dtype),
        w=jnp.zeros((capacity,), dtype),
        n=jnp.zeros((), jnp.int32),
        status=jnp.zeros((), jnp.int32),
        n_rejected=jnp.zeros((), jnp.int32),
        params=params.cast(dtype),
        coef=_value_coef(capacity, dim, dtype) if gradients else None,
    )


def enable_gradients(state: GPISState) -> GPISState:
    """Host-side: the same model with a ``coef`` buffer, ready for gradient observations.

    Its existing rows are values. The pytree structure changes (a new leaf), so jitted functions
    retrace once; value-only models skip the functional bookkeeping entirely.
    """
    if state.coef is not None:
        return state
    return state._replace(coef=_value_coef(state.capacity, state.dim, state.dtype))


def default_capacity(n: int) -> int:
    """A capacity with room to grow: ``n`` plus 25 % headroom, rounded up to a multiple of 128."""
    n = max(int(n), 1)
    return int(math.ceil(n * 1.25 / 128.0) * 128)


def fit(params: GPISParams, X, y, capacity: int | None = None, coef=None) -> GPISState:
    """Build a GPIS from a batch of observations (one Cholesky factorisation).

    Args:
        params: hyperparameters (leaves may be traced, e.g. ``vmap`` over length scales).
        X: ``(n, d)`` inputs, ``n >= 1``.
        y: ``(n,)`` targets.
        capacity: static buffer size ``>= n``; default :func:`default_capacity`.
        coef: optional ``(n, d + 1)`` functional coefficients (see :class:`GPISState`): row
            ``i`` observes ``coef[i, 0] f(X[i]) + coef[i, 1:] . grad f(X[i])``. Given, the
            state holds gradient observations (``state.coef``); None fits values only.

    Returns:
        The state; its dtype follows ``X`` (float64 when x64 is enabled and X is float64).

    Raises:
        GPISError: (eager calls) empty or non-finite data, wrong shapes, capacity < n, or a
            non-positive-definite ``G``. Inside ``jit`` a failure returns an empty state whose
            ``status`` says why.
    """
    X = _check_points(X, None, "fit", batch=True)
    y = jnp.asarray(y)
    n, dim = X.shape
    if n == 0:
        raise GPISError("fit: no data (use jaxgpis.init for an empty model)")
    if y.shape != (n,):
        raise GPISError(f"fit: y must have shape ({n},), got {y.shape}")
    capacity = default_capacity(n) if capacity is None else int(capacity)
    if capacity < n:
        raise GPISError(f"fit: capacity {capacity} < number of points {n}")
    dtype = _float_dtype(X)
    X = X.astype(dtype)
    y = y.astype(dtype)
    if coef is not None:
        coef = jnp.asarray(coef, dtype)
        if coef.shape != (n, dim + 1):
            raise GPISError(f"fit: coef must have shape ({n}, {dim + 1}), got {coef.shape}")
    concrete = _is_concrete(params, X, y, coef)
    if concrete and not (bool(jnp.isfinite(X).all()) and bool(jnp.isfinite(y).all())):
        raise GPISError("fit: the data contain NaN or inf", Status.NONFINITE)
    if concrete and coef is not None and not bool(jnp.isfinite(coef).all()):
        raise GPISError("fit: coef contains NaN or inf", Status.NONFINITE)
    state = _fit_impl(params.cast(dtype), X, y, capacity, coef)
    if concrete:
        _raise_for(state.status, "fit")
    return state


def _fit_impl(params: GPISParams, X, y, capacity: int, coef=None) -> GPISState:
    n, dim = X.shape
    dtype = X.dtype
    G = gram(params, X, coef)
    L = jnp.linalg.cholesky(G)
    diag = jnp.diagonal(L)
    finite = jnp.isfinite(X).all() & jnp.isfinite(y).all()
    if coef is not None:
        finite = finite & jnp.isfinite(coef).all()
    ok_piv = jnp.isfinite(L).all() & jnp.all(diag**2 > _pivot_rtol(dtype) * jnp.diagonal(G))
    w = solve_triangular(L, y - prior_values(params, coef, n, dtype), lower=True)
    ok = finite & ok_piv
    status = jnp.where(finite, jnp.where(ok_piv, Status.OK, Status.BAD_PIVOT), Status.NONFINITE)
    empty = init(params, capacity, dim, dtype, gradients=coef is not None)
    if coef is not None:
        empty = empty._replace(
            coef=empty.coef.at[:n].set(jnp.where(ok, coef, _value_coef(n, dim, dtype)))
        )
    okf = ok.astype(dtype)
    Lt = empty.Lt.at[:n, :n].set(jnp.where(ok, L.T, jnp.eye(n, dtype=dtype)))
    return GPISState(
        X=empty.X.at[:n].set(X * okf),
        y=empty.y.at[:n].set(y * okf),
        Lt=Lt,
        w=empty.w.at[:n].set(jnp.where(ok, w, 0.0)),
        n=jnp.where(ok, n, 0).astype(jnp.int32),
        status=status.astype(jnp.int32),
        n_rejected=(~ok).astype(jnp.int32),
        params=params,
        coef=empty.coef,
    )


def ensure_capacity(state: GPISState, needed: int, growth: float = 2.0) -> GPISState:
    """Host-side: return a state with capacity ``>= needed``, growing geometrically.

    The cost of every update follows the capacity, so start small and call this before a batch of
    updates (e.g. ``state = ensure_capacity(state, int(state.n) + 1)``): capacity doubles when
    exceeded, so the cost stays within a constant factor of the cost at ``n`` and jitted functions
    recompile only O(log n) times. Rounds to a multiple of 128.
    """
    cap = state.capacity
    needed = int(needed)
    if needed <= cap:
        return state
    new_cap = max(needed, int(math.ceil(cap * growth)))
    new_cap = int(math.ceil(new_cap / 128.0) * 128)
    return resize(state, new_cap)


def resize(state: GPISState, capacity: int) -> GPISState:
    """Host-side: copy the state into buffers of a new ``capacity`` (``>= n``)."""
    n, cap, capacity = int(state.n), state.capacity, int(capacity)
    if capacity < n:
        raise GPISError(f"resize: capacity {capacity} < number of points {n}")
    m = min(cap, capacity)
    dtype = state.dtype
    Lt = jnp.eye(capacity, dtype=dtype).at[:m, :m].set(state.Lt[:m, :m])
    return state._replace(
        X=jnp.zeros((capacity, state.dim), dtype).at[:m].set(state.X[:m]),
        y=jnp.zeros((capacity,), dtype).at[:m].set(state.y[:m]),
        Lt=Lt,
        w=jnp.zeros((capacity,), dtype).at[:m].set(state.w[:m]),
        coef=None
        if state.coef is None
        else _value_coef(capacity, state.dim, dtype).at[:m].set(state.coef[:m]),
    )


def valid_data(state: GPISState) -> tuple[np.ndarray, np.ndarray]:
    """Host-side: the ``(n, d)`` inputs and ``(n,)`` targets currently in the model.

    With gradient observations these are rows of functionals: ``state.coef[:n]`` says which.
    """
    n = int(state.n)
    return np.asarray(state.X[:n]), np.asarray(state.y[:n])


# ----------------------------------------------------------------------------------------------
# updates


def _finish(old: GPISState, new: GPISState, status: jax.Array) -> GPISState:
    return new._replace(
        status=status.astype(jnp.int32),
        n_rejected=old.n_rejected + (status != Status.OK).astype(jnp.int32),
    )


def add(state: GPISState, x, y) -> GPISState:
    """Add one observation, appending a row to the Cholesky factor in O(cap^2) (one solve).

    For an update loop, jit it with the state donated so the buffers are updated in place::

        add_ = jax.jit(jaxgpis.add, donate_argnums=0)
        state = add_(state, x, c)

    Args:
        state: current state.
        x: ``(d,)`` point.
        y: scalar target (0 = contact, 1 = free space).

    Returns:
        The new state. A rejected observation (full buffer, NaN/inf, non-positive pivot) leaves
        every buffer unchanged and sets ``status``; eager calls raise :class:`GPISError` instead.
    """
    x = _check_points(x, state.dim, "add", batch=False)
    y = jnp.asarray(y)
    if y.ndim != 0:
        raise GPISError(f"add: y must be a scalar, got shape {y.shape}")
    concrete = _is_concrete(state, x, y)
    if concrete:
        if not (bool(jnp.isfinite(x).all()) and bool(jnp.isfinite(y))):
            raise GPISError(f"add: {_STATUS_MESSAGES[Status.NONFINITE]}", Status.NONFINITE)
        if int(state.n) >= state.capacity:
            raise GPISError(f"add: {_STATUS_MESSAGES[Status.FULL]}", Status.FULL)
        new = _add_jit(state, x, y)
        _raise_for(new.status, "add")
        return new
    return _add_impl(state, x, y)


def _add_impl(state: GPISState, x, y) -> GPISState:
    dtype = state.dtype
    x = x.astype(dtype)
    y = y.astype(dtype)
    p = state.params
    cap, n = state.capacity, state.n
    l = _forward(state, kappa(state, x))  # noqa: E741  (the new row of L)
    kxx = p.kernel_fn(x, x, p.length_scale) + p.noise**2
    d2 = kxx - jnp.dot(l, l)
    full = n >= cap
    finite = jnp.isfinite(x).all() & jnp.isfinite(y) & jnp.isfinite(d2)
    piv_ok = d2 > _pivot_rtol(dtype) * kxx
    ok = ~full & finite & piv_ok
    status = jnp.where(
        full,
        Status.FULL,
        jnp.where(finite, jnp.where(piv_ok, Status.OK, Status.BAD_PIVOT), Status.NONFINITE),
    )
    idx = jnp.minimum(n, cap - 1)
    d = jnp.sqrt(jnp.where(ok, d2, 1.0))
    col = jnp.where(ok, l.at[idx].set(d), state.Lt[:, idx])
    w_new = (y - p.prior_mean - jnp.dot(l, state.w)) / d
    new = state._replace(
        X=state.X.at[idx].set(jnp.where(ok, x, state.X[idx])),
        y=state.y.at[idx].set(jnp.where(ok, y, state.y[idx])),
        Lt=state.Lt.at[:, idx].set(col),
        w=state.w.at[idx].set(jnp.where(ok, w_new, state.w[idx])),
        n=n + ok.astype(jnp.int32),
    )
    if state.coef is not None:
        e0 = _value_coef(1, state.dim, dtype)[0]
        new = new._replace(coef=state.coef.at[idx].set(jnp.where(ok, e0, state.coef[idx])))
    return _finish(state, new, status)


_add_jit = jax.jit(_add_impl)


def add_many(state: GPISState, X, y) -> GPISState:
    """Add a block of ``k`` observations at once (block append of the factor, O(k cap^2 + k^3)).

    All-or-nothing: if any point is rejected, none is added.

    Args:
        state: current state.
        X: ``(k, d)`` points.
        y: ``(k,)`` targets.
    """
    X = _check_points(X, state.dim, "add_many", batch=True)
    y = jnp.asarray(y)
    k = X.shape[0]
    if y.shape != (k,):
        raise GPISError(f"add_many: y must have shape ({k},), got {y.shape}")
    if k == 0:
        return state
    if k > state.capacity:
        raise GPISError(f"add_many: {k} points exceed the capacity {state.capacity}", Status.FULL)
    concrete = _is_concrete(state, X, y)
    if concrete:
        if not (bool(jnp.isfinite(X).all()) and bool(jnp.isfinite(y).all())):
            raise GPISError(f"add_many: {_STATUS_MESSAGES[Status.NONFINITE]}", Status.NONFINITE)
        if int(state.n) + k > state.capacity:
            raise GPISError(f"add_many: {_STATUS_MESSAGES[Status.FULL]}", Status.FULL)
        new = _add_many_jit(state, X, y)
        _raise_for(new.status, "add_many")
        return new
    return _add_many_impl(state, X, y)


def _add_many_impl(state: GPISState, X, y, C=None) -> GPISState:
    dtype = state.dtype
    X = X.astype(dtype)
    y = y.astype(dtype)
    if C is not None:
        if state.coef is None:
            raise GPISError(_NO_COEF)
        C = C.astype(dtype)
    p = state.params
    cap, n, k = state.capacity, state.n, X.shape[0]
    Kc = functional_covariance(p.kernel_fn, state.X, state.coef, X, C, p.length_scale)
    Kc = jnp.where(_valid_mask(state)[:, None], Kc, 0.0)  # (cap, k)
    L21 = _forward(state, Kc)  # (cap, k), zero rows >= n
    K22 = gram(p, X, C)
    S = K22 - L21.T @ L21
    L22 = jnp.linalg.cholesky(S)
    full = n + k > cap
    finite = jnp.isfinite(X).all() & jnp.isfinite(y).all()
    if C is not None:
        finite = finite & jnp.isfinite(C).all()
    piv_ok = jnp.isfinite(L22).all() & jnp.all(
        jnp.diagonal(L22) ** 2 > _pivot_rtol(dtype) * jnp.diagonal(K22)
    )
    ok = ~full & finite & piv_ok
    status = jnp.where(
        full,
        Status.FULL,
        jnp.where(finite, jnp.where(piv_ok, Status.OK, Status.BAD_PIVOT), Status.NONFINITE),
    )
    start = jnp.minimum(n, cap - k)
    zero = jnp.zeros_like(start)
    L22s = jnp.where(ok, L22, jnp.eye(k, dtype=dtype))
    w2 = solve_triangular(L22s, y - prior_values(p, C, k, dtype) - L21.T @ state.w, lower=True)
    block = L21 + lax.dynamic_update_slice(jnp.zeros((cap, k), dtype), L22s.T, (start, zero))
    old_block = lax.dynamic_slice(state.Lt, (zero, start), (cap, k))
    old_X = lax.dynamic_slice(state.X, (start, zero), (k, state.dim))
    old_y = lax.dynamic_slice(state.y, (start,), (k,))
    old_w = lax.dynamic_slice(state.w, (start,), (k,))
    new = state._replace(
        X=lax.dynamic_update_slice(state.X, jnp.where(ok, X, old_X), (start, zero)),
        y=lax.dynamic_update_slice(state.y, jnp.where(ok, y, old_y), (start,)),
        Lt=lax.dynamic_update_slice(state.Lt, jnp.where(ok, block, old_block), (zero, start)),
        w=lax.dynamic_update_slice(state.w, jnp.where(ok, w2, old_w), (start,)),
        n=n + jnp.where(ok, k, 0).astype(jnp.int32),
    )
    if state.coef is not None:
        Cn = _value_coef(k, state.dim, dtype) if C is None else C
        old_C = lax.dynamic_slice(state.coef, (start, zero), (k, state.dim + 1))
        new = new._replace(
            coef=lax.dynamic_update_slice(state.coef, jnp.where(ok, Cn, old_C), (start, zero))
        )
    return _finish(state, new, status)


_add_many_jit = jax.jit(_add_many_impl)

_NO_COEF = (
    "this GPIS state holds values only; create it with init(..., gradients=True) or "
    "enable_gradients(state) before adding gradient observations"
)


def add_observations(state: GPISState, X, coef, y) -> GPISState:
    """Add ``k`` linear observations ``y_i = coef[i, 0] f(X[i]) + coef[i, 1:] . grad f(X[i])``.

    The general form of :func:`add_many` (a block append of ``k`` rows, all or nothing); values,
    partial and directional derivatives can be mixed in one block. The noise variance of a row is
    ``coef[i, 0]^2 noise^2 + |coef[i, 1:]|^2 gradient_noise^2`` and its prior mean
    ``coef[i, 0] m``. Eager calls on a value-only state enable gradients first (host-side);
    under ``jit`` the state must already have them (:func:`enable_gradients`).

    Args:
        state: current state.
        X: ``(k, d)`` points.
        coef: ``(k, d + 1)`` functional coefficients.
        y: ``(k,)`` observed values.
    """
    X = _check_points(X, state.dim, "add_observations", batch=True)
    k = X.shape[0]
    coef = jnp.asarray(coef)
    y = jnp.asarray(y)
    if coef.shape != (k, state.dim + 1) or y.shape != (k,):
        raise GPISError(
            f"add_observations: need coef ({k}, {state.dim + 1}) and y ({k},), got "
            f"{coef.shape} and {y.shape}"
        )
    if k == 0:
        return state
    if k > state.capacity:
        raise GPISError(
            f"add_observations: {k} rows exceed the capacity {state.capacity}", Status.FULL
        )
    concrete = _is_concrete(state, X, coef, y)
    if concrete:
        if not all(bool(jnp.isfinite(a).all()) for a in (X, coef, y)):
            raise GPISError(
                f"add_observations: {_STATUS_MESSAGES[Status.NONFINITE]}", Status.NONFINITE
            )
        if int(state.n) + k > state.capacity:
            raise GPISError(f"add_observations: {_STATUS_MESSAGES[Status.FULL]}", Status.FULL)
        new = _add_obs_jit(enable_gradients(state), X, y, coef)
        _raise_for(new.status, "add_observations")
        return new
    if state.coef is None:
        raise GPISError(f"add_observations: {_NO_COEF}")
    return _add_many_impl(state, X, y, coef)


_add_obs_jit = jax.jit(_add_many_impl)


def gradient_coef(dim: int, directions=None, value: bool = False, dtype=None) -> jax.Array:
    """Coefficients (for :func:`add_observations`) of derivative observations at one point.

    Args:
        dim: input dimension ``d``.
        directions: ``(m, d)`` directions ``v`` (rows observe ``v . grad f``); default the axes.
        value: prepend a value row ``(1, 0, ..)``.
        dtype: float dtype.

    Returns:
        ``(m [+1], d + 1)`` coefficient rows.
    """
    dtype = dtype or jnp.result_type(float)
    V = jnp.eye(dim, dtype=dtype) if directions is None else jnp.asarray(directions, dtype)
    C = jnp.concatenate([jnp.zeros((V.shape[0], 1), dtype), V], axis=1)
    if value:
        C = jnp.concatenate([_value_coef(1, dim, dtype), C], axis=0)
    return C


def add_gradient(state: GPISState, x, g, value=None) -> GPISState:
    """Observe the gradient ``grad f(x) = g``: appends ``d`` rows (``d + 1`` with a value).

    Args:
        state: current state (with gradients, see :func:`add_observations`).
        x: ``(d,)`` point.
        g: ``(d,)`` observed gradient.
        value: optionally also observe ``f(x) = value`` in the same block (e.g. ``0.0`` for a
            contact with a measured normal).
    """
    x = _check_points(x, state.dim, "add_gradient", batch=False)
    g = jnp.asarray(g)
    if g.shape != (state.dim,):
        raise GPISError(f"add_gradient: g must have shape ({state.dim},), got {g.shape}")
    dtype = state.dtype
    C = gradient_coef(state.dim, value=value is not None, dtype=dtype)
    y = g.astype(dtype)
    if value is not None:
        y = jnp.concatenate([jnp.asarray(value, dtype).reshape(1), y])
    X = jnp.broadcast_to(x.astype(dtype), (C.shape[0], state.dim))
    return add_observations(state, X, C, y)


def tangent_basis(normal: jax.Array) -> jax.Array:
    """``(d - 1, d)`` orthonormal rows spanning the plane orthogonal to a unit ``(d,)`` normal.

    Branch-free (a Householder reflection that maps ``e_0`` to ``-sign(n_0) n``), so it is
    smooth in ``normal`` away from ``n_0 = 0`` and works under ``jit``/``vmap``.
    """
    d = normal.shape[-1]
    s = jnp.where(normal[0] >= 0, 1.0, -1.0).astype(normal.dtype)
    u = normal + s * jnp.eye(d, dtype=normal.dtype)[0]
    H = jnp.eye(d, dtype=normal.dtype) - 2.0 * jnp.outer(u, u) / jnp.dot(u, u)
    return H[1:]


def add_normal(state: GPISState, x, normal, magnitude=None, value=None) -> GPISState:
    """Observe a measured surface normal at ``x`` (the normal is ``grad f / |grad f|``, eq. 5).

    A normal fixes the direction of the gradient but not its length, so two forms exist:

    * ``magnitude=None`` (default): the ``d - 1`` tangential derivatives are zero
      (``t . grad f(x) = 0`` for an orthonormal tangent basis) -- no assumption on the gradient's
      length; the sign of the normal is carried by the value data around it.
    * ``magnitude=s``: the full gradient ``grad f(x) = s n`` (``d`` rows), as in Dragiev et al.;
      ``s`` must match the model's slope at the surface, or the level set is distorted; that
      slope is not known in advance (0.7-10 at the box's contacts in one exploration, see
      README), which is why the tangent form is the default.

    Args:
        state: current state (with gradients, see :func:`add_observations`).
        x: ``(d,)`` point.
        normal: ``(d,)`` outward normal (normalised here; zero or non-finite is rejected).
        magnitude: None or the gradient length ``s``.
        value: optionally also observe ``f(x) = value`` in the same block (``0.0`` on contact).
    """
    x = _check_points(x, state.dim, "add_normal", batch=False)
    normal = jnp.asarray(normal, state.dtype)
    if normal.shape != (state.dim,):
        raise GPISError(f"add_normal: normal must have shape ({state.dim},), got {normal.shape}")
    norm = jnp.linalg.norm(normal)
    if _is_concrete(normal) and not (bool(jnp.isfinite(norm)) and float(norm) > 0):
        raise GPISError("add_normal: the normal must be finite and non-zero", Status.NONFINITE)
    # inside jit a zero normal gives NaN directions, which the block append rejects (NONFINITE)
    n_hat = normal / norm
    dtype = state.dtype
    if magnitude is None:
        dirs, y = tangent_basis(n_hat), jnp.zeros((state.dim - 1,), dtype)
    else:
        dirs, y = jnp.eye(state.dim, dtype=dtype), jnp.asarray(magnitude, dtype) * n_hat
    C = gradient_coef(state.dim, dirs, value=value is not None, dtype=dtype)
    if value is not None:
        y = jnp.concatenate([jnp.asarray(value, dtype).reshape(1), y])
    X = jnp.broadcast_to(x.astype(dtype), (C.shape[0], state.dim))
    return add_observations(state, X, C, y)


def remove(state: GPISState, i) -> GPISState:
    """Delete observation ``i`` with an O(cap^2) Cholesky downdate (no refactorisation).

    Deleting row/column ``i`` of ``G`` leaves the leading block of the factor untouched and turns
    the trailing block into a rank-one *update* ``L33 L33^T + l32 l32^T``, applied column by column
    with Givens-like rotations; later observations shift down by one slot.

    Args:
        state: current state.
        i: index in ``[0, n)`` (observations are kept in insertion order, so ``0`` is the oldest).
    """
    i = jnp.asarray(i)
    if i.ndim != 0 or not jnp.issubdtype(i.dtype, jnp.integer):
        raise GPISError(f"remove: index must be an integer scalar, got {i!r}")
    if _is_concrete(state, i):
        if not 0 <= int(i) < int(state.n):
            raise GPISError(f"remove: index {int(i)} outside [0, {int(state.n)})", Status.BAD_INDEX)
        return _remove_jit(state, i)
    return _remove_impl(state, i)


def _remove_impl(state: GPISState, i) -> GPISState:
    ok = (i >= 0) & (i < state.n)
    return lax.cond(
        ok,
        lambda s: _finish(s, _remove_core(s, i), jnp.int32(Status.OK)),
        lambda s: _finish(s, s, jnp.int32(Status.BAD_INDEX)),
        state,
    )


def _remove_core(state: GPISState, i) -> GPISState:
    cap, n, dtype = state.capacity, state.n, state.dtype
    idx = jnp.arange(cap)
    src = jnp.minimum(jnp.where(idx >= i, idx + 1, idx), cap - 1)
    last = idx == cap - 1
    x = jnp.where(idx > i, state.Lt[i], 0.0)[src]  # l32, shifted into the new indexing
    x = jnp.where(last, 0.0, x)
    Lt = state.Lt[src][:, src]
    Lt = jnp.where(last[:, None] | last[None, :], 0.0, Lt)
    Lt = Lt.at[cap - 1, cap - 1].set(1.0)

    def body(k, carry):
        Lt, x = carry
        row = Lt[k]
        lkk, xk = row[k], x[k]
        r = jnp.sqrt(lkk**2 + xk**2)
        c, s = r / lkk, xk / lkk
        after = idx > k
        row = jnp.where(after, (row + s * x) / c, row).at[k].set(r)
        x = jnp.where(after, c * x - s * row, x)
        return Lt.at[k].set(row), x

    Lt, _ = lax.fori_loop(i, n - 1, body, (Lt, x))
    X = jnp.where(last[:, None], 0.0, state.X[src])
    y = jnp.where(last, 0.0, state.y[src])
    coef = None
    if state.coef is not None:
        e0 = _value_coef(1, state.dim, dtype)[0]
        coef = jnp.where(last[:, None], e0, state.coef[src])
    valid = idx < n - 1
    prior = prior_values(state.params, coef, cap, dtype)
    w = solve_triangular(Lt.T, jnp.where(valid, y - prior, 0.0), lower=True)
    return state._replace(X=X, y=y, Lt=Lt.astype(dtype), w=w, n=n - 1, coef=coef)


_remove_jit = jax.jit(_remove_impl)


# ----------------------------------------------------------------------------------------------
# prediction


def mean_with_weights(state: GPISState, b: jax.Array, x: jax.Array) -> jax.Array:
    """Posterior mean (eq. 2) at ``x`` given precomputed :func:`weights` ``b``."""
    return state.params.prior_mean + jnp.dot(kappa(state, x), b)


def mean(state: GPISState, x: jax.Array) -> jax.Array:
    """Posterior mean ``mu_F(x) = m + kappa(x)^T G^{-1}(Y - m)`` (eq. 2) at one ``(d,)`` point."""
    return mean_with_weights(state, weights(state), x)


def variance(state: GPISState, x: jax.Array) -> jax.Array:
    """Posterior variance ``V_F(x) = k(x, x) - kappa^T G^{-1} kappa`` (eq. 3), clamped at 0."""
    p = state.params
    v = _forward(state, kappa(state, x))
    return jnp.maximum(p.kernel_fn(x, x, p.length_scale) - jnp.dot(v, v), 0.0)


def predict(state: GPISState, Xq: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Mean and variance at a batch of points with one multi-right-hand-side solve.

    Args:
        state: the GPIS.
        Xq: ``(m, d)`` query points.

    Returns:
        ``(mean, variance)``, each ``(m,)``. Memory is ``O(cap * m)``: chunk large batches.
    """
    p = state.params
    K = kappa_matrix(state, Xq)
    V = _forward(state, K)
    kxx = jax.vmap(lambda x: p.kernel_fn(x, x, p.length_scale))(Xq)
    mu = p.prior_mean + V.T @ state.w
    var = jnp.maximum(kxx - jnp.sum(V * V, axis=0), 0.0)
    return mu, var


def mean_grad(state: GPISState, x: jax.Array) -> jax.Array:
    """Gradient of the mean ``g_F(x)`` (eq. 4) by autodiff, ``(d,)``."""
    return jax.grad(mean, argnums=1)(state, x)


def _safe_normalize(g: jax.Array) -> jax.Array:
    n2 = jnp.dot(g, g)
    ok = n2 > jnp.finfo(g.dtype).tiny
    return jnp.where(ok, g * lax.rsqrt(jnp.where(ok, n2, 1.0)), 0.0)


def normal(state: GPISState, x: jax.Array) -> jax.Array:
    """Surface normal ``n_F = g_F / ||g_F||`` (eq. 5), pointing outwards (towards free space).

    Returns zeros where the gradient vanishes (e.g. far from all data), never NaN.
    """
    return _safe_normalize(mean_grad(state, x))


def variance_grad(state: GPISState, x: jax.Array) -> jax.Array:
    """Gradient of the variance (eq. 6) by autodiff, ``(d,)``."""
    return jax.grad(variance, argnums=1)(state, x)


def mean_hessian(state: GPISState, x: jax.Array) -> jax.Array:
    """Hessian of the mean ``(d, d)`` (surface curvature is its projection on the tangent plane)."""
    return jax.hessian(mean, argnums=1)(state, x)
