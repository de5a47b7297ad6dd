"""Where a learned shape is wrong: the regions behind a run's Hausdorff error, and whether the
probe ever touched them.

For each (object, seed) it runs the recommended configuration of ``kinematic.explore`` (or
``--strategy``/``--model``) in the idealised simulator, meshes the final model on the
benchmark's metric grid (``benchmarks/shapes.py``: 40 cells, 4,000 true-surface samples) and
splits the error in its two directions:

* **missing**: true-surface samples farther than ``--tolerance`` (a fraction of the object's
  diagonal, 5 % by default: the shape issue's target) from the learned mesh's vertices: parts
  of the object the model does not have;
* **spurious**: learned-mesh vertices farther than that from the true surface (the true SDF):
  surface the model has where the object is not.

Each region is reported as its count and bounding box, with the worst point; and next to it
what the probe did there: contacts within the tolerance of the missing samples, and the
vertex of the final mesh with the highest GP variance (what a variance-driven planner aims
at). The shape issue's example: the potted meat can, whose error sits on its lid.

The runs are those of ``benchmarks/shapes.py``: same settings, and like it this script leaves
OpenBLAS's thread count at its default. A run is chaotic: with ``OPENBLAS_NUM_THREADS=1`` the
host-side NumPy/SciPy work rounds differently and the run takes another path (the meat can's
seed 3 at 8 m: ``results/shape_errors.json`` against ``results/shape_errors_blas1.json``).

Writes ``benchmarks/results/shape_errors.json`` (``--out``).

    python benchmarks/shape_errors.py [--objects 010_potted_meat_can] [--seeds 3 4] [--budget 8]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # as benchmarks/shapes.py

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import Bench  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import shapes as shapes_benchmark  # noqa: E402

from jaxgpis import experiments, gpis, surface  # noqa: E402
from jaxgpis.sim import kinematic  # noqa: E402


def error_region(points: np.ndarray, dist: np.ndarray, tol: float) -> dict:
    """The points farther than ``tol`` (their distances ``dist`` to the other surface): how
    many, of how many, their bounding box (absent when none), the worst point and distance."""
    bad = dist > tol
    out = {"count": int(bad.sum()), "of": int(len(points)), "max_m": float(dist.max())}
    out["worst"] = np.round(points[int(np.argmax(dist))], 4).tolist()
    if bad.any():
        out["bbox"] = [
            np.round(points[bad].min(0), 4).tolist(),
            np.round(points[bad].max(0), 4).tolist(),
        ]
    return out


def diagnose(obj: str, seed: int, budget: float, strategy, model, tolerance: float) -> dict:
    shape = shapes_benchmark.make_object(obj)
    diag = float(shape.characteristic_size)
    tol = tolerance * diag
    res = kinematic.explore(
        shape,
        strategy,
        budget=budget,
        key=seed,
        start_direction=experiments.start_direction(seed),
        checkpoints=(budget,),
        mesh_resolution=40,
        hausdorff_samples=4000,
        **({"model": model} if model else {}),
    )
    st = res.state
    bounds = shape.bounds(margin=kinematic.ExploreConfig().margin)
    truth = np.asarray(shape.sample_surface(4000, seed), np.float64)
    mesh = surface.extract_mesh(st, bounds, 40, with_variance=False)
    if res.status == "no_contact" or mesh.is_empty:  # nothing learned to split
        return {"object": obj, "seed": seed, "status": res.status, "diagonal_m": diag}
    V = np.asarray(mesh.vertices, np.float64)
    d_missing, _ = cKDTree(V).query(truth)
    d_spurious = np.abs(np.asarray(shape.sdf_batch(jnp.asarray(V)), np.float64))
    n = int(st.n)
    X, y = np.asarray(st.X, np.float64)[:n], np.asarray(st.y)[:n]
    contacts = X[y == 0]
    missing = error_region(truth, d_missing, tol)
    bad = truth[d_missing > tol]
    if len(bad):
        near, _ = cKDTree(contacts).query(bad)
        missing["contacts_within_tolerance"] = int((cKDTree(bad).query(contacts)[0] <= tol).sum())
        missing["nearest_contact_m"] = {
            "median": float(np.median(near)),
            "min": float(near.min()),
        }
    var = np.asarray(jax.jit(jax.vmap(gpis.variance, in_axes=(None, 0)))(st, jnp.asarray(V)))
    i = int(np.argmax(var))
    return {
        "object": obj,
        "seed": seed,
        "status": res.status,
        "diagonal_m": diag,
        "travel_m": float(res.travel[-1]),
        "hausdorff_pct": 100 * float(res.hausdorff[-1]) / diag,
        "contacts": int(len(contacts)),
        "tolerance_m": tol,
        "missing": missing,
        "spurious": error_region(V, d_spurious, tol),
        "highest_variance_vertex": {
            "at": np.round(V[i], 4).tolist(),
            "variance": float(var[i]),
            "median_vertex_variance": float(np.median(var)),
        },
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", nargs="+", default=["010_potted_meat_can"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[3, 4])
    ap.add_argument("--budget", type=float, default=8.0)
    ap.add_argument("--strategy", default=None, help="default: the recommended configuration")
    ap.add_argument("--model", default=None)
    ap.add_argument("--tolerance", type=float, default=0.05, help="fraction of the diagonal")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "shape_errors.json"))
    args = ap.parse_args(argv)
    bench = Bench(
        "shape_errors",
        objects=args.objects,
        seeds=args.seeds,
        budget=args.budget,
        strategy=args.strategy or kinematic.RECOMMENDED_STRATEGY,
        model=args.model or (None if args.strategy else kinematic.RECOMMENDED_MODEL),
        tolerance=args.tolerance,
        mesh_resolution=40,
        hausdorff_samples=4000,
    )
    runs = []
    for obj in args.objects:
        for seed in args.seeds:
            r = diagnose(obj, seed, args.budget, args.strategy, args.model, args.tolerance)
            runs.append(r)
            bench.progress(
                f"{obj} seed {seed}: H {r['hausdorff_pct']:.1f} %, missing "
                f"{r['missing']['count']}/{r['missing']['of']} in {r['missing'].get('bbox')}, "
                f"spurious {r['spurious']['count']}/{r['spurious']['of']} in "
                f"{r['spurious'].get('bbox')}"
            )
    bench.finish({"runs": runs}, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
