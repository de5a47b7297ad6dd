"""jaxgpis as a functional library: fit, add, predict, gradients, mesh and eq. 8 in twenty lines.

python examples/library.py            # JAXGPIS_EXAMPLES_SMALL=1 for a quick run (the tests)
"""

import os

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxgpis as gp  # noqa: E402

small = os.environ.get("JAXGPIS_EXAMPLES_SMALL") == "1"
n = 80 if small else 300
rng = np.random.default_rng(0)
P = rng.normal(size=(n, 3))
P = 0.2 * P / np.linalg.norm(P, axis=1, keepdims=True)  # touches on a sphere of radius 0.2

state = gp.fit(gp.GPISParams(), P[: n // 2], np.zeros(n // 2), capacity=n + 64)  # one Cholesky
add = jax.jit(gp.add, donate_argnums=0)  # one triangular solve per point, buffers in place
for x in P[n // 2 :]:
    state = add(state, x, 0.0)
mu, var = gp.predict(state, jnp.asarray(1.5 * P[:4]))  # batch mean and variance, off the surface
pole = jnp.array([0.0, 0.0, 0.2])
normal = gp.normal(state, pole)  # eq. 5: the normalised mean gradient, by autodiff
dvar = gp.variance_grad(state, pole)  # eq. 6
dmu = jax.grad(gp.mean, argnums=1)(state, pole)  # any other gradient: jax.grad of a scalar
mesh = gp.extract_mesh(state, np.array([[-0.35] * 3, [0.35] * 3]), 24 if small else 48)
U = gp.uncertainty_measure(state, mesh)  # eq. 8

r = np.linalg.norm(mesh.vertices, axis=1)
print(f"points: {int(state.n)}  status: {gp.Status(int(state.status)).name}")
print(f"mean off the surface: {np.round(np.asarray(mu), 3)}  variance: {np.asarray(var).max():.4f}")
print(f"normal at the north pole: {np.round(np.asarray(normal), 4)}")
print(
    f"|grad mean| {float(jnp.linalg.norm(dmu)):.3f}  |grad var| {float(jnp.linalg.norm(dvar)):.2e}"
)
print(f"mesh: {len(mesh.vertices)} vertices, radius {r.min():.4f} .. {r.max():.4f} (true 0.2)")
print(f"uncertainty measure U = {U:.5f}")
