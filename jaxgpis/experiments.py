"""Strategy comparisons (the paper's Fig. 3e/3f) shared by the CLI and the benchmarks."""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from jaxgpis.shapes import Shape
from jaxgpis.sim.kinematic import STRATEGIES, ExploreResult, explore

LABELS = {
    "greedy": "greedy (eq. 28)",
    "global": "global (eq. 29)",
    "random_probe": "random touch probing",
    "active_probe": "active touch probing",
    "greedy_global": "greedy + global re-targeting (ours)",
}


def start_direction(seed: int) -> tuple:
    """The seed's start direction: towards the object from a random azimuth, slightly downwards."""
    rng = np.random.default_rng(10_000 + seed)
    phi = rng.uniform(0, 2 * np.pi)
    return (-math.cos(phi), -math.sin(phi), -float(rng.uniform(0.1, 0.5)))


def compare(
    shape: Shape,
    strategies=STRATEGIES,
    budget: float = 4.0,
    seeds=(0,),
    progress: bool = True,
    **config,
) -> dict[tuple[str, int], ExploreResult]:
    """Run every strategy for every seed (same start direction per seed for all strategies)."""
    out = {}
    fixed_direction = config.pop("start_direction", None)
    for seed in seeds:
        for strat in strategies:
            if progress:
                print(
                    f"[jaxgpis] {type(shape).__name__}: {strat}, seed {seed}, budget {budget} m",
                    flush=True,
                )
            t = time.perf_counter()
            out[strat, seed] = explore(
                shape,
                strat,
                budget=budget,
                key=seed,
                start_direction=fixed_direction or start_direction(seed),
                progress=progress,
                **config,
            )
            if progress:
                r = out[strat, seed]
                dt = time.perf_counter() - t
                print(
                    f"[jaxgpis]   done in {dt:.1f} s: U={r.uncertainty[-1]:.4f}  "
                    f"Hausdorff={r.hausdorff[-1]:.4f} m  points={r.n_points[-1]}",
                    flush=True,
                )
    return out


def summary_table(results: dict, travels=(0.5, 1.0, 2.0, 4.0, 8.0)) -> list[dict]:
    """Median, min and max over seeds of U and Hausdorff at the given travel lengths."""
    rows = []
    strategies = sorted({s for s, _ in results}, key=lambda s: list(STRATEGIES).index(s))
    for strat in strategies:
        runs = [r for (s, _), r in results.items() if s == strat]
        for t in travels:
            u = np.array([r.at(t) for r in runs])
            h = np.array([r.at(t, "hausdorff") for r in runs])
            if np.all(np.isnan(u)):
                continue
            rows.append(
                {
                    "strategy": strat,
                    "travel": t,
                    "seeds": len(runs),
                    "U_median": float(np.nanmedian(u)),
                    "U_min": float(np.nanmin(u)),
                    "U_max": float(np.nanmax(u)),
                    "H_median": float(np.nanmedian(h)),
                    "H_min": float(np.nanmin(h)),
                    "H_max": float(np.nanmax(h)),
                }
            )
    return rows


def travel_to_reach(result: ExploreResult, threshold: float, field: str = "hausdorff") -> float:
    """The first checkpoint travel at which ``field`` drops to ``threshold`` (inf if never)."""
    v = np.asarray(getattr(result, field))
    k = np.flatnonzero(v <= threshold)
    return float(result.travel[k[0]]) if len(k) else math.inf


def write_outputs(results: dict, out: Path, shape: Shape, tag: str = "box") -> dict:
    """Fig. 3e/3f as pictures, the final meshes with their paths, and the numbers as CSV/JSON."""
    from jaxgpis.plot import plot_curves, plot_mesh

    out.mkdir(parents=True, exist_ok=True)
    strategies = sorted({s for s, _ in results}, key=lambda s: list(STRATEGIES).index(s))
    curves_u, curves_h = {}, {}
    for strat in strategies:
        runs = [r for (s, _), r in results.items() if s == strat]
        grid = np.linspace(0, min(r.travel[-1] for r in runs), 60)
        U = np.array([[r.at(t) for t in grid] for r in runs])
        H = np.array([[r.at(t, "hausdorff") for t in grid] for r in runs])
        lab = LABELS.get(strat, strat)
        if len(runs) > 1:
            curves_u[lab] = (grid, np.median(U, 0), U.min(0), U.max(0))
            curves_h[lab] = (grid, np.median(H, 0), H.min(0), H.max(0))
        else:
            curves_u[lab] = (grid, U[0])
            curves_h[lab] = (grid, H[0])
    files = [
        plot_curves(
            curves_u,
            out / f"{tag}_uncertainty.png",
            "travel length [m]",
            "uncertainty measure U (eq. 8)",
            f"{tag}: uncertainty (Fig. 3e)",
            logy=True,
        ),
        plot_curves(
            curves_h,
            out / f"{tag}_hausdorff.png",
            "travel length [m]",
            "Hausdorff distance [m]",
            f"{tag}: surface error (Fig. 3f)",
        ),
    ]
    seed0 = min(s for _, s in results)
    for strat in strategies:
        r = results[strat, seed0]
        if r.mesh is not None and not r.mesh.is_empty:
            paths = [r.path[r.in_contact]] if len(r.touches) == 0 else [r.touches]
            files.append(
                plot_mesh(
                    r.mesh,
                    out / f"{tag}_{strat}_mesh.png",
                    title=f"{LABELS.get(strat, strat)}: {r.travel[-1]:.1f} m",
                    paths=paths,
                )
            )
    rows = []
    for (strat, seed), r in results.items():
        for i in range(len(r.travel)):
            rows.append(
                {
                    "shape": tag,
                    "strategy": strat,
                    "seed": seed,
                    "travel": float(r.travel[i]),
                    "n_points": int(r.n_points[i]),
                    "uncertainty": float(r.uncertainty[i]),
                    "hausdorff": float(r.hausdorff[i]),
                    "chamfer": float(r.chamfer[i]),
                }
            )
    with (out / f"{tag}_history.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    size = shape.characteristic_size
    summary = {
        "shape": tag,
        "characteristic_size_m": size,
        "table": summary_table(results),
        "travel_to_5pct_hausdorff_m": {
            strat: [
                travel_to_reach(results[strat, s], 0.05 * size)
                for s in sorted({s for _, s in results})
            ]
            for strat in strategies
        },
        "seconds": {f"{s}/{k}": r.seconds for (s, k), r in results.items()},
    }
    (out / f"{tag}_summary.json").write_text(json.dumps(summary, indent=2, default=float))
    files += [out / f"{tag}_history.csv", out / f"{tag}_summary.json"]
    return {"summary": summary, "files": [str(f) for f in files]}


def format_table(rows: list[dict]) -> str:
    """A fixed-width text table of :func:`summary_table` rows."""
    lines = [
        f"{'strategy':>14} {'travel':>6} {'U median [min, max]':>28} "
        f"{'Hausdorff median [min, max] (m)':>34}"
    ]
    for r in rows:
        lines.append(
            f"{r['strategy']:>14} {r['travel']:6.1f} "
            f"{r['U_median']:10.4f} [{r['U_min']:.4f}, {r['U_max']:.4f}]"
            f"{r['H_median']:14.4f} [{r['H_min']:.4f}, {r['H_max']:.4f}]"
        )
    return "\n".join(lines)
