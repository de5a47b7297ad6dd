"""Gaussian process implicit surface (paper sec. III, eq. 2-6) with an incremental Cholesky factor.

The model keeps, in fixed-capacity buffers, the inputs ``X``, targets ``y`` and the Cholesky
factor of ``G = K + sigma_n^2 I``. The factor is stored *transposed* (the upper factor ``L^T`` in a
row-major buffer): XLA:CPU hands LAPACK column-major matrices, and a row-major ``L^T`` is exactly a
column-major ``L``, so every triangular solve is a free reinterpretation rather than an n x n copy
(with a row-major ``L`` XLA inserts that transpose on every solve: 22.7 ms against 1.4 ms per solve
at n = 2048 on 2 cores).
Unused slots hold an identity block. The triangular solves and the row deletion of :func:`remove`
read only the leading ``n x n`` block of the buffer (:mod:`~jaxgpis.gpis.triangular`: native XLA:CPU
kernels, a full-buffer XLA fallback elsewhere), so the cost of an update follows ``n``, not the
capacity.

Instead of the weights ``b = G^{-1}(y - m)`` the state keeps ``w = L^{-1}(y - m)``, which extends in
O(n) when a row is appended, so :func:`add` costs one triangular solve. The prior mean ``m`` is the
paper's constant ``params.prior_mean`` or, with ``state.prior`` set (:func:`set_prior`,
``fit(..., prior=...)``, ``init(..., prior=...)``), a :class:`jaxgpis.priors.PriorParams`
function ``m(x)``; the GP then models the residual ``y - m(X)``.

Every function is pure and works under ``jit`` and ``vmap``. Called eagerly (outside any
transformation) the updates validate their input and raise :class:`GPISError`; inside ``jit`` they
never raise: a rejected update returns the state unchanged except for ``status`` (a
:class:`Status` code) and the ``n_rejected`` counter.

Modules: :mod:`~jaxgpis.gpis.types` (status, errors, parameters, state),
:mod:`~jaxgpis.gpis.validate` (eager checks, status selection), :mod:`~jaxgpis.gpis.factor`
(construction, the batch factorisation, buffers), :mod:`~jaxgpis.gpis.update` (add, add_many,
remove, set_prior), :mod:`~jaxgpis.gpis.observations` (gradient and normal rows),
:mod:`~jaxgpis.gpis.predict` (mean, variance, gradients, normals), :mod:`~jaxgpis.gpis.jets`
(all of them at one point from one solve; :func:`add_with_jets`: an add and the jets at the new
point from one solve), :mod:`~jaxgpis.gpis.triangular` (the solves) and
:mod:`~jaxgpis.gpis.streaming` (dense streams: a grid of fixed-capacity cells, bounded memory).
"""

from jaxgpis.gpis.factor import (
    Factorization,
    default_capacity,
    ensure_capacity,
    factorize,
    fit,
    forward_solve,
    gram,
    init,
    noise_variance,
    prior_rows,
    prior_values,
    resize,
    select_prior,
    valid_data,
    valid_mask,
    value_coef,
    weights,
)
from jaxgpis.gpis.jets import PointJets, add_with_jets, point_jets
from jaxgpis.gpis.observations import (
    add_gradient,
    add_normal,
    add_observations,
    enable_gradients,
    gradient_coef,
    tangent_basis,
)
from jaxgpis.gpis.predict import (
    kappa,
    kappa_matrix,
    mean,
    mean_grad,
    mean_hessian,
    mean_with_weights,
    normal,
    normal_or_zero,
    normal_rtol,
    predict,
    prior_at,
    variance,
    variance_grad,
)
from jaxgpis.gpis.streaming import (
    Stream,
    StreamParams,
    cell_boxes,
    cell_of,
    init_stream,
    partition_weights,
    stream_add,
    stream_bytes,
    stream_mean,
    stream_predict,
)
from jaxgpis.gpis.types import (
    PARAM_RANGES,
    STATUS_MESSAGES,
    GPISError,
    GPISParams,
    GPISState,
    Status,
)
from jaxgpis.gpis.update import add, add_many, append_block, remove, set_prior
from jaxgpis.gpis.validate import first_failure, pivot_rtol
from jaxgpis.kernels import Kernel, functional_covariance, get_kernel, kernel_vector

__all__ = [
    "PARAM_RANGES",
    "STATUS_MESSAGES",
    "Factorization",
    "GPISError",
    "GPISParams",
    "GPISState",
    "Kernel",
    "PointJets",
    "Status",
    "Stream",
    "StreamParams",
    "add",
    "add_gradient",
    "add_many",
    "add_with_jets",
    "add_normal",
    "add_observations",
    "append_block",
    "cell_boxes",
    "cell_of",
    "default_capacity",
    "enable_gradients",
    "ensure_capacity",
    "factorize",
    "first_failure",
    "fit",
    "forward_solve",
    "functional_covariance",
    "get_kernel",
    "gradient_coef",
    "gram",
    "init",
    "init_stream",
    "kappa",
    "kappa_matrix",
    "kernel_vector",
    "mean",
    "mean_grad",
    "mean_hessian",
    "mean_with_weights",
    "noise_variance",
    "normal",
    "normal_or_zero",
    "normal_rtol",
    "partition_weights",
    "pivot_rtol",
    "point_jets",
    "predict",
    "prior_at",
    "prior_rows",
    "prior_values",
    "remove",
    "resize",
    "select_prior",
    "set_prior",
    "stream_add",
    "stream_bytes",
    "stream_mean",
    "stream_predict",
    "tangent_basis",
    "valid_data",
    "valid_mask",
    "value_coef",
    "variance",
    "variance_grad",
    "weights",
]
