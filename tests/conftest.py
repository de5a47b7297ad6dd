"""Test configuration: float64 is enabled so both dtypes can be tested side by side.

Functions under test must preserve the dtype of their inputs; float32 tests pass float32 arrays.
"""

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

# Tolerances keyed by dtype: (rtol, atol) for comparisons against float64 numpy references.
TOL = {np.float32: (2e-3, 2e-4), np.float64: (1e-8, 1e-10)}


@pytest.fixture(params=[np.float32, np.float64], ids=["f32", "f64"])
def dtype(request):
    return request.param


@pytest.fixture
def tol(dtype):
    return TOL[dtype]
