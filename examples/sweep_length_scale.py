"""A parameter sweep is one vmapped call: GPIS fits over length scales, scored on held-out points.

python examples/sweep_length_scale.py
"""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxgpis as gp  # noqa: E402
from jaxgpis import shapes  # noqa: E402

box = shapes.Box()
X = box.sample_surface(400, 0)
test = box.sample_surface(200, 1)
ls = jnp.linspace(0.05, 0.5, 10)


def score(length_scale):
    state = gp.fit(gp.GPISParams(length_scale=length_scale), X, jnp.zeros(len(X)), capacity=512)
    mu = jax.vmap(lambda x: gp.mean(state, x))(jnp.asarray(test))
    return jnp.sqrt(jnp.mean(mu**2))  # the mean should vanish on the true surface


rms = jax.jit(jax.vmap(score))(ls)
for length_scale, e in zip(np.asarray(ls), np.asarray(rms), strict=True):
    print(f"l = {length_scale:.3f}: RMS mean on held-out surface points {e:.4f}")
