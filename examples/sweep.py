"""A parameter sweep as one vmapped call: whole greedy explorations of the paper's box over
length scale x sliding step (the travel between two samples) x seeds, scored on the true surface
and plotted.

    python examples/sweep.py [out.png]    # JAXGPIS_EXAMPLES_SMALL=1 for a quick run (the tests)

``greedy_run`` is a pure function of its numeric settings, so ``jax.vmap`` runs the whole grid as
one program (on XLA:CPU its members run one after another, see ``jaxgpis.sim.ideal``).
"""

import os
import sys

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxgpis as gp  # noqa: E402
from jaxgpis import experiments, shapes  # noqa: E402
from jaxgpis.io import atomic_write  # noqa: E402
from jaxgpis.sim import ideal, kinematic  # noqa: E402

small = os.environ.get("JAXGPIS_EXAMPLES_SMALL") == "1"
out = sys.argv[1] if len(sys.argv) > 1 else "sweep.png"
box = shapes.Box()
ls = jnp.array([0.15, 0.3] if small else [0.1, 0.15, 0.2, 0.3])
steps = jnp.array([0.01, 0.02] if small else [0.005, 0.01, 0.02])
n_seeds, budget = (2, 0.2) if small else (3, 1.0)
truth = jnp.asarray(box.sample_surface(500, 0))  # held-out points of the true surface
L, D, S = (g.ravel() for g in jnp.meshgrid(ls, steps, jnp.arange(n_seeds), indexing="ij"))
dirs = jnp.asarray([experiments.start_direction(s) for s in range(n_seeds)])[S]
# the step is traced, so the static buffer sizes come from the smallest one
capacity = ideal.run_capacity(budget, float(steps.min()), 1) + 256
max_steps = int(4 * budget / float(steps.min())) + 16


def run(length_scale, step, direction):
    r = kinematic.greedy_run(
        box, gp.GPISParams(length_scale=length_scale), direction, budget=budget, spacing=step,
        capacity=capacity, max_steps=max_steps,
    )  # fmt: skip
    mu, var = gp.predict(r.state, truth)
    return r.travel, r.state.n, jnp.sqrt(jnp.mean(mu**2)), jnp.mean(var)


travel, n, rms, var = jax.jit(jax.vmap(run))(L, D, dirs)  # every run in one call
shape = (len(ls), len(steps), n_seeds)
rms_med = np.median(np.asarray(rms).reshape(shape), axis=2)
for i, l in enumerate(np.asarray(ls)):
    for j, a in enumerate(np.asarray(steps)):
        k = (i * len(steps) + j) * n_seeds
        print(
            f"l = {l:.2f}  step = {a:.3f} m: RMS mean on the true surface {rms_med[i, j]:.4f}  "
            f"(points {np.asarray(n)[k : k + n_seeds].tolist()}, "
            f"travel {np.round(np.asarray(travel)[k : k + n_seeds], 3).tolist()} m)"
        )

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

fig, ax = plt.subplots(figsize=(5, 4))
im = ax.imshow(rms_med, origin="lower", cmap="viridis")
ax.set_xticks(range(len(steps)), [f"{a:.3f}" for a in np.asarray(steps)])
ax.set_yticks(range(len(ls)), [f"{v:.2f}" for v in np.asarray(ls)])
ax.set_xlabel("sliding step between samples [m]")
ax.set_ylabel("length scale l [m]")
ax.set_title(f"box, greedy, {budget:g} m: RMS mean on the surface\n(median of {n_seeds} seeds)")
fig.colorbar(im, ax=ax)
fig.tight_layout()
atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=100))
print(f"wrote {out}")
