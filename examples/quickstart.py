"""Fit a GPIS to touches on a sphere, add points incrementally, mesh it and measure eq. 8.

python examples/quickstart.py
"""

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import jaxgpis as gp  # noqa: E402

rng = np.random.default_rng(0)
P = rng.normal(size=(300, 3))
P = 0.2 * P / np.linalg.norm(P, axis=1, keepdims=True)

state = gp.fit(gp.GPISParams(), P[:100], np.zeros(100), capacity=512)
add = jax.jit(gp.add, donate_argnums=0)  # one triangular solve per point, buffers in place
for x in P[100:]:
    state = add(state, x, 0.0)
print("points:", int(state.n), "status:", gp.Status(int(state.status)).name)

bounds = np.array([[-0.35] * 3, [0.35] * 3])
mesh = gp.extract_mesh(state, bounds, 48)
r = np.linalg.norm(mesh.vertices, axis=1)
print(f"{len(mesh.vertices)} vertices, radius {r.min():.4f}..{r.max():.4f} (true 0.2)")
print(f"uncertainty measure U = {gp.uncertainty_measure(state, mesh):.5f}")
x = np.array([0.0, 0.0, 0.2])
print("normal at the north pole:", np.round(np.asarray(gp.normal(state, x)), 4))
