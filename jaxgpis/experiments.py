"""Strategy comparisons (the paper's Fig. 3e/3f) shared by the CLI and the benchmarks.

:func:`compare` runs strategies x seeds, :func:`summary_table` / :func:`format_table` summarise
them, :func:`write_outputs` writes the pictures, meshes and numbers (every file atomically, see
:mod:`jaxgpis.io`), and :func:`save_run` / :func:`load_run` store one finished run on disk and read
it back exactly (the resume point of ``jaxgpis explore``).
"""

from __future__ import annotations

import csv
import functools
import io
import json
import math
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from jaxgpis.io import FileFormatError, atomic_write, json_safe
from jaxgpis.shapes import Shape
from jaxgpis.sim.kinematic import STRATEGIES, ExploreResult, explore
from jaxgpis.surface import SurfaceMesh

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
    done: dict[tuple[str, int], ExploreResult] | None = None,
    callback: Callable[[str, int, ExploreResult], None] | None = None,
    explore_fn: Callable[..., ExploreResult] | None = None,
    on_checkpoint: Callable[[str, int, dict], None] | None = None,
    **config,
) -> dict[tuple[str, int], ExploreResult]:
    """Run every strategy for every seed (same start direction per seed for all strategies).

    Args:
        shape: the true object.
        strategies: strategy names (:data:`~jaxgpis.sim.kinematic.STRATEGIES`).
        budget: travel per run (m).
        seeds: the seeds; seed ``k`` fixes the start direction and the run's randomness.
        progress: print a line per run and per checkpoint.
        done: runs already finished (e.g. read back with :func:`load_run`); they are not run
            again and are returned as given.
        callback: ``f(strategy, seed, result)`` called as each new run finishes (e.g. to log
            it to disk).
        explore_fn: the simulator, called like :func:`~jaxgpis.sim.kinematic.explore`
            (``shape, strategy, budget=, key=, start_direction=, progress=, **config``); default
            the idealised one (the CLI passes a physics loop here).
        on_checkpoint: ``f(strategy, seed, row)`` called at every checkpoint of every new run
            as it is recorded (``row``: see :func:`~jaxgpis.sim.kinematic.explore`).
        **config: :class:`~jaxgpis.sim.kinematic.ExploreConfig` fields.

    Returns:
        ``{(strategy, seed): result}`` in seed-major order.
    """
    out = {}
    done = done or {}
    fixed_direction = config.pop("start_direction", None)

    def hook(strat, seed):  # only simulators that log checkpoints get the argument
        if on_checkpoint is None:
            return {}
        return {"on_checkpoint": functools.partial(on_checkpoint, strat, seed)}

    for seed in seeds:
        for strat in strategies:
            if (strat, seed) in done:
                out[strat, seed] = done[strat, seed]
                continue
            if progress:
                print(
                    f"[jaxgpis] {type(shape).__name__}: {strat}, seed {seed}, budget {budget} m",
                    flush=True,
                )
            t = time.perf_counter()
            out[strat, seed] = (explore_fn or explore)(
                shape,
                strat,
                budget=budget,
                key=seed,
                start_direction=fixed_direction or start_direction(seed),
                progress=progress,
                **hook(strat, seed),
                **config,
            )
            if progress:
                r = out[strat, seed]
                dt = time.perf_counter() - t
                print(
                    f"[jaxgpis]   done in {dt:.1f} s: U={r.uncertainty[-1]:.4f}  "
                    f"Hausdorff={r.hausdorff[-1]:.4f} m  points={r.n_points[-1]}"
                    if len(r.travel)
                    else f"[jaxgpis]   {r.status}: {r.message}",
                    flush=True,
                )
            if callback is not None:
                callback(strat, seed, out[strat, seed])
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


def _ordered(results: dict) -> list[str]:
    return sorted({s for s, _ in results}, key=lambda s: list(STRATEGIES).index(s))


def history_rows(results: dict, tag: str) -> list[dict]:
    """One row per (strategy, seed, checkpoint): travel, points, U, Hausdorff, Chamfer."""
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
    return rows


def _pictures(results, out: Path, tag: str, strategies, plot_curves, plot_mesh) -> list:
    """Fig. 3e/3f and each strategy's final mesh with its path (first seed), as PNG files."""
    curves_u, curves_h = {}, {}
    for strat in strategies:
        runs = [r for (s, _), r in results.items() if s == strat and len(r.travel)]
        if not runs:
            continue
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
    return files


def write_outputs(
    results: dict,
    out: Path,
    shape: Shape,
    tag: str = "box",
    extra: dict | None = None,
    travels=(0.5, 1.0, 2.0, 4.0, 8.0),
) -> dict:
    """Fig. 3e/3f as pictures, the final meshes with their paths, and the numbers as CSV/JSON.

    Args:
        results: ``{(strategy, seed): ExploreResult}`` from :func:`compare`.
        out: output folder (created).
        shape: the true object (its characteristic size scales the 5 % Hausdorff target).
        tag: file name prefix.
        extra: more keys for the summary JSON (e.g. the settings of the run).
        travels: travel lengths (m) of the summary table.

    Returns:
        ``{"summary": the summary dict, "files": [paths written], "skipped": [what was not
        written and why]}``. The returned summary keeps ``inf`` for a 5 % target never reached;
        the JSON file, strict JSON, has ``null`` there (and for any other non-finite number).
        Every file is written atomically; runs without a contact are left
        out of the curves and pictures; without matplotlib the pictures are skipped.
    """
    import importlib.util

    from jaxgpis.plot import plot_curves, plot_mesh

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    strategies = _ordered(results)
    files = []
    skipped = []
    if importlib.util.find_spec("matplotlib") is None:  # e.g. pip install 'jaxgpis[sim]'
        skipped.append("the PNG pictures (no matplotlib: pip install 'jaxgpis[plot]')")
    else:
        files += _pictures(results, out, tag, strategies, plot_curves, plot_mesh)
    rows = history_rows(results, tag)
    fields = ["shape", "strategy", "seed", "travel", "n_points", "uncertainty"]
    fields += ["hausdorff", "chamfer"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    files.append(atomic_write(out / f"{tag}_history.csv", buf.getvalue()))
    size = shape.characteristic_size
    summary = {
        "shape": tag,
        "characteristic_size_m": size,
        "table": summary_table(results, travels),
        "travel_to_5pct_hausdorff_m": {
            strat: [
                travel_to_reach(results[strat, s], 0.05 * size)
                for s in sorted({s for _, s in results})
            ]
            for strat in strategies
        },
        "seconds": {f"{s}/{k}": r.seconds for (s, k), r in results.items()},
        **(extra or {}),
    }
    text = json.dumps(json_safe(summary), indent=2, allow_nan=False)  # never reached: null
    files.append(atomic_write(out / f"{tag}_summary.json", text))
    return {"summary": summary, "files": [str(f) for f in files], "skipped": skipped}


def final_rows(results: dict) -> list[dict]:
    """One row per run: strategy, seed, status and the final travel, points, U and Hausdorff."""

    def last(a):
        return float(a[-1]) if len(a) else math.nan

    return [
        {
            "strategy": s,
            "seed": k,
            "status": r.status,
            "travel": last(r.travel),
            "n_points": int(r.n_points[-1]) if len(r.n_points) else 0,
            "uncertainty": last(r.uncertainty),
            "hausdorff": last(r.hausdorff),
        }
        for (s, k), r in results.items()
    ]


def write_surfaces(results: dict, out: Path, tag: str, shape: Shape) -> list[str]:
    """The learned surfaces and paths of the first seed, and samples of the true surface.

    Writes, per strategy, ``<tag>_<strategy>_surface.ply`` (vertex colours and a ``quality``
    property = GP variance) and ``.obj``, and ``<tag>_<strategy>_path.csv`` (columns x, y, z,
    kind = contact / free / touch); and ``<tag>_truth_points.npy``, (3000, 3) samples of the true
    surface. Every file atomically.

    Returns:
        The paths written.
    """
    from jaxgpis.surface import write_obj, write_ply

    files = []
    seed0 = min(k for _, k in results)
    for (strat, seed), r in results.items():
        if seed != seed0:
            continue
        if r.mesh is not None and not r.mesh.is_empty:
            for ext, write in (("ply", write_ply), ("obj", write_obj)):
                path = out / f"{tag}_{strat}_surface.{ext}"
                atomic_write(path, lambda tmp, w=write, m=r.mesh: w(tmp, m))
                files.append(str(path))
        kind = np.where(r.in_contact, "contact", "free").tolist() + ["touch"] * len(r.touches)
        P = np.vstack([r.path.reshape(-1, 3), r.touches.reshape(-1, 3)])
        rows = zip(P, kind, strict=True)
        lines = ["x,y,z,kind"] + [f"{p[0]:.9g},{p[1]:.9g},{p[2]:.9g},{c}" for p, c in rows]
        path = out / f"{tag}_{strat}_path.csv"
        files.append(str(atomic_write(path, "\n".join(lines) + "\n")))
    truth = out / f"{tag}_truth_points.npy"
    pts = shape.sample_surface(3000, 0)
    files.append(str(atomic_write(truth, lambda tmp: np.save(tmp, pts))))
    return files


def format_table(rows: list[dict]) -> str:
    """A fixed-width text table of :func:`summary_table` rows.

    One number per cell when every row comes from a single seed; otherwise the median over the
    seeds and its range, ``median [min, max]``.
    """
    if all(r.get("seeds", 1) == 1 for r in rows):
        lines = [f"{'strategy':>14} {'travel':>6} {'U':>10} {'Hausdorff (m)':>14}"]
        for r in rows:
            lines.append(
                f"{r['strategy']:>14} {r['travel']:6.2f} {r['U_median']:10.4f} "
                f"{r['H_median']:14.4f}"
            )
        return "\n".join(lines)
    lines = [
        f"{'strategy':>14} {'travel':>6} {'U median [min, max]':>28} "
        f"{'Hausdorff median [min, max] (m)':>34}"
    ]
    for r in rows:
        lines.append(
            f"{r['strategy']:>14} {r['travel']:6.2f} "
            f"{r['U_median']:10.4f} [{r['U_min']:.4f}, {r['U_max']:.4f}]"
            f"{r['H_median']:14.4f} [{r['H_min']:.4f}, {r['H_max']:.4f}]"
        )
    return "\n".join(lines)


_HISTORIES = ("travel", "n_points", "uncertainty", "hausdorff", "chamfer", "normal_error")
_ARRAYS = ("path", "in_contact", "touches")


def save_run(result: ExploreResult, folder: Path, seed: int) -> dict:
    """Store one finished run: its arrays in ``folder/<strategy>_seed<seed>.npz`` (atomically).

    Returns:
        A JSON-able record (strategy, seed, status, message, seconds, the histories and the
        npz file name) for the run log; :func:`load_run` rebuilds the result from it exactly.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    name = f"{result.strategy}_seed{seed}.npz"
    arrays = {k: np.asarray(getattr(result, k)) for k in _HISTORIES + _ARRAYS}
    if arrays["normal_error"].shape != arrays["travel"].shape:  # None before the metric existed
        arrays["normal_error"] = np.full(arrays["travel"].shape, np.nan)
    if result.mesh is not None:
        for k in SurfaceMesh._fields:
            v = getattr(result.mesh, k)
            if v is not None:
                arrays[f"mesh_{k}"] = np.asarray(v)
    atomic_write(folder / name, lambda tmp: np.savez(tmp, **arrays))
    return {
        "kind": "run",
        "strategy": result.strategy,
        "seed": int(seed),
        "status": result.status,
        "message": result.message,
        "seconds": float(result.seconds),
        "file": name,
        **{k: np.asarray(arrays[k], float).tolist() for k in _HISTORIES},
    }


def load_run(record: dict, folder: Path) -> ExploreResult:
    """The :class:`ExploreResult` of a :func:`save_run` record (``state`` is None).

    Raises:
        FileFormatError: the record or its npz file is missing or unreadable.
    """
    path = Path(folder) / str(record.get("file", ""))
    try:
        with np.load(path) as z:
            a = {k: z[k] for k in z.files}
        mesh = None
        if "mesh_vertices" in a:
            mesh = SurfaceMesh(
                a["mesh_vertices"], a["mesh_faces"], a["mesh_normals"], a.get("mesh_variance")
            )
        return ExploreResult(
            strategy=record["strategy"],
            status=record["status"],
            travel=a["travel"],
            n_points=a["n_points"],
            uncertainty=a["uncertainty"],
            hausdorff=a["hausdorff"],
            chamfer=a["chamfer"],
            state=None,
            path=a["path"],
            in_contact=a["in_contact"],
            touches=a["touches"],
            mesh=mesh,
            seconds=float(record["seconds"]),
            message=record.get("message", ""),
            normal_error=a["normal_error"],
        )
    except (OSError, KeyError, ValueError) as e:
        raise FileFormatError(f"cannot read the finished run {path}: {e}") from None


def checkpoint_record(strategy: str, seed: int, row: dict) -> dict:
    """The run-log record of one checkpoint (``kind: "checkpoint"``), for
    :func:`~jaxgpis.io.append_jsonl`: the strategy, the seed and the checkpoint's metrics."""
    return {"kind": "checkpoint", "strategy": strategy, "seed": int(seed), **row}


def finished_runs(records: Iterable[dict], folder: Path) -> dict[tuple[str, int], ExploreResult]:
    """``{(strategy, seed): result}`` of the finished runs in run-log records (a later record of
    a run wins; checkpoint records of runs killed before they finished are skipped).

    Raises:
        FileFormatError: a record lacks its strategy or seed, or its npz file is unreadable.
    """
    out = {}
    for r in records:
        if r.get("kind", "run") != "run":
            continue
        try:
            key = (str(r["strategy"]), int(r["seed"]))
        except (KeyError, TypeError, ValueError):
            raise FileFormatError(f"a run-log record without strategy and seed: {r}") from None
        out[key] = load_run(r, folder)
    return out
