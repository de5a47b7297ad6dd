"""Surface normals as observations: update latency and the gain in exploration.

Run from the repository root::

    .venv/bin/python benchmarks/normals.py              # latency + box and bowl, 4 m (minutes)
    .venv/bin/python benchmarks/normals.py --quick      # latency at n = 500, 1000; box, 2 m

**Latency.** At ``n`` value observations (capacity :func:`jaxgpis.default_capacity`), the jitted,
state-donating update of one contact: a value (``add``, one row), a value plus a normal as zero
tangential derivatives (``add_normal``, 1 + 2 rows) and a value plus a full gradient
(``add_normal(magnitude=5)``, 1 + 3 rows); median over repeats, compile time apart. All three
are one triangular solve over the capacity (the block versions solve for 3-4 right-hand sides).

**Exploration.** ``explore(shape, strategy, budget, key=0)`` on the box and the bowl with
``normals="none"`` (the paper), ``"tangent"`` and ``"gradient"`` (magnitude 5): Hausdorff
distance, mean normal error (degrees, GP normal vs true normal at 4000 true-surface samples) and
the uncertainty measure against travel. The idealised sensor reads the true normal exactly.

Results: tables on stdout, JSON in ``benchmarks/results/normals.json``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see benchmarks/learning.py

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import Bench, compile_seconds, fmt_seconds, print_table, time_calls  # noqa: E402

import jaxgpis as gp  # noqa: E402
from jaxgpis.shapes import Bowl, Box  # noqa: E402
from jaxgpis.sim.kinematic import explore  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
NORMAL_MAGNITUDE = 5.0
MODES = ("none", "tangent", "gradient")


def _updates():
    zero = 0.0

    def value(s, x, n):
        return gp.add(s, x, zero)

    def tangent(s, x, n):
        return gp.add_normal(s, x, n, value=zero)

    def gradient(s, x, n):
        return gp.add_normal(s, x, n, magnitude=NORMAL_MAGNITUDE, value=zero)

    return {"value (1 row)": value, "tangent (3 rows)": tangent, "gradient (4 rows)": gradient}


def latency(bench: Bench, sizes, repeats: int) -> list[dict]:
    rows = []
    rng = np.random.default_rng(0)
    for n in sizes:
        P = rng.normal(size=(n, 3))
        P = 0.25 * P / np.linalg.norm(P, axis=1, keepdims=True)
        cap = gp.default_capacity(n + 4)
        base = gp.fit(gp.GPISParams(), P, np.zeros(n), capacity=cap)
        states = {"value (1 row)": base, "tangent (3 rows)": gp.enable_gradients(base)}
        states["gradient (4 rows)"] = states["tangent (3 rows)"]
        x = jnp.asarray([0.0, 0.0, 0.26])
        nrm = jnp.asarray([0.0, 0.0, 1.0])
        for name, fn in _updates().items():
            bench.check_load(f"n={n} {name}")
            jitted = jax.jit(fn, donate_argnums=0)
            s0 = states[name]
            setup = lambda s0=s0, x=x, nrm=nrm: (jax.tree.map(jnp.copy, s0), x, nrm)  # noqa: E731
            _, comp, _ = compile_seconds(jitted, s0, x, nrm)
            t = time_calls(jitted, repeats=repeats, warmup=2, setup=setup)
            out = jitted(*setup())
            assert int(out.status) == 0, (name, int(out.status))
            rows.append({"n": n, "capacity": cap, "update": name, "time": t, "compile_s": comp})
            bench.progress(f"n={n} cap={cap} {name}: {fmt_seconds(t.median)}")
        v = next(r for r in rows if r["n"] == n and r["update"].startswith("value"))
        for r in rows:
            if r["n"] == n:
                r["ratio"] = r["time"].median / v["time"].median
    return rows


def exploration(bench: Bench, shapes: dict, strategies, budget: float, modes=MODES) -> list[dict]:
    runs = []
    checkpoints = tuple(t for t in (0.5, 1.0, 2.0, 4.0, 8.0) if t < budget) + (budget,)
    for sname, shape in shapes.items():
        for strategy in strategies:
            for mode in modes:
                bench.check_load(f"{sname} {strategy} {mode}")
                r = explore(
                    shape,
                    strategy=strategy,
                    budget=budget,
                    key=jax.random.key(0),
                    progress=False,
                    checkpoints=checkpoints,
                    normals=mode,
                    normal_magnitude=NORMAL_MAGNITUDE,
                )
                runs.append(
                    {
                        "shape": sname,
                        "strategy": strategy,
                        "normals": mode,
                        "travel": r.travel,
                        "n_rows": r.n_points,
                        "hausdorff": r.hausdorff,
                        "chamfer": r.chamfer,
                        "normal_error_deg": r.normal_error,
                        "uncertainty": r.uncertainty,
                        "seconds": r.seconds,
                    }
                )
                bench.progress(
                    f"{sname} {strategy:>7} normals={mode:>8}: H={r.hausdorff[-1]:.3f} m "
                    f"normal err={r.normal_error[-1]:.1f} deg U={r.uncertainty[-1]:.3f} "
                    f"rows={r.n_points[-1]} ({r.seconds:.0f} s)"
                )
    return runs


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--budget", type=float, default=None)
    ap.add_argument("--no-latency", action="store_true")
    ap.add_argument("--no-explore", action="store_true")
    ap.add_argument("--shapes", default=None, help="comma-separated subset of box,bowl")
    ap.add_argument("--strategies", default=None, help="comma-separated, e.g. greedy,global")
    ap.add_argument("--modes", default=None, help="comma-separated subset of none,tangent,gradient")
    ap.add_argument("--out", default=str(RESULTS / "normals.json"))
    args = ap.parse_args(argv)
    budget = args.budget or (2.0 if args.quick else 4.0)
    bench = Bench("normals", quick=args.quick, budget=budget)
    out: dict = {}
    if not args.no_latency:
        sizes = (500, 1000) if args.quick else (500, 1000, 2000)
        rows = latency(bench, sizes, repeats=10 if args.quick else 20)
        print_table(
            [
                {
                    "n": r["n"],
                    "capacity": r["capacity"],
                    "update": r["update"],
                    "median": fmt_seconds(r["time"].median),
                    "vs value": f"{r['ratio']:.2f}x",
                    "compile": fmt_seconds(r["compile_s"]),
                }
                for r in rows
            ],
            ["n", "capacity", "update", "median", "vs value", "compile"],
            title="update latency of one contact, with and without its normal (float64)",
        )
        out["latency"] = rows
    if not args.no_explore:
        shapes = {"box": Box()} if args.quick else {"box": Box(), "bowl": Bowl()}
        if args.shapes:
            shapes = {k: {"box": Box, "bowl": Bowl}[k]() for k in args.shapes.split(",")}
        strategies = ("greedy",) if args.quick else ("greedy", "global")
        if args.strategies:
            strategies = tuple(args.strategies.split(","))
        modes = tuple(args.modes.split(",")) if args.modes else MODES
        runs = exploration(bench, shapes, strategies, budget, modes)
        table = []
        for r in runs:
            for i, t in enumerate(r["travel"]):
                if i == 0:
                    continue
                table.append(
                    {
                        "shape": r["shape"],
                        "strategy": r["strategy"],
                        "normals": r["normals"],
                        "travel": float(t),
                        "H (m)": float(r["hausdorff"][i]),
                        "normal err (deg)": float(r["normal_error_deg"][i]),
                        "U": float(r["uncertainty"][i]),
                        "rows": int(r["n_rows"][i]),
                    }
                )
        print_table(table, list(table[0]), title="exploration with and without normal rows")
        out["exploration"] = runs
    bench.finish(out, args.out)


if __name__ == "__main__":
    main()
