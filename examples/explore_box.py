"""Explore the paper's box with the greedy strategy and our greedy_global, and print the histories.

python examples/explore_box.py
"""

import jax

jax.config.update("jax_enable_x64", True)

from jaxgpis import shapes  # noqa: E402
from jaxgpis.sim import kinematic  # noqa: E402

box = shapes.Box()
for strategy in ("greedy", "greedy_global", "random_probe"):
    res = kinematic.explore(box, strategy, budget=2.0, key=0, checkpoint=0.5)
    print(strategy)
    for t, n, u, h in zip(res.travel, res.n_points, res.uncertainty, res.hausdorff, strict=True):
        print(f"  travel {t:4.2f} m  points {n:4d}  U {u:.4f}  Hausdorff {h:.4f} m")
