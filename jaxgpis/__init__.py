"""jaxgpis: differentiable Gaussian process implicit surfaces and active tactile exploration.

The GPIS core (paper sec. III) lives in :mod:`jaxgpis.gpis` and :mod:`jaxgpis.surface`; the most
used names are re-exported here::

    import jaxgpis as gp
    state = gp.fit(gp.GPISParams(), X, y)          # or gp.init(params, capacity) + gp.add
    mu, var = gp.predict(state, Xq)
    state = gp.set_prior(state, gp.priors.fit_prior(X[y == 0]))  # superquadric prior mean
    mesh = gp.extract_mesh(state, bounds, 64)
    U = gp.uncertainty_measure(state, mesh)        # eq. 8
"""

from jaxgpis import kernels, priors, sharding
from jaxgpis.gpis import (
    GPISError,
    GPISParams,
    GPISState,
    Status,
    add,
    add_gradient,
    add_many,
    add_normal,
    add_observations,
    default_capacity,
    enable_gradients,
    ensure_capacity,
    fit,
    init,
    kappa,
    mean,
    mean_grad,
    mean_hessian,
    mean_with_weights,
    normal,
    predict,
    remove,
    resize,
    set_prior,
    valid_data,
    variance,
    variance_grad,
    weights,
)
from jaxgpis.surface import (
    SurfaceMesh,
    compact,
    evaluate_grid,
    evaluate_mean,
    evaluate_normals,
    evaluate_variance,
    extract_mesh,
    surface_average,
    uncertainty_measure,
    write_obj,
    write_ply,
)

__version__ = "0.1.0"

__all__ = [
    "GPISError",
    "GPISParams",
    "GPISState",
    "Status",
    "SurfaceMesh",
    "add",
    "add_gradient",
    "add_many",
    "add_normal",
    "add_observations",
    "compact",
    "default_capacity",
    "enable_gradients",
    "ensure_capacity",
    "evaluate_grid",
    "evaluate_mean",
    "evaluate_normals",
    "evaluate_variance",
    "extract_mesh",
    "fit",
    "init",
    "kappa",
    "kernels",
    "mean",
    "mean_grad",
    "mean_hessian",
    "mean_with_weights",
    "normal",
    "predict",
    "priors",
    "remove",
    "resize",
    "set_prior",
    "sharding",
    "surface_average",
    "uncertainty_measure",
    "valid_data",
    "variance",
    "variance_grad",
    "weights",
    "write_obj",
    "write_ply",
]
