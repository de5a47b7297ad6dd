"""What physics costs: uncertainty U (eq. 8) and Hausdorff distance against travel for exploration
runs in the MJX physics loop next to the idealised simulator (``jaxgpis.sim.kinematic.explore``),
on the paper's box (0.5 x 0.5 x 0.25 m), with the paper's GPIS (l = 0.2, sigma_n = 0.3, m = 1).

Strategies: greedy (eq. 28; physics: the jitted greedy step of the loop, ideal: ``"greedy"``) and
global (eq. 29, ``kinematic.make_policy("global", ExploreConfig())`` in both worlds; physics:
host-side re-planning between jitted 1 s segments, ``rollout(..., policy=...)``). The global
strategy is also the recommended strategy of the shape benchmark (``RECOMMENDED_STRATEGY``; its
recommended model, the superquadric prior, is not in the physics loop).

Metrics are computed the same way in both worlds, at the same travel checkpoints: a GPIS fitted
to the data recorded by then (the physics run: the prefix up to the first 5 Hz tick whose travel
reaches the checkpoint, ``physics.result.add_metrics(ticks=...)``), marching cubes at
``resolution`` cells per axis over the box's bounds plus ``margin``, Hausdorff on ``samples``
points of each surface.

Writes ``benchmarks/results/physics_vs_ideal.json``.

    python benchmarks/physics_vs_ideal.py [--quick] [--seeds 2] [--budget 2.0]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
from _common import Bench, print_table  # noqa: E402

RESOLUTION, SAMPLES, MARGIN = 32, 2000, 0.05


def physics_run(scene, strategy: str, seed: int, budget: float, checkpoints, bench: Bench) -> dict:
    from jaxgpis.sim.explore_config import ExploreConfig
    from jaxgpis.sim.kinematic import make_policy
    from jaxgpis.sim.physics.config import RolloutConfig
    from jaxgpis.sim.physics.mjx_loop import rollout
    from jaxgpis.sim.physics.result import add_metrics

    # sliding runs at 0.05-0.08 m/s: explore long enough for the budget (the excess is cut off)
    cfg = RolloutConfig(explore_time=budget / 0.04 + 2.0, start_jitter=0.01)
    policy = None if strategy == "greedy" else make_policy(strategy, ExploreConfig())
    t0 = time.perf_counter()
    res = jax.tree.map(np.asarray, rollout(scene, cfg, jax.random.key(seed), policy=policy))
    wall = time.perf_counter() - t0
    tr = res.travel
    ticks = [int(np.argmax(tr >= c)) if tr[-1] >= c else -1 for c in checkpoints]
    m = add_metrics(
        scene,
        cfg,
        res,
        resolution=RESOLUTION,
        samples=SAMPLES,
        margin=MARGIN,
        ticks=[k for k in ticks if k >= 0],
    )
    U = [float(m.uncertainty[k]) if k >= 0 else None for k in ticks]
    H = [float(m.hausdorff[k]) if k >= 0 else None for k in ticks]
    out = dict(
        world="physics (MJX probe)",
        strategy=strategy,
        seed=seed,
        status=res.status_name(),
        travel=[float(tr[k]) if k >= 0 else None for k in ticks],
        n_points=[int(res.n_points[k]) if k >= 0 else None for k in ticks],
        uncertainty=U,
        hausdorff=H,
        total_travel=float(tr[-1]),
        sim_time_s=float(res.t[-1]),
        contact_fraction=float(res.contact_fraction),
        wall_s=wall,
    )
    bench.progress(f"physics {strategy} seed {seed}: U {U} H {H} ({wall:.0f} s)")
    return out


def ideal_run(shape, strategy: str, seed: int, budget: float, checkpoints, bench: Bench) -> dict:
    from jaxgpis.sim.kinematic import explore

    t0 = time.perf_counter()
    r = explore(
        shape,
        strategy=strategy,
        budget=budget,
        key=seed,
        checkpoints=tuple(checkpoints),
        mesh_resolution=RESOLUTION,
        hausdorff_samples=SAMPLES,
        margin=MARGIN,
    )
    wall = time.perf_counter() - t0
    tr = np.asarray(r.travel)
    idx = [int(np.argmin(np.abs(tr - c))) for c in checkpoints]
    U = [float(np.asarray(r.uncertainty)[i]) for i in idx]
    H = [float(np.asarray(r.hausdorff)[i]) for i in idx]
    bench.progress(f"ideal {strategy} seed {seed}: U {U} H {H} ({wall:.0f} s)")
    return dict(
        world="ideal (kinematic.explore)",
        strategy=strategy,
        seed=seed,
        status=r.status,
        travel=[float(tr[i]) for i in idx],
        n_points=[int(np.asarray(r.n_points)[i]) for i in idx],
        uncertainty=U,
        hausdorff=H,
        wall_s=wall,
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="1 seed, 1 m")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--budget", type=float, default=2.0)
    args = ap.parse_args()
    seeds = 1 if args.quick else args.seeds
    budget = 1.0 if args.quick else args.budget
    checkpoints = [c for c in (0.25, 0.5, 1.0, 2.0, 4.0) if c <= budget]
    from jaxgpis.shapes import Box
    from jaxgpis.sim.physics.scene import make_scene

    box = Box()
    scene = make_scene(box)
    bench = Bench(
        "physics_vs_ideal",
        shape="Box(0.5, 0.5, 0.25)",
        model="paper (IMQ l=0.2, sigma_n=0.3, m=1)",
        seeds=seeds,
        budget_m=budget,
        checkpoints_m=checkpoints,
        resolution=RESOLUTION,
        hausdorff_samples=SAMPLES,
        margin_m=MARGIN,
        physics="MJX probe, default scene (start 0.3 m from the +x face), start_jitter 1 cm",
    )
    runs = []
    for strategy in ("greedy", "global"):
        for seed in range(seeds):
            runs.append(physics_run(scene, strategy, seed, budget, checkpoints, bench))
            runs.append(ideal_run(box, strategy, seed, budget, checkpoints, bench))
    rows = []
    for world in ("physics (MJX probe)", "ideal (kinematic.explore)"):
        for strategy in ("greedy", "global"):
            rs = [r for r in runs if r["world"] == world and r["strategy"] == strategy]
            for i, c in enumerate(checkpoints):
                u = [r["uncertainty"][i] for r in rs if r["uncertainty"][i] is not None]
                h = [r["hausdorff"][i] for r in rs if r["hausdorff"][i] is not None]
                rows.append(
                    dict(
                        world=world.split()[0],
                        strategy=strategy,
                        travel_m=c,
                        U_median=float(np.median(u)) if u else float("nan"),
                        hausdorff_cm=100 * float(np.median(h)) if h else float("nan"),
                        runs=len(u),
                    )
                )
    print_table(rows, list(rows[0]), title=f"U and Hausdorff against travel, box, {seeds} seeds")
    out = Path(__file__).parent / "results" / "physics_vs_ideal.json"
    bench.finish({"runs": runs, "table": rows}, out)


if __name__ == "__main__":
    main()
