"""The update-latency microbenchmark in a few lines: one incremental ``add`` (jitted, donated:
one triangular solve on the factor, O(n^2)) against refitting the same data (one Cholesky,
O(n^3)).

    python examples/update_latency.py     # JAXGPIS_EXAMPLES_SMALL=1 for a quick run (the tests)

``benchmarks/update_latency.py`` is the full benchmark (sizes, dtypes, HLO checks, JSON).
"""

import os
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import jaxgpis as gp  # noqa: E402

n = 256 if os.environ.get("JAXGPIS_EXAMPLES_SMALL") == "1" else 2048
X = np.random.default_rng(0).uniform(-0.3, 0.3, (n + 17, 3))
params, y = gp.GPISParams(), np.zeros(n)
fit = lambda: jax.block_until_ready(gp.fit(params, X[:n], y, capacity=n + 128))  # noqa: E731
state = fit()  # compiles
t0 = time.perf_counter()
state = fit()
t_fit = time.perf_counter() - t0
add = jax.jit(gp.add, donate_argnums=0)
state = jax.block_until_ready(add(state, X[n], 0.0))  # compiles
times = []
for x in X[n + 1 :]:
    t0 = time.perf_counter()
    state = jax.block_until_ready(add(state, x, 0.0))
    times.append(time.perf_counter() - t0)
t_add = float(np.median(times))
print(f"n = {int(state.n)}: add {1e3 * t_add:.3f} ms (median of {len(times)}), ", end="")
print(f"refit {1e3 * t_fit:.1f} ms: refit / add = {t_fit / t_add:.0f}x")
