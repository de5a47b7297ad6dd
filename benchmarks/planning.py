"""Planning latency: one global re-plan (mesh + graph + Dijkstra) and the mesh with vertex variance.

Run from the repository root::

    .venv/bin/python benchmarks/planning.py             # full run (~10 min on 2 loaded cores)
    .venv/bin/python benchmarks/planning.py --quick     # re-plans only, fewer repeats
    .venv/bin/python benchmarks/planning.py --skip-loop # without the closed-loop comparison

What it measures (float64 states, JAX x64 on, ``OPENBLAS_NUM_THREADS=1``):

* **re-plan at n = 2000** on the paper's box (the ``exploration.py`` latency state: 1,900 surface
  contacts and 100 free points on a 0.5 m sphere), bounds = the box's plus 0.12 m, planning
  meshes of 32 cells (the default ``plan_resolution``) and 64 cells. ``paper``: what the global
  policy did before: ``extract_mesh`` (float64, exact vertex variance) and ``global_path`` with
  Simpson's rule (a variance evaluation at every edge midpoint). ``fast``: what it does now:
  ``surface.planning_mesh`` (float32 evaluation) and edge weights from the vertex values alone.
  Targets: 0.3 s (32 cells) and 1 s (64 cells).
* **plan quality** of each fast re-plan against the paper's: both paths' warped length
  ``int 1/V ds`` with the exact float64 variance along the polylines (64 samples per segment),
  the exact variance at both targets and the distance between them.
* **extract_mesh with vertex variance at n = 5000**, resolution 64, on the update-latency
  benchmark's sphere (radius 0.25, bounds [-0.4, 0.4]^3): exact (the default), low-rank
  (``variance_tol=2e-7``, float64 geometry) and the planner's settings; the variance error of
  each against the exact one. Target: 1.5 s.
* **closed loop** (not with ``--skip-loop``): ``explore(Box(), GlobalPolicy())`` with the paper's
  planner and the fast one, 1 m, seed 0 (the global path does not depend on the seed): U and
  Hausdorff at 0.5 and 1 m, and the largest distance between the two runs' sample positions.

Each timing: the first call apart (it compiles the jitted kernels), then the median of the
repeats, wall-clock and process CPU time (the CPU time is what a loaded shared machine inflates
least). The load average is sampled and stored; on this 2-core machine, shared by other jobs,
wall times above the CPU times mean the run waited for a core. Writes
``benchmarks/results/planning.json``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import contextlib  # noqa: E402
import functools  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _common import Bench, fmt_seconds, print_table  # noqa: E402

import jaxgpis as gp  # noqa: E402
from jaxgpis import shapes, surface  # noqa: E402
from jaxgpis.gpis import blocks  # noqa: E402
from jaxgpis.sim import kinematic  # noqa: E402
from jaxgpis.strategies import global_path, policies  # noqa: E402

HERE = Path(__file__).resolve().parent
TARGETS = {"replan32_s": 0.3, "replan64_s": 1.0, "mesh5000_variance_s": 1.5}
SPHERE_R = 0.25
SPHERE_BOUNDS = np.array([[-0.4] * 3, [0.4] * 3])


def box_state(n: int, seed: int = 0) -> gp.GPISState:
    """``exploration.py``'s latency state: box contacts plus 5 % free points, with headroom."""
    box = shapes.Box()
    k_free = max(n // 20, 1)
    P = box.sample_surface(n - k_free, seed)
    F = np.random.default_rng(seed).normal(size=(k_free, 3))
    F = 0.5 * F / np.linalg.norm(F, axis=1, keepdims=True)
    X = np.vstack([P, F])
    y = np.r_[np.zeros(len(P)), np.ones(k_free)]
    return gp.fit(gp.GPISParams(), X, y, capacity=gp.default_capacity(n + 64))


def sphere_state(n: int) -> gp.GPISState:
    """``update_latency.py``'s mesh state: n contacts on a sphere of radius 0.25."""
    P = np.random.default_rng(n).normal(size=(n, 3))
    P = SPHERE_R * P / np.linalg.norm(P, axis=1, keepdims=True)
    return gp.fit(gp.GPISParams(), P, np.zeros(n), capacity=gp.default_capacity(n + 64))


def timed(fn, repeats: int) -> tuple[dict, object]:
    """First call apart, then the median wall/CPU time of ``repeats`` calls."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    first = time.perf_counter() - t0
    first_cpu = time.process_time() - c0
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    info = {
        "first_call_s": first,
        "first_call_cpu_s": first_cpu,
        "median_s": statistics.median(wall),
        "median_cpu_s": statistics.median(cpu),
        "samples_s": wall,
        "samples_cpu_s": cpu,
        "repeats": repeats,
    }
    return info, out


def warped_length(state: gp.GPISState, points: np.ndarray, per_segment: int = 64) -> float:
    """``int 1/V ds`` along a polyline with the exact float64 variance (midpoint rule)."""
    P = np.asarray(points, np.float64)
    if len(P) < 2:
        return 0.0
    u = (np.arange(per_segment) + 0.5) / per_segment
    seg = P[:-1, None] + (P[1:] - P[:-1])[:, None] * u[None, :, None]  # (S, k, 3)
    V = surface.evaluate_variance(surface.compact(state), seg.reshape(-1, 3))
    lengths = np.linalg.norm(np.diff(P, axis=0), axis=1)
    return float(np.sum(lengths * np.mean(1.0 / V.reshape(len(lengths), -1), axis=1)))


def paper_replan(state, x0, bounds, res):
    mesh = surface.extract_mesh(state, bounds, res)
    return mesh, global_path(state, x0, mesh, midpoints=True)


def fast_replan(state, x0, bounds, res):
    mesh = surface.planning_mesh(state, bounds, res)
    return mesh, global_path(state, x0, mesh)


def replans(bench: Bench, repeats: int) -> list[dict]:
    n = 2000
    state = box_state(n)
    box = shapes.Box()
    bounds = box.bounds(margin=0.12)
    x0 = box.sample_surface(1, 99)[0]
    rows = []
    for res in (32, 64):
        row: dict = {"n": n, "resolution": res, "capacity": state.capacity}
        plans = {}
        for name, fn in (("paper", paper_replan), ("fast", fast_replan)):
            bench.progress(f"re-plan n={n} res={res}: {name}")
            t, (mesh, plan) = timed(functools.partial(fn, state, x0, bounds, res), repeats)
            # the mesh part alone (same settings)
            mesh_fn = (
                functools.partial(surface.extract_mesh, state, bounds, res)
                if name == "paper"
                else functools.partial(surface.planning_mesh, state, bounds, res)
            )
            tm, _ = timed(mesh_fn, max(1, repeats // 2))
            plans[name] = (mesh, plan)
            row[name] = {
                "timing": t,
                "mesh_timing": tm,
                "vertices": len(mesh.vertices),
                "path_vertices": len(plan.vertices),
                "path_length_m": plan.length,
            }
            bench.check_load(f"replan {name} {res}")
        (pm, pp), (fm, fp) = plans["paper"], plans["fast"]
        exact_v = surface.evaluate_variance(
            surface.compact(state), np.stack([pp.points[-1], fp.points[-1]])
        )
        row["quality"] = {
            "warped_length_paper": warped_length(state, pp.points),
            "warped_length_fast": warped_length(state, fp.points),
            "target_variance_paper": float(exact_v[0]),
            "target_variance_fast": float(exact_v[1]),
            "target_distance_m": float(np.linalg.norm(pp.points[-1] - fp.points[-1])),
            "same_vertex_count": len(pm.vertices) == len(fm.vertices),
            "vertex_variance_max_abs_error": float(
                np.abs(
                    fm.variance - surface.evaluate_variance(surface.compact(state), fm.vertices)
                ).max()
            ),
        }
        q = row["quality"]
        q["warped_length_ratio"] = q["warped_length_fast"] / q["warped_length_paper"]
        q["target_variance_ratio"] = q["target_variance_fast"] / q["target_variance_paper"]
        row["speedup"] = row["paper"]["timing"]["median_s"] / row["fast"]["timing"]["median_s"]
        row["speedup_cpu"] = (
            row["paper"]["timing"]["median_cpu_s"] / row["fast"]["timing"]["median_cpu_s"]
        )
        rows.append(row)
    return rows


def mesh5000(bench: Bench, repeats: int) -> dict:
    n = 5000
    state = sphere_state(n)
    out: dict = {"n": n, "resolution": 64, "capacity": state.capacity, "bounds": SPHERE_BOUNDS}
    configs = {
        "exact": {},
        "lowrank": {"variance_tol": 2e-7},
        "planning": {"dtype": np.float32, "variance_tol": surface.PLAN_VARIANCE_TOL},
        "geometry_only": {"with_variance": False},
    }
    ref = None
    for name, kw in configs.items():
        bench.progress(f"extract_mesh n={n} res=64: {name}")
        reps = 1 if name == "exact" else repeats
        t, mesh = timed(
            functools.partial(surface.extract_mesh, state, SPHERE_BOUNDS, 64, **kw), reps
        )
        entry = {"settings": kw, "timing": t, "vertices": len(mesh.vertices)}
        if name == "exact":
            ref = mesh
        elif mesh.variance is not None:
            # against the exact variance at this mesh's own vertices
            exact = surface.evaluate_variance(surface.compact(state), mesh.vertices)
            err = np.abs(mesh.variance - exact)
            entry["variance_max_abs_error"] = float(err.max())
            entry["variance_max_rel_error"] = float((err / exact).max())
            entry["variance_range"] = [float(exact.min()), float(exact.max())]
        if name == "lowrank":
            _, info = blocks.variance_lowrank(surface.compact(state), mesh.vertices, 2e-7)
            entry["lowrank"] = info._asdict()
        out[name] = entry
        bench.check_load(f"mesh5000 {name}")
    out["reference_vertices"] = len(ref.vertices)
    return out


@contextlib.contextmanager
def paper_planner():
    """The global policy with the planner it had before: exact float64 mesh, Simpson weights.

    Swaps the two public names the policies call (restored on exit).
    """
    saved = (surface.planning_mesh, policies.global_path)
    surface.planning_mesh = lambda state, bounds, res=32: surface.extract_mesh(state, bounds, res)
    policies.global_path = functools.partial(global_path, midpoints=True)
    try:
        yield
    finally:
        surface.planning_mesh, policies.global_path = saved


def closed_loop(bench: Bench, seeds=(0,), budget: float = 1.0) -> list[dict]:
    """The global strategy's path does not depend on the seed (it only draws metric samples)."""
    rows = []
    for seed in seeds:
        paths = {}
        for name in ("paper", "fast"):
            bench.progress(f"closed loop: global on the box, {budget} m, seed {seed}, {name}")
            ctx = paper_planner() if name == "paper" else contextlib.nullcontext()
            with ctx:
                r = kinematic.explore(
                    shapes.Box(),
                    policies.GlobalPolicy(),
                    budget=budget,
                    key=seed,
                    checkpoints=(0.5, 1.0),
                )
            rows.append(
                {
                    "seed": seed,
                    "planner": name,
                    "travel": r.travel,
                    "uncertainty": r.uncertainty,
                    "hausdorff_m": r.hausdorff,
                    "n_points": r.n_points,
                    "seconds": r.seconds,
                    "status": r.status,
                    "samples": len(r.path),
                }
            )
            paths[name] = np.asarray(r.path)
            bench.check_load(f"loop {name} {seed}")
        a, b = paths["paper"], paths["fast"]
        k = min(len(a), len(b))
        rows[-1]["path_max_deviation_from_paper_m"] = float(
            np.linalg.norm(a[:k] - b[:k], axis=1).max()
        )
    return rows


def verdict(value: float, target: float) -> str:
    return "PASS" if value <= target else "MISS"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="re-plans only, 2 repeats")
    ap.add_argument("--skip-loop", action="store_true", help="no closed-loop comparison")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--out", type=Path, default=HERE / "results" / "planning.json")
    args = ap.parse_args(argv)
    repeats = args.repeats or (2 if args.quick else 5)
    bench = Bench("planning", quick=args.quick, repeats=repeats, targets=TARGETS)
    results: dict = {"replan": replans(bench, repeats)}
    rows = []
    for r in results["replan"]:
        for name in ("paper", "fast"):
            t = r[name]["timing"]
            rows.append(
                {
                    "res": r["resolution"],
                    "planner": name,
                    "re-plan": fmt_seconds(t["median_s"]),
                    "cpu": fmt_seconds(t["median_cpu_s"]),
                    "of which mesh": fmt_seconds(r[name]["mesh_timing"]["median_s"]),
                    "first call": fmt_seconds(t["first_call_s"]),
                    "vertices": r[name]["vertices"],
                }
            )
    print_table(rows, list(rows[0]), "Global re-plan at n = 2000 (box), median wall / CPU")
    qrows = [
        {
            "res": r["resolution"],
            "warped length fast/paper": f"{r['quality']['warped_length_ratio']:.4f}",
            "target V fast/paper": f"{r['quality']['target_variance_ratio']:.4f}",
            "target distance": f"{r['quality']['target_distance_m']:.3f} m",
            "vertex V error": f"{r['quality']['vertex_variance_max_abs_error']:.1e}",
        }
        for r in results["replan"]
    ]
    print_table(qrows, list(qrows[0]), "Plan quality (exact float64 variance along both paths)")
    if not args.quick:
        results["mesh5000"] = mesh5000(bench, max(2, repeats // 2))
        m = results["mesh5000"]
        mrows = [
            {
                "settings": k,
                "median": fmt_seconds(m[k]["timing"]["median_s"]),
                "cpu": fmt_seconds(m[k]["timing"]["median_cpu_s"]),
                "first call": fmt_seconds(m[k]["timing"]["first_call_s"]),
                "vertices": m[k]["vertices"],
                "max |dV|": m[k].get("variance_max_abs_error"),
                "max |dV|/V": m[k].get("variance_max_rel_error"),
            }
            for k in ("exact", "lowrank", "planning", "geometry_only")
        ]
        print_table(mrows, list(mrows[0]), "extract_mesh at n = 5000, resolution 64 (sphere)")
    if not (args.quick or args.skip_loop):
        results["closed_loop"] = closed_loop(bench)
        lrows = [
            {
                "seed": r["seed"],
                "planner": r["planner"],
                "U 0.5 m": float(r["uncertainty"][1]),
                "U 1 m": float(r["uncertainty"][-1]),
                "Hausdorff 1 m": float(r["hausdorff_m"][-1]),
                "samples": r["samples"],
                "path deviation": r.get("path_max_deviation_from_paper_m"),
                "seconds": round(r["seconds"], 1),
            }
            for r in results["closed_loop"]
        ]
        print_table(lrows, list(lrows[0]), "Closed loop: global strategy on the box")
    checks = {
        "replan32_s": results["replan"][0]["fast"]["timing"]["median_s"],
        "replan64_s": results["replan"][1]["fast"]["timing"]["median_s"],
    }
    if "mesh5000" in results:
        checks["mesh5000_variance_s"] = results["mesh5000"]["lowrank"]["timing"]["median_s"]
    # the same targets in process CPU time (what a loaded machine inflates least; the solves
    # and block evaluations run on 2 threads, so an idle 2-core machine's wall time is lower)
    cpu = {
        "replan32_s": results["replan"][0]["fast"]["timing"]["median_cpu_s"],
        "replan64_s": results["replan"][1]["fast"]["timing"]["median_cpu_s"],
    }
    if "mesh5000" in results:
        cpu["mesh5000_variance_s"] = results["mesh5000"]["lowrank"]["timing"]["median_cpu_s"]
    results["targets"] = {
        k: {
            "value_s": v,
            "target_s": TARGETS[k],
            "verdict": verdict(v, TARGETS[k]),
            "cpu_s": cpu[k],
            "verdict_cpu": verdict(cpu[k], TARGETS[k]),
        }
        for k, v in checks.items()
    }
    la = bench.check_load("targets")
    for k, v in results["targets"].items():
        print(
            f"{k}: {fmt_seconds(v['value_s'])} wall {v['verdict']}, {fmt_seconds(v['cpu_s'])} "
            f"CPU {v['verdict_cpu']} (target {v['target_s']} s; load average {la[0]})"
        )
    bench.finish(results, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
