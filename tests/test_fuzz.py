"""Table-driven bad-input tests over the public API: each case must give a clear error that
names the argument (or a flagged status), never a hang, a silent wrong number or a traceback
from deep inside. Cases found by trying the library as a careless or hostile user would."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jaxgpis import numerics, shapes
from jaxgpis.sim import kinematic as K

NAN, INF = math.nan, math.inf

# (ExploreConfig field, bad value, words the message must contain)
EXPLORE_CONFIG_CASES = [
    ("alpha", NAN, "alpha"),
    ("alpha", 0.0, "alpha"),
    ("alpha", -0.04, "alpha"),
    ("spacing", 0.0, "spacing"),
    ("spacing", -0.01, "spacing"),
    ("spacing", NAN, "spacing"),
    ("spacing", 1e-6, "spacing"),
    ("checkpoint", 0.0, "checkpoint"),
    ("checkpoint", -0.1, "checkpoint"),
    ("checkpoints", (), "checkpoints"),
    ("checkpoints", (0.5, NAN), "checkpoints"),
    ("margin", -0.25, "margin"),
    ("mesh_resolution", 100000, "mesh_resolution"),
    ("plan_resolution", 2048, "plan_resolution"),
    ("mesh_resolution", 40.5, "mesh_resolution"),
    ("hausdorff_samples", 0, "hausdorff_samples"),
    ("t_star", 0.0, "t_star"),
    ("retarget_ratio", 2.0, "retarget_ratio"),
    ("u_threshold", -1.0, "u_threshold"),
    ("start_direction", (0.0, 0.0, 0.0), "start_direction"),
    ("start_direction", (NAN, 0.0, 0.0), "start_direction"),
    ("start_direction", (1.0, 0.0), "start_direction"),
    ("start_offset", (INF, 0.0, 0.0), "start_offset"),
    ("normals", "magic", "normals"),
    ("model", "blob", "model"),
    ("prior_refit_distance", 0.0, "prior_refit_distance"),
    ("approach_length", 0.01, "approach_length"),
]


@pytest.mark.parametrize(("field", "value", "words"), EXPLORE_CONFIG_CASES)
def test_explore_config_refuses_bad_values(field, value, words):
    with pytest.raises(ValueError, match=words):
        K.ExploreConfig(**{field: value})
    # and through explore's keyword overrides, before any work is done
    with pytest.raises(ValueError, match=words):
        K.explore(shapes.Sphere(radius=0.1), budget=0.1, **{field: value})


@pytest.mark.parametrize("budget", [0.0, -1.0, NAN, INF])
def test_explore_refuses_bad_budgets(budget):
    with pytest.raises(ValueError, match="budget"):
        K.explore(shapes.Sphere(radius=0.1), budget=budget)


def test_explore_refuses_runs_beyond_the_memory_limit_before_allocating():
    with pytest.raises(ValueError, match=r"GP rows .* spacing"):
        K.explore(shapes.Box(), budget=100.0, spacing=1e-3)


def test_explore_refuses_a_start_inside_the_object():
    # the ray starts at centre + offset - reach d: an offset of -0.8 m along -x puts it inside
    with pytest.raises(ValueError, match="inside the object"):
        K.explore(
            shapes.Box(), budget=0.1, start_direction=(-1.0, 0.0, 0.0), start_offset=(-0.8, 0, 0)
        )


@pytest.mark.parametrize(
    ("value", "kw", "ok"),
    [
        (1.0, dict(lo=0.0), True),
        (np.float32(2.0), dict(lo=0.0), True),
        (np.array(3.0), dict(lo=0.0), True),
        (0.0, dict(lo=0.0, lo_open=True), False),
        (NAN, dict(), False),
        ("0.2", dict(), False),
        (np.zeros(2), dict(), False),
        (3.5, dict(integer=True), False),
        (11, dict(hi=10), False),
    ],
)
def test_check_number(value, kw, ok):
    if ok:
        assert numerics.check_number(value, "x", **kw) == float(value)
    else:
        with pytest.raises(ValueError, match="x must"):
            numerics.check_number(value, "x", **kw)


def test_a_rejected_jitted_fit_leaves_no_nan_anywhere(dtype):
    """jit(fit) on data with a NaN is rejected (status NONFINITE) and every leaf of the state is
    finite, so later good adds give finite gradients and normals (before: NaN stayed in the
    padding rows and variance_grad returned NaN after later adds)."""
    import jax
    import jax.numpy as jnp

    import jaxgpis as gp

    rng = np.random.default_rng(0)
    X = rng.normal(size=(20, 3)).astype(dtype)
    X[3, 1] = np.nan
    s = jax.jit(gp.fit, static_argnums=3)(gp.GPISParams(), X, np.zeros(20, dtype), 64)
    assert int(s.status) == gp.Status.NONFINITE and int(s.n) == 0
    for leaf in jax.tree_util.tree_leaves(s):
        assert np.all(np.isfinite(np.asarray(leaf))), leaf
    add = jax.jit(gp.add)
    for p in rng.normal(size=(8, 3)).astype(dtype):
        s = add(s, jnp.asarray(0.15 * p / np.linalg.norm(p)), jnp.zeros((), dtype))
    q = jnp.asarray([0.2, 0.1, 0.0], dtype)
    assert np.all(np.isfinite(np.asarray(gp.variance_grad(s, q))))
    assert abs(float(jnp.linalg.norm(gp.normal(s, q))) - 1.0) < 1e-3
