"""Mesh SDF benchmark: the grid path of ``shapes.Mesh`` against its exact all-faces SDF.

For each YCB benchmark object (``shapes.ycb(name)``, x2.5): the build of the acceleration index
(cold, into an empty cache folder, then read back from it), the compile time and the median
steady-state time of ``sdf_batch`` (grid path) and ``sdf_exact_batch`` (all F faces) on the same
points, both dtypes, the speed-up (target >= 10x: PASS/MISS) and the accuracy: the largest
difference within the band (exact to rounding is expected) and beyond it (the documented bound:
within about one cell inside the grid box, an upper bound outside). Optionally (``--sim``) the
time of one ``sim.ideal.ray_cast`` (a jitted sphere trace) on the grid path and the exact path,
and (``--memory``) the peak resident memory of a child process that compiles and runs the
simulator's jitted functions (``ray_cast``, ``project_to_surface``, ``greedy_run``) on the four
objects, for this code and, with ``--baseline-src DIR``, for another checkout (e.g. the commit
before shapes became pytrees, whose programs embedded the tables as constants).

Run::

    python benchmarks/mesh_sdf.py                       # 4 objects, 4096 points, both dtypes
    python benchmarks/mesh_sdf.py --objects 013_apple --n 1024 --repeats 3
    python benchmarks/mesh_sdf.py --sim --memory --baseline-src /path/to/old/checkout

Results: ``benchmarks/results/mesh_sdf.json`` (with the machine and its load average).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import Bench, Timing, print_table  # noqa: E402

from jaxgpis import shapes  # noqa: E402
from jaxgpis.sim import ideal  # noqa: E402

HERE = Path(__file__).resolve().parent
TARGET = 10.0

# the child of --memory: public API only, so that it runs on older checkouts too
_MEMORY_CHILD = r"""
import json, os, resource, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from jaxgpis import shapes
from jaxgpis.sim import ideal
out = {"objects": {}}
for name in sys.argv[1].split(","):
    t0 = time.perf_counter()
    mesh = shapes.ycb(name)
    t1 = time.perf_counter()
    hit = ideal.ray_cast(mesh, (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0))
    run = ideal.greedy_run(mesh, budget=0.05, capacity=256, max_steps=16)
    jax.block_until_ready(run)
    t2 = time.perf_counter()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["objects"][name] = {"build_s": t1 - t0, "sim_s": t2 - t1, "max_rss_mb": rss,
                            "ray_hit": bool(hit[0])}
out["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print("RESULT " + json.dumps(out))
"""


def query_points(mesh: shapes.Mesh, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n // 2`` points within the band (surface samples moved along random directions by up to
    ``band``) and ``n - n // 2`` uniform in the bounds + 0.1 m."""
    rng = np.random.default_rng(seed)
    m = n // 2
    S = mesh.sample_surface(m, seed)
    u = rng.normal(size=(m, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    near = S + u * rng.uniform(0, mesh.band, (m, 1))
    far = rng.uniform(*mesh.bounds(0.1), size=(n - m, 3))
    return near, far


def first_call(fn, X) -> tuple[np.ndarray, float]:
    """The result and the time of the first call (compilation included)."""
    t0 = time.perf_counter()
    out = np.asarray(jax.block_until_ready(fn(X)))
    return out, time.perf_counter() - t0


def interleaved(fns, X, repeats: int) -> list[Timing]:
    """Median timings of several functions on X, called in turn (A B A B ...) so that a
    changing machine load affects each alike; one untimed warm-up round."""
    samples: list[list[float]] = [[] for _ in fns]
    for r in range(repeats + 1):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(X))
            if r:
                samples[k].append(time.perf_counter() - t0)
    return [Timing.of(s) for s in samples]


def bench_object(name: str, args, bench: Bench) -> dict:
    with tempfile.TemporaryDirectory() as cache:
        os.environ["JAXGPIS_CACHE_DIR"] = cache  # a cold build, then a read back
        t0 = time.perf_counter()
        mesh = shapes.ycb(name)
        t_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        again = shapes.Mesh(mesh.vertices, mesh.faces)
        t_hit = time.perf_counter() - t0
        assert again.grid_stats["cache"] == "hit"
    os.environ.pop("JAXGPIS_CACHE_DIR")
    st = mesh.grid_stats
    bench.progress(
        f"{name}: F={len(mesh.faces)}, build {t_build:.1f} s (cache read {t_hit:.2f} s), "
        f"window K={mesh.n_candidates}, depth {st['depth']}, {st['n_nodes']} nodes"
    )
    near, far = query_points(mesh, args.n, seed=0)
    X = np.concatenate([near, far])
    res: dict = {
        "faces": len(mesh.faces),
        "band": mesh.band,
        "cell": mesh.cell,
        "window": mesh.n_candidates,
        "build_s": t_build,
        "cache_read_s": t_hit,
        "grid": {k: st[k] for k in st if k != "levels"},
        "pytree_leaves_mb": sum(x.nbytes for x in jax.tree.leaves(mesh)) / 1e6,
        "dtypes": {},
    }
    for dt in args.dtypes:
        Xd = jnp.asarray(X.astype(dt))
        g, g_first = first_call(mesh.sdf_batch, Xd)
        _, e_first = first_call(mesh.sdf_exact_batch, Xd)
        g_t, e_t = interleaved([mesh.sdf_batch, mesh.sdf_exact_batch], Xd, args.repeats)
        ref = np.asarray(mesh.sdf_exact_batch(jnp.asarray(X)))  # float64 reference
        err = np.abs(g.astype(np.float64) - ref)
        in_band = np.abs(ref) < mesh.band
        lo, hi = mesh.grid_box
        inside = np.all(
            (np.asarray(mesh.to_body(X)) >= lo) & (np.asarray(mesh.to_body(X)) <= hi), 1
        )
        speedup = e_t.median / g_t.median
        bench.progress(
            f"  {dt}: grid {g_t.median * 1e3:.1f} ms (first call {g_first:.1f} s), exact "
            f"{e_t.median * 1e3:.0f} ms (first {e_first:.1f} s): {speedup:.1f}x "
            f"{'PASS' if speedup >= TARGET else 'MISS'}; max error in band {err[in_band].max():.2e}"
        )
        res["dtypes"][dt] = {
            "points": len(X),
            "points_in_band": int(in_band.sum()),
            "grid_s": g_t,
            "exact_s": e_t,
            "grid_first_call_s": g_first,
            "exact_first_call_s": e_first,
            "speedup": speedup,
            "pass": bool(speedup >= TARGET),
            "max_err_in_band": float(err[in_band].max()),
            "max_err_off_band_in_grid": float(err[~in_band & inside].max(initial=0)),
            "off_band_err_over_cell": float(err[~in_band & inside].max(initial=0) / mesh.cell),
            "sign_agrees_off_band": bool(np.all(np.sign(g[~in_band]) == np.sign(ref[~in_band]))),
            "upper_bound_outside_grid": bool(np.all(g[~inside] >= ref[~inside] - 1e-6)),
        }
        bench.check_load(f"{name} {dt}")
    if args.sim:
        res["sim"] = bench_sim(mesh, near[:64], args, bench)
    return res


@jax.jit
def _project_all(mesh, P):
    """``ideal.project_to_surface`` of each point, one after another (``lax.map``): the
    single-point evaluations (sdf and gradient, 4 Newton steps) of the simulator's loops."""
    return jax.lax.map(lambda p: ideal.project_to_surface(mesh, p), P)


def bench_sim(mesh: shapes.Mesh, P: np.ndarray, args, bench: Bench) -> dict:
    """Single-point use as in the simulator: projections onto the surface (jitted loop) and
    ``ray_cast`` calls (host loop), on the grid path and on the exact path of the same mesh."""
    exact = shapes.Mesh(mesh.vertices, mesh.faces, exact=True)
    o, d = (0.0, 0.0, 1.0), (0.0, 0.0, -1.0)
    Pj = jnp.asarray(P)
    out = {"points": len(P)}
    for label, fn in (
        ("project_to_surface", lambda m: _project_all(m, Pj)),
        ("ray_cast", lambda m: ideal.ray_cast(m, o, d)),
    ):
        row = {}
        for path, m in (("grid", mesh), ("exact", exact)):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(m))
            row[f"{path}_first_call_s"] = time.perf_counter() - t0
        pair = [lambda _, f=fn: f(mesh), lambda _, f=fn: f(exact)]
        g, e = interleaved(pair, None, args.repeats)
        row.update(grid_s=g, exact_s=e, speedup=e.median / g.median)
        per = len(P) if label == "project_to_surface" else 1
        bench.progress(
            f"  {label}: grid {g.median / per * 1e3:.3f} ms, exact {e.median / per * 1e3:.2f} ms "
            f"per {'point' if per > 1 else 'call'} ({row['speedup']:.0f}x)"
        )
        out[label] = row
    err = np.abs(np.asarray(_project_all(mesh, Pj)) - np.asarray(_project_all(exact, Pj))).max()
    out["project_max_difference"] = float(err)
    return out


def memory(args, bench: Bench) -> dict:
    """Peak RSS of a child process compiling the simulator's functions on the objects."""
    out = {}
    srcs = [("this", str(HERE.parent))]
    if args.baseline_src:
        srcs.append(("baseline", str(Path(args.baseline_src).resolve())))
    for label, src in srcs:
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, PYTHONPATH=src, JAXGPIS_CACHE_DIR=cache)
            bench.progress(f"memory: child process on {label} ({src}) ...")
            t0 = time.perf_counter()
            p = subprocess.run(
                [sys.executable, "-c", _MEMORY_CHILD, ",".join(args.objects)],
                env=env,
                capture_output=True,
                text=True,
                cwd=src,
            )
            line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
            if p.returncode or not line:
                out[label] = {"src": src, "error": p.stderr[-2000:]}
                bench.progress(f"  failed: {p.stderr[-500:]}")
                continue
            out[label] = {"src": src, "wall_s": time.perf_counter() - t0, **json.loads(line[0][7:])}
            bench.progress(f"  peak RSS {out[label]['max_rss_mb']:.0f} MB")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", nargs="+", default=list(shapes.YCB_BENCHMARK))
    ap.add_argument("--n", type=int, default=4096, help="query points (half within the band)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    ap.add_argument("--sim", action="store_true", help="also single-point use, grid vs exact")
    ap.add_argument("--memory", action="store_true", help="peak RSS of the sim's programs")
    ap.add_argument("--baseline-src", help="another checkout for --memory (its repo root)")
    ap.add_argument("--out", default=str(HERE / "results" / "mesh_sdf.json"))
    args = ap.parse_args(argv)
    commit = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=HERE, capture_output=True, text=True
    ).stdout.strip()
    bench = Bench("mesh_sdf", commit=commit, **{k: v for k, v in vars(args).items() if k != "out"})
    results = {"objects": {}, "target_speedup": TARGET}
    for name in args.objects:
        results["objects"][name] = bench_object(name, args, bench)
    if args.memory:
        results["memory"] = memory(args, bench)
    rows = []
    for name, r in results["objects"].items():
        for dt, d in r["dtypes"].items():
            rows.append({
                "object": name, "dtype": dt, "K": r["window"], "build s": r["build_s"],
                "grid ms": d["grid_s"].median * 1e3, "exact ms": d["exact_s"].median * 1e3,
                "speed-up": d["speedup"], "10x": "PASS" if d["pass"] else "MISS",
                "err band": d["max_err_in_band"], "err off/cell": d["off_band_err_over_cell"],
            })  # fmt: skip
    print_table(rows, list(rows[0]), title="mesh SDF: grid path vs exact (median)")
    results["all_pass"] = all(r["10x"] == "PASS" for r in rows)
    path = bench.finish(results, args.out)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
