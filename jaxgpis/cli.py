"""Command line: ``jaxgpis demo`` (the main job), ``jaxgpis sphere`` (the GPIS-only example).

Also runnable as ``python -m jaxgpis.cli demo``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _log(msg: str) -> None:
    print(f"[jaxgpis] {msg}", flush=True)


def demo_sphere(out: Path, n: int = 400, resolution: int = 64, seed: int = 0) -> dict:
    """Fit a GPIS to points touched on a sphere; write the mesh and a picture coloured by variance.

    The "touches" are surface points on one hemisphere plus a few free-space points, so the
    picture shows low variance where the sphere was touched and high variance elsewhere.
    """
    import jax

    jax.config.update("jax_enable_x64", True)
    import jaxgpis as gp
    from jaxgpis.plot import plot_mesh

    rng = np.random.default_rng(seed)
    radius = 0.15
    P = rng.normal(size=(n, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    P = P[P[:, 0] + 0.3 * P[:, 2] > -0.2] * radius  # touched on one side only
    F = rng.normal(size=(60, 3))
    F = 0.3 * F / np.linalg.norm(F, axis=1, keepdims=True)  # free space around it
    X = np.vstack([P, F])
    y = np.r_[np.zeros(len(P)), np.ones(len(F))]
    _log(f"fitting a GPIS to {len(P)} contacts and {len(F)} free-space points (float64)")
    t = time.perf_counter()
    state = gp.fit(gp.GPISParams(), X, y)
    bounds = np.array([[-0.3] * 3, [0.3] * 3])
    mesh = gp.extract_mesh(state, bounds, resolution)
    U = gp.uncertainty_measure(state, mesh)
    elapsed = time.perf_counter() - t
    r = np.linalg.norm(mesh.vertices, axis=1)
    touched = mesh.vertices[:, 0] + 0.3 * mesh.vertices[:, 2] > -0.2 * radius
    out.mkdir(parents=True, exist_ok=True)
    gp.write_ply(out / "sphere_gpis.ply", mesh)
    gp.write_obj(out / "sphere_gpis.obj", mesh)
    plot_mesh(
        mesh,
        out / "sphere_gpis.png",
        title=f"GPIS of a touched sphere, U = {U:.4f}",
        points=P,
        azim=150,
    )
    summary = {
        "contacts": int(len(P)),
        "free_space_points": int(len(F)),
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "uncertainty_measure": U,
        "radius_error_touched_side_max": float(np.abs(r[touched] - radius).max()),
        "mean_variance_touched": float(mesh.variance[touched].mean()),
        "mean_variance_untouched": float(mesh.variance[~touched].mean()),
        "seconds": elapsed,
    }
    (out / "sphere_summary.json").write_text(json.dumps(summary, indent=2))
    _log(
        f"mesh: {summary['vertices']} vertices; U = {U:.4f}; "
        f"max radius error on the touched side {summary['radius_error_touched_side_max']:.4f} m"
    )
    _log(f"wrote {out}/sphere_gpis.ply, .obj, .png and sphere_summary.json")
    return summary


def explore_box(out: Path, budget: float = 4.0, seeds=(0,), strategies=None) -> dict:
    """The main job: explore the paper's 50 x 50 x 25 cm box with every strategy.

    Writes Fig. 3e/3f (uncertainty and Hausdorff against travel), each strategy's final mesh
    coloured by variance with its path, and the numbers (CSV per checkpoint, JSON summary).
    """
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxgpis import experiments, shapes
    from jaxgpis.sim.kinematic import STRATEGIES

    box = shapes.Box()
    strategies = strategies or STRATEGIES
    _log(f"exploring the box with {', '.join(strategies)}; budget {budget} m per run")
    t = time.perf_counter()
    results = experiments.compare(box, strategies, budget=budget, seeds=seeds, checkpoint=0.25)
    info = experiments.write_outputs(results, out, box, tag="box")
    print(
        experiments.format_table(
            experiments.summary_table(
                results, [t for t in (0.5, 1.0, 2.0, 4.0, 8.0) if t <= budget]
            )
        ),
        flush=True,
    )
    _log(f"finished in {time.perf_counter() - t:.0f} s; wrote:")
    for f in info["files"]:
        print(f"    {f}", flush=True)
    return info


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="jaxgpis", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("demo", help="the main job: explore the box with every strategy")
    d.add_argument("--out", type=Path, default=Path("out"))
    d.add_argument("--budget", type=float, default=4.0, help="travel per run (m)")
    d.add_argument("--seeds", type=int, default=1, help="number of seeds")
    d.add_argument("--strategies", nargs="*", default=None)
    s = sub.add_parser("sphere", help="fit a GPIS to touched points on a sphere, write its mesh")
    s.add_argument("--out", type=Path, default=Path("out"))
    s.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.cmd == "demo":
        explore_box(args.out, args.budget, tuple(range(args.seeds)), args.strategies)
    elif args.cmd == "sphere":
        demo_sphere(args.out, seed=args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
