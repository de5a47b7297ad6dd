"""Exploration benchmarks: strategy step latency and the strategy comparison (Fig. 3e/3f).

Run::

    python benchmarks/exploration.py            # full: latencies + box & bowl, 8 m, 5 seeds
    python benchmarks/exploration.py --quick    # small: latencies at n=500 + box, 2 m, 2 seeds
    python benchmarks/exploration.py --skip-compare   # latencies only

Latency targets (this 2-core machine): a greedy step (GP update + eq. 28 direction) under 10 ms
at n = 2000, one global re-plan (mesh + graph + Dijkstra) at n = 2000 under 1 s.
Writes ``benchmarks/results/exploration.json`` (and the comparison's CSV/JSON/pictures into
``benchmarks/results/exploration/``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import Bench, Timing, compile_seconds, fmt_seconds, print_table  # noqa: E402

import jaxgpis as gp  # noqa: E402
from jaxgpis import experiments, shapes  # noqa: E402
from jaxgpis.strategies import global_path, greedy_direction  # noqa: E402

HERE = Path(__file__).resolve().parent


def box_state(n: int, seed: int = 0) -> gp.GPISState:
    """A GPIS of ``n`` box-surface contacts plus 5 % free-space points, with headroom."""
    box = shapes.Box()
    k_free = max(n // 20, 1)
    P = box.sample_surface(n - k_free, seed)
    rng = np.random.default_rng(seed)
    F = rng.normal(size=(k_free, 3))
    F = 0.5 * F / np.linalg.norm(F, axis=1, keepdims=True)
    X = np.vstack([P, F])
    y = np.r_[np.zeros(len(P)), np.ones(k_free)]
    return gp.fit(gp.GPISParams(), X, y, capacity=gp.default_capacity(n + 64))


def _step(state, x):
    state = gp.add(state, x, jnp.zeros((), x.dtype))
    return state, greedy_direction(state, x)


def latencies(bench: Bench, ns) -> list[dict]:
    rows = []
    box = shapes.Box()
    step = jax.jit(_step, donate_argnums=0)
    for n in ns:
        bench.progress(f"greedy step and global re-plan at n={n}")
        state = box_state(n)
        xs = jnp.asarray(box.sample_surface(64, 99) + 1e-3)
        lo, co, _ = compile_seconds(step, state, xs[0])
        state, _ = step(state, xs[0])  # warm-up (jit's own cache)
        samples = []
        for i in range(30):
            t0 = time.perf_counter()
            state, d = jax.block_until_ready(step(state, xs[1 + i]))
            samples.append(time.perf_counter() - t0)
        t_step = Timing.of(samples)
        holder = {"s": state}
        plan_times, mesh_times = [], []
        bounds = box.bounds(margin=0.12)
        x0 = np.asarray(xs[0])
        for _ in range(3):
            t0 = time.perf_counter()
            mesh = gp.extract_mesh(holder["s"], bounds, 32)
            t1 = time.perf_counter()
            plan = global_path(holder["s"], x0, mesh)
            t2 = time.perf_counter()
            mesh_times.append(t1 - t0)
            plan_times.append(t2 - t0)
        rows.append(
            {
                "n": n,
                "capacity": state.capacity,
                "greedy step": fmt_seconds(t_step.median),
                "greedy_step_s": t_step.median,
                "step compile": fmt_seconds(lo + co),
                "global re-plan": fmt_seconds(float(np.median(plan_times[1:]))),
                "global_replan_s": float(np.median(plan_times[1:])),
                "  of which mesh": fmt_seconds(float(np.median(mesh_times[1:]))),
                "path vertices": len(plan.vertices),
                "mesh vertices": len(mesh.vertices),
            }
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--skip-compare", action="store_true")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "exploration.json")
    ap.add_argument("--budget", type=float, default=None, help="travel per run (m)")
    ap.add_argument("--seeds", type=int, default=None, help="number of seeds")
    ap.add_argument("--shapes", default=None, help="comma-separated subset of box,bowl")
    ap.add_argument("--skip-latency", action="store_true")
    args = ap.parse_args(argv)
    bench = Bench("exploration", quick=args.quick)
    ns = () if args.skip_latency else ((500,) if args.quick else (500, 2000, 5000))
    lat = latencies(bench, ns)
    print_table(
        lat,
        [
            "n",
            "capacity",
            "greedy step",
            "step compile",
            "global re-plan",
            "  of which mesh",
            "mesh vertices",
            "path vertices",
        ],
        title="Strategy latency (median; compile separate)",
    )
    at2000 = [r for r in lat if r["n"] == 2000]
    if at2000:
        r = at2000[0]
        print(
            f"targets at n=2000: greedy step {fmt_seconds(r['greedy_step_s'])} "
            f"({'PASS' if r['greedy_step_s'] < 0.01 else 'MISS'} < 10 ms), global re-plan "
            f"{fmt_seconds(r['global_replan_s'])} "
            f"({'PASS' if r['global_replan_s'] < 1.0 else 'MISS'} < 1 s)",
            flush=True,
        )
    payload = {"latency": lat}
    if not args.skip_compare:
        budget = args.budget or (2.0 if args.quick else 8.0)
        seeds = tuple(range(args.seeds or (2 if args.quick else 5)))
        objects = [("box", shapes.Box())] + ([] if args.quick else [("bowl", shapes.Bowl())])
        if args.shapes:
            pick = {"box": shapes.Box, "bowl": shapes.Bowl}
            objects = [(k, pick[k]()) for k in args.shapes.split(",")]
        travels = [t for t in (0.5, 1.0, 2.0, 4.0, 8.0) if t <= budget]
        payload["comparison"] = {}
        for tag, shape in objects:
            bench.progress(f"strategy comparison on the {tag}: {budget} m, seeds {seeds}")
            res = experiments.compare(
                shape,
                budget=budget,
                seeds=seeds,
                progress=False,
                checkpoint=0.25 if args.quick else 0.5,
            )
            rows = experiments.summary_table(res, travels)
            print(f"\n{tag}: median [min, max] over {len(seeds)} seeds", flush=True)
            print(experiments.format_table(rows), flush=True)
            info = experiments.write_outputs(res, HERE / "results" / "exploration", shape, tag)
            reach = info["summary"]["travel_to_5pct_hausdorff_m"]
            size = shape.characteristic_size
            print(f"travel to a Hausdorff error of 5 % of the size ({0.05 * size:.3f} m):")
            for strat, v in reach.items():
                vs = ", ".join("never" if not math.isfinite(x) else f"{x:.2f}" for x in v)
                print(f"  {strat:>14}: {vs}", flush=True)
            payload["comparison"][tag] = info["summary"]
            bench.check_load(tag)
    bench.finish(payload, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
