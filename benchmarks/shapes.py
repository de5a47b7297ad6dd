"""Shape-accuracy benchmark: does what the robot learns look like the object?

Every object x strategy x model x seed is explored in the idealised simulator to the largest
budget, with the metrics observed at the travel checkpoints (they never change a run). Reported
per (object, strategy, model, travel): median and range over seeds of the Hausdorff and Chamfer
distances (m and % of the object's bounding-box diagonal) and of the uncertainty measure U
(eq. 8), and the travel each run needs to reach Hausdorff <= 5 % of the diagonal (at checkpoint
resolution). The targets of the shape-accuracy issue are printed as PASS/MISS.

Run::

    python benchmarks/shapes.py --quick     # box, cracker box, banana; 2 seeds; 2 m (development)
    python benchmarks/shapes.py             # all 8 objects, 5 seeds, 8 m (hours on 2 cores)
    python benchmarks/shapes.py --objects box bowl --models paper prior --seeds 3 --budget 4
    python benchmarks/shapes.py --scale 0.4 --tag shapes_x1 ...   # the YCB objects at real size

Every checkpoint of every run (``"kind": "checkpoint"``) and then each finished run
(``"kind": "run"``) are appended, fsync'd, to ``benchmarks/results/shapes_runs.jsonl`` as they
are taken, so a killed benchmark keeps everything it measured and ``--resume`` skips the
finished runs (a run cut off mid-way runs again from its start: same seed, same numbers);
``--shard I/K`` runs every K-th run into ``shapes_runs.IofK.jsonl`` (one process per core), and
every ``shapes_runs*.jsonl`` of the tag is read back by ``--resume`` and ``--summarise-only``. The
summary goes to ``benchmarks/results/shapes.json`` and the table to ``shapes.md`` (written
atomically); ``--results DIR`` puts all three elsewhere.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from _common import code_version  # noqa: E402

from jaxgpis import experiments, metrics, shapes  # noqa: E402
from jaxgpis.io import FileFormatError, append_jsonl, atomic_write, read_json, read_jsonl  # noqa: E402
from jaxgpis.sim import kinematic  # noqa: E402

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
TRAVELS = (0.5, 1.0, 2.0, 4.0, 8.0)
PROBING = ("random_probe", "active_probe")
SLIDING = tuple(s for s in kinematic.STRATEGIES if s not in PROBING)
STRATEGIES = SLIDING + PROBING  # every strategy of the library, the sliding ones first


def make_object(name: str, scale: float = 1.0) -> shapes.Shape:
    """The benchmark's objects at paper scale (YCB scans x2.5, centred), times ``scale``
    (0.4: the YCB objects at their real size; the scans' exact-SDF band scales with them)."""
    s = float(scale)
    if name == "box":
        return shapes.Box(size=(0.5 * s, 0.5 * s, 0.25 * s))
    if name == "bowl":
        return shapes.Bowl(diameter=0.3 * s, height=0.09 * s, thickness=0.006 * s)
    if name == "cylinder":
        return shapes.Cylinder(radius=0.15 * s, height=0.3 * s)
    if name == "torus":
        return shapes.Torus(major_radius=0.2 * s, minor_radius=0.07 * s)
    return shapes.ycb(name, scale=2.5 * s)


OBJECTS = ("box", "bowl", "cylinder", "torus", *shapes.YCB_BENCHMARK)


def checkpoints_of(budget: float, checkpoints=None) -> tuple[float, ...]:
    """The travels (m) at which the metrics are observed: ``TRAVELS`` up to the budget (or the
    given ones), and the budget itself when none is left."""
    cps = TRAVELS if checkpoints is None else tuple(sorted(checkpoints))
    return tuple(t for t in cps if t <= budget + 1e-9) or (budget,)


def fine_metrics(
    res, shape, seed: int, resolution: int, n_samples: int, scale: float = 1.0
) -> dict | None:
    """Hausdorff and Chamfer of a run's FINAL model meshed at ``resolution`` cells per axis
    (no variance), against the run's own truth samples, with the grid's floor there: thin
    walls need finer cells than the checkpoints' metric meshes (the bowl's floor is 9.1 % at
    40 cells, 2.2 % at 100)."""
    from jaxgpis import surface

    bounds = shape.bounds(margin=kinematic.ExploreConfig().margin * scale)
    truth = shape.sample_surface(n_samples, seed)
    mesh = surface.extract_mesh(res.state, bounds, resolution, with_variance=False)
    floor = metrics.resolution_floor(shape, bounds, resolution, n_samples, truth=truth)
    out = {"resolution": resolution, "floor_hausdorff": floor.hausdorff}
    if mesh.is_empty:
        return {**out, "hausdorff": None, "chamfer": None}
    return {
        **out,
        "hausdorff": metrics.hausdorff(mesh, truth, n_samples=n_samples),
        "chamfer": metrics.chamfer(mesh, truth, n_samples=n_samples),
    }


def run_one(
    obj: str,
    strategy: str,
    model: str,
    seed: int,
    budget: float,
    settings: dict,
    log=None,
    checkpoints=None,
    final_resolution: int | None = None,
    scale: float = 1.0,
):
    """One exploration; ``log(record)`` (if given) gets every checkpoint as it is taken; with
    ``final_resolution``, the final model is also measured at that resolution
    (:func:`fine_metrics`). With ``scale``, the object is ``scale`` times its paper size and
    the run's config is ``ExploreConfig().scaled(scale)`` (every length setting scaled to the
    object); ``budget``, ``checkpoints`` and the record's travels stay in paper-scale metres
    (the probe travels ``scale`` times them)."""
    shape = make_object(obj, scale)
    diag = shape.characteristic_size
    cps = checkpoints_of(budget, checkpoints)
    t0 = time.perf_counter()

    def checkpoint(row):
        if log is not None:
            ids = {"object": obj, "strategy": strategy, "model": model, "seed": seed}
            log({"kind": "checkpoint", **ids, **row, "scale": scale})

    res = kinematic.explore(
        shape,
        strategy,
        budget=budget * scale,
        key=seed,
        config=kinematic.ExploreConfig().scaled(scale),
        start_direction=experiments.start_direction(seed),
        checkpoints=tuple(t * scale for t in cps),
        model=model,
        on_checkpoint=checkpoint,
        **settings,
    )
    at, last = {}, None
    for t in cps:
        row = {f: res.at(t * scale, f) for f in ("hausdorff", "chamfer", "uncertainty")}
        if not all(math.isfinite(v) for v in row.values()) and last is not None:
            # a run that stopped early (status "stalled"/"threshold") keeps what it learned:
            # its later checkpoints carry its last metrics (flagged; the status says why)
            row = {**last, "carried": True}
        at[str(t)] = row
        last = {f: row[f] for f in ("hausdorff", "chamfer", "uncertainty")}
    reach = experiments.travel_to_reach(res, 0.05 * diag) / scale
    fine = None
    if final_resolution and res.status != "no_contact":
        fine = fine_metrics(
            res, shape, seed, final_resolution, settings["hausdorff_samples"], scale
        )
    return {
        "kind": "run",
        "object": obj,
        "strategy": strategy,
        "model": model,
        "seed": seed,
        "status": res.status,
        "diagonal_m": diag,
        "at": at,
        "travel_to_5pct_m": reach if math.isfinite(reach) else None,
        "final_travel_m": float(res.travel[-1]) / scale if len(res.travel) else 0.0,
        "scale": scale,
        "n_points": int(res.state.n),
        "seconds": time.perf_counter() - t0,
        "loadavg": os.getloadavg()[0],
        **({"fine": fine} if fine is not None else {}),
    }


def _key(r: dict) -> tuple:
    return (r["object"], r["strategy"], r["model"], r["seed"])


def _stats(values) -> dict:
    v = np.array([x for x in values if x is not None and np.isfinite(x)], float)
    if len(v) == 0:
        return {"median": None, "min": None, "max": None, "n": 0}
    return {
        "median": float(np.median(v)),
        "min": float(v.min()),
        "max": float(v.max()),
        "n": int(len(v)),
    }


def summarise(runs: list[dict], budget: float, checkpoints=None) -> list[dict]:
    rows = []
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault((r["object"], r["strategy"], r["model"]), []).append(r)
    for (obj, strat, model), rs in sorted(groups.items()):
        diag = rs[0]["diagonal_m"]
        for t in checkpoints_of(budget, checkpoints):
            h = [r["at"][str(t)]["hausdorff"] for r in rs]
            c = [r["at"][str(t)]["chamfer"] for r in rs]
            u = [r["at"][str(t)]["uncertainty"] for r in rs]
            rows.append(
                {
                    "object": obj,
                    "strategy": strat,
                    "model": model,
                    "travel": t,
                    "seeds": len(rs),
                    "hausdorff_m": _stats(h),
                    "hausdorff_pct": _stats([100 * x / diag if x is not None else None for x in h]),
                    "chamfer_m": _stats(c),
                    "chamfer_pct": _stats([100 * x / diag if x is not None else None for x in c]),
                    "uncertainty": _stats(u),
                }
            )
        not_ok = sorted(f"seed {r['seed']}: {r['status']}" for r in rs if r["status"] != "ok")
        reach = [r["travel_to_5pct_m"] for r in rs]
        med = float(np.median([x if x is not None else math.inf for x in reach]))
        fine = [r["fine"] for r in rs if r.get("fine")]
        extra = {}
        if fine:
            extra = {
                "fine_resolution": fine[0]["resolution"],
                **{
                    f"fine_{name}_pct": _stats(
                        [None if f[key] is None else 100 * f[key] / diag for f in fine]
                    )
                    for name, key in (
                        ("hausdorff", "hausdorff"),
                        ("chamfer", "chamfer"),
                        ("floor", "floor_hausdorff"),
                    )
                },
            }
        rows.append(
            {
                "object": obj,
                "strategy": strat,
                "model": model,
                # None: not reached within the budget (strict JSON has no Infinity)
                "travel_to_5pct_m": reach,
                "travel_to_5pct_median_m": med if math.isfinite(med) else None,
                "not_ok": not_ok,
                **extra,
            }
        )
    return rows


def _median(rows, obj, strat, model, travel, field):
    for r in rows:
        if (r["object"], r["strategy"], r["model"], r.get("travel")) == (obj, strat, model, travel):
            return r[field]["median"]
    return None


def targets(
    rows: list[dict], model: str, strategy: str, budget: float, floor: dict | None = None
) -> list[tuple[str, bool]]:
    """The issue's targets for the recommended (model, strategy), PASS/MISS each; with
    ``floor`` (:func:`floors`), a target below the metric grid's own floor says so."""
    out = []
    floor = floor or {}
    objs = sorted({r["object"] for r in rows})
    for obj in objs:
        for t, lim in ((4.0, 8.0), (8.0, 5.0)):
            if t > budget + 1e-9:
                continue
            h = _median(rows, obj, strategy, model, t, "hausdorff_pct")
            out.append(
                (
                    f"{obj}: Hausdorff <= {lim:g} % at {t:g} m (median {_pct(h)}"
                    f"{_floor_note(floor.get(obj), 'hausdorff_pct', lim)})",
                    h is not None and h <= lim,
                )
            )
        if budget >= 4.0:
            c = _median(rows, obj, strategy, model, 4.0, "chamfer_pct")
            out.append(
                (
                    f"{obj}: Chamfer <= 1.5 % at 4 m (median {_pct(c)}"
                    f"{_floor_note(floor.get(obj), 'chamfer_pct', 1.5)})",
                    c is not None and c <= 1.5,
                )
            )
        for t in (t for t in (1.0, 2.0, 4.0, 8.0) if t <= budget + 1e-9):
            for base in PROBING:
                bm = _baseline_model(rows, obj, base, model)
                for field, name in (("hausdorff_m", "Hausdorff"), ("uncertainty", "U")):
                    a = _median(rows, obj, strategy, model, t, field)
                    b = _median(rows, obj, base, bm, t, field)
                    if a is None or b is None:
                        continue
                    out.append(
                        (f"{obj}: {name} below {base} at {t:g} m ({a:.4g} vs {b:.4g})", a < b)
                    )
        mine = _reach(rows, obj, strategy, model)
        for base in PROBING:
            theirs = _reach(rows, obj, base, _baseline_model(rows, obj, base, model))
            if mine is False or theirs is False:
                continue  # not run
            out.append(
                (
                    f"{obj}: Hausdorff <= 5 % with less travel than {base} "
                    f"({_fmt_reach(mine)} vs {_fmt_reach(theirs)})",
                    mine is not None and (theirs is None or mine < theirs),
                )
            )
    return out


def _pct(v) -> str:
    return "none" if v is None else f"{v:.3g} %"


def floors(objects, settings: dict, scale: float = 1.0) -> dict[str, dict]:
    """Per object, the error of meshing the *true* surface on the runs' metric grid
    (:func:`jaxgpis.metrics.resolution_floor`: the run's bounds, ``mesh_resolution``, the
    truth samples of seed 0): what this grid does to the truth itself. Not a strict lower
    bound: a learned surface smoother or thicker than the truth (a thin wall learned as a
    shell) meshes more completely and can measure below it (the bowl: floor 9.1 % at 40 cells,
    ``sensed`` 5.5 % at 8 m)."""
    margin = kinematic.ExploreConfig().margin * scale
    n = settings["hausdorff_samples"]
    out = {}
    for obj in objects:
        shape = make_object(obj, scale)
        diag = shape.characteristic_size
        f = metrics.resolution_floor(
            shape,
            shape.bounds(margin=margin),
            settings["mesh_resolution"],
            n_samples=n,
            truth=shape.sample_surface(n, 0),
        )
        out[obj] = {
            "hausdorff_m": f.hausdorff,
            "hausdorff_pct": 100 * f.hausdorff / diag,
            "chamfer_m": f.chamfer,
            "chamfer_pct": 100 * f.chamfer / diag,
            "cell_m": f.cell,
        }
    return out


def _floor_note(floor: dict | None, field: str, limit: float) -> str:
    """``"; floor X %"`` where the metric grid's own floor is above a target's limit (the true
    surface itself misses the target on this grid; a smoother learned one may not)."""
    if floor is None or floor[field] <= limit:
        return ""
    return (
        f"; the metric grid's own floor is {floor[field]:.3g} %: the true surface itself "
        "measures that on this grid"
    )


def _code_of_runs(runs) -> dict[str, int]:
    """How many runs each code version made: ``commit`` (``+dirty`` with uncommitted changes
    to tracked files), ``"unrecorded"`` for runs logged before the version was."""
    count: dict[str, int] = {}
    for r in runs:
        code = r.get("code") or {}
        name = code.get("commit") or "unrecorded"
        if code.get("dirty"):
            name += "+dirty"
        count[name] = count.get(name, 0) + 1
    return dict(sorted(count.items()))


def _load_range(runs: list[dict]):
    loads = [r["loadavg"] for r in runs if r.get("loadavg") is not None]
    return [min(loads), max(loads)] if loads else None


def _baseline_model(rows, obj, strat, model) -> str:
    """The model a probing baseline is compared under: the same model where it was run, else
    the paper's (a touch prober never reaches ``prior_min_contacts``, so under ``"prior"`` it
    runs the paper's model throughout: the same runs)."""
    if any((r["object"], r["strategy"], r["model"]) == (obj, strat, model) for r in rows):
        return model
    return "paper"


def _reach(rows, obj, strat, model):
    """Median travel to Hausdorff <= 5 % (None: not reached; False: no such runs)."""
    for r in rows:
        if (r["object"], r["strategy"], r["model"], r.get("travel")) == (obj, strat, model, None):
            return r["travel_to_5pct_median_m"]
    return False


def _fmt_reach(v) -> str:
    return "not reached" if v is None else f"{v:.2f} m"


def parse_configs(values) -> list[tuple[str, str]]:
    """``strategy:model`` pairs (``--configs``)."""
    out = []
    for v in values:
        strat, _, model = v.partition(":")
        if strat not in STRATEGIES or model not in kinematic.MODELS:
            raise ValueError(
                f"--configs: {v!r} is not strategy:model with a strategy of {STRATEGIES} and "
                f"a model of {kinematic.MODELS}"
            )
        out.append((strat, model))
    return out


def markdown(summary: dict) -> str:
    """The README table of a summary: per object, strategy and model, the median Hausdorff
    (% of the diagonal) at each checkpoint, Chamfer and U at the last, and the travel to reach
    Hausdorff <= 5 % (median over seeds; range in brackets when there are several seeds)."""
    st = summary["settings"]
    cps = st["checkpoints_m"]
    rows = summary["rows"]
    by = {(r["object"], r["strategy"], r["model"], r.get("travel")): r for r in rows}

    def cell(stats, fmt="{:.1f}"):
        if stats["median"] is None:
            return "-"
        m = fmt.format(stats["median"])
        if stats["n"] > 1:
            return f"{m} [{fmt.format(stats['min'])}, {fmt.format(stats['max'])}]"
        return m

    head = (
        "| object | strategy | model | "
        + " | ".join(f"H % at {t:g} m" for t in cps)
        + f" | C % at {cps[-1]:g} m | U at {cps[-1]:g} m | travel to H <= 5 % | runs not ok |"
    )
    lines = [head, "|" + "---|" * (7 + len(cps))]
    for obj in st["objects"]:
        for strat in st["strategies"]:
            for model in st["models"]:
                if (obj, strat, model, cps[-1]) not in by:
                    continue
                hs = [cell(by[obj, strat, model, t]["hausdorff_pct"]) for t in cps]
                last = by[obj, strat, model, cps[-1]]
                reach = by[obj, strat, model, None]["travel_to_5pct_median_m"]
                lines.append(
                    f"| {obj} | {strat} | {model} | "
                    + " | ".join(hs)
                    + f" | {cell(last['chamfer_pct'], '{:.2f}')} | "
                    f"{cell(last['uncertainty'], '{:.2f}')} | "
                    f"{'not reached' if reach is None else f'{reach:.2f} m'} | "
                    f"{', '.join(by[obj, strat, model, None].get('not_ok', [])) or '-'} |"
                )
    note = floors_line(summary.get("floors"))
    return "\n".join(lines) + (f"\n\n{note}" if note else "")


def floors_line(floor: dict | None) -> str:
    """One sentence: per object, the metric grid's own floor (Hausdorff / Chamfer, % of the
    diagonal)."""
    if not floor:
        return ""
    parts = ", ".join(
        f"{obj} {f['hausdorff_pct']:.1f} / {f['chamfer_pct']:.2f}" for obj, f in floor.items()
    )
    return (
        "Floor of the metric grid (the true surface meshed on the runs' grid, Hausdorff / "
        "Chamfer % of the diagonal: what the grid does to the truth itself; a learned surface "
        f"smoother or thicker than the truth can measure below it): {parts}."
    )


def read_runs(jsonl: Path) -> dict[tuple, dict]:
    """The finished runs of a run log (checkpoint records of cut-off runs are skipped).

    Raises:
        FileFormatError: garbage in the log (a line cut off by a kill at its end is dropped).
    """
    done = {}
    for r in read_jsonl(jsonl):
        if r.get("kind", "run") != "run":
            continue
        try:
            done[_key(r)] = r
        except KeyError as e:
            raise FileFormatError(f"{jsonl}: a run record without {e}") from None
    return done


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="3 objects, 2 seeds, 2 m")
    ap.add_argument("--objects", nargs="+", default=None, choices=OBJECTS)
    ap.add_argument("--strategies", nargs="+", default=None, choices=STRATEGIES)
    ap.add_argument("--models", nargs="+", default=None, choices=kinematic.MODELS)
    ap.add_argument(
        "--configs",
        nargs="+",
        default=None,
        metavar="STRATEGY:MODEL",
        help="run these pairs instead of every strategy x model (e.g. global:prior)",
    )
    ap.add_argument(
        "--shard",
        default=None,
        metavar="I/K",
        help="run every K-th of the runs to do from the I-th (0-based) into its own run log "
        "(<tag>_runs.IofK.jsonl); a summary reads every run log of the tag",
    )
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--budget", type=float, default=None)
    ap.add_argument(
        "--checkpoints", type=float, nargs="+", default=None, help=f"travels (m), {TRAVELS}"
    )
    ap.add_argument(
        "--results", type=Path, default=RESULTS, help="folder of the JSONL, JSON and markdown"
    )
    ap.add_argument("--mesh-resolution", type=int, default=40)
    ap.add_argument("--hausdorff-samples", type=int, default=4000)
    ap.add_argument(
        "--final-resolution",
        type=int,
        default=None,
        help="also mesh each run's final model at this resolution (thin walls)",
    )
    ap.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="objects this many times their paper size (0.4: the YCB objects at their real "
        "size) with every length setting scaled to them (ExploreConfig.scaled); --budget, "
        "--checkpoints and the reported travels stay in paper-scale metres",
    )
    ap.add_argument("--resume", action="store_true", help="skip runs already in the JSONL")
    ap.add_argument("--tag", default="shapes", help="results file stem")
    ap.add_argument(
        "--targets-for",
        metavar="STRATEGY:MODEL",
        default=None,
        help="judge the targets for this configuration instead of the recommended one; the "
        "summary and table go to TAG_targets_STRATEGY_MODEL.json / .md (the run logs stay "
        "TAG's)",
    )
    ap.add_argument(
        "--table-only", action="store_true", help="print the table of the saved summary and exit"
    )
    ap.add_argument(
        "--summarise-only",
        action="store_true",
        help="summarise the finished runs of the JSONL (no new runs; missing ones are listed)",
    )
    args = ap.parse_args(argv)
    if args.seeds is not None and args.seeds < 1:
        ap.error("--seeds must be >= 1")
    if not (args.scale > 0 and math.isfinite(args.scale)):
        ap.error("--scale must be a positive number")
    if args.budget is not None and not (args.budget > 0 and math.isfinite(args.budget)):
        ap.error("--budget must be a positive number of metres")
    if args.checkpoints is not None and not all(
        math.isfinite(t) and t >= 0 for t in args.checkpoints
    ):
        ap.error("--checkpoints must be travels >= 0 (m)")
    results_dir = args.results
    if args.table_only:
        try:
            print(markdown(read_json(results_dir / f"{args.tag}.json")))
        except (FileFormatError, KeyError, TypeError) as e:
            ap.error(f"--table-only: {e}")
        return 0
    quick = args.quick
    objects = args.objects or (("box", "003_cracker_box", "011_banana") if quick else OBJECTS)
    if args.configs is not None:
        if args.strategies or args.models:
            ap.error("--configs replaces --strategies and --models: give one or the other")
        try:
            configs = parse_configs(args.configs)
        except ValueError as e:
            ap.error(str(e))
    else:
        configs = [
            (s, m)
            for m in (args.models or kinematic.MODELS)
            for s in (args.strategies or STRATEGIES)
        ]
    strategies = tuple(dict.fromkeys(s for s, _ in configs))
    models = tuple(dict.fromkeys(m for _, m in configs))
    judged = None  # --targets-for: (strategy, model)
    if args.targets_for is not None:
        try:
            (judged,) = parse_configs([args.targets_for])
        except ValueError as e:
            ap.error(str(e).replace("--configs", "--targets-for"))
        if judged not in configs:
            ap.error(f"--targets-for {args.targets_for}: not one of the runs' configurations")
    shard = None
    if args.shard is not None:
        try:
            i, k = (int(v) for v in args.shard.split("/"))
            if not 0 <= i < k:
                raise ValueError
        except ValueError:
            ap.error(f"--shard: {args.shard!r} is not I/K with 0 <= I < K")
        shard = (i, k)
    seeds = args.seeds or (2 if quick else 5)
    budget = args.budget or (2.0 if quick else 8.0)
    settings = dict(mesh_resolution=args.mesh_resolution, hausdorff_samples=args.hausdorff_samples)
    results_dir.mkdir(parents=True, exist_ok=True)
    jsonl = results_dir / (
        f"{args.tag}_runs.jsonl"
        if shard is None
        else f"{args.tag}_runs.{shard[0]}of{shard[1]}.jsonl"
    )
    logs = sorted(results_dir.glob(f"{args.tag}_runs*.jsonl"))
    done: dict[tuple, dict] = {}
    if args.resume or args.summarise_only:
        try:
            for log in logs:
                done.update(read_runs(log))
        except FileFormatError as e:
            ap.error(f"--resume: {e}")
        other = sorted({r.get("scale", 1.0) for r in done.values()} - {args.scale})
        if other:
            ap.error(
                f"--resume: the run logs of tag {args.tag!r} hold runs at scale {other}, not "
                f"{args.scale:g}: use another --tag"
            )
    elif jsonl.exists():
        jsonl.unlink()
    cps = checkpoints_of(budget, args.checkpoints)
    todo = [(o, s, m, k) for o in objects for s, m in configs for k in range(seeds)]
    if shard is not None:  # a partition of the whole list: stable whatever is done already
        todo = todo[shard[0] :: shard[1]]
    todo = [t for t in todo if t not in done]
    print(
        f"shapes benchmark: {len(objects)} objects x {len(configs)} strategy/model pairs x "
        f"{seeds} seeds, budget {budget} m; {len(todo)} runs to do, {len(done)} done",
        flush=True,
    )
    t_start = time.perf_counter()
    code = code_version()  # each run record says which code made it
    missing = [] if not args.summarise_only else [list(t) for t in todo]
    if args.summarise_only:
        todo = []
    for i, (o, s, m, k) in enumerate(todo):
        r = run_one(
            o, s, m, k, budget, settings, lambda rec: append_jsonl(jsonl, rec), cps,
            args.final_resolution, args.scale,
        )  # fmt: skip
        r["code"] = code
        done[_key(r)] = r
        append_jsonl(jsonl, r)
        last = r["at"][str(cps[-1])]
        print(
            f"[{i + 1}/{len(todo)}] {o:>20} {s:>13} {m:>6} seed {k}: "
            f"H {100 * last['hausdorff'] / r['diagonal_m']:5.1f} %  U {last['uncertainty']:.3f}  "
            f"({r['seconds']:.0f} s, {time.perf_counter() - t_start:.0f} s total)",
            flush=True,
        )
    if shard is not None:
        print(f"shard {args.shard} done: {jsonl}; summarise every shard with --summarise-only")
        return 0
    runs = [
        r
        for r in done.values()
        if r["object"] in objects and (r["strategy"], r["model"]) in configs and r["seed"] < seeds
    ]
    rows = summarise(runs, budget, cps)
    rec_model, rec_strategy = kinematic.RECOMMENDED_MODEL, kinematic.RECOMMENDED_STRATEGY
    stem = args.tag
    if judged is not None:
        rec_strategy, rec_model = judged
        stem = f"{args.tag}_targets_{rec_strategy}_{rec_model}"
    print("metric floors (the true surface meshed on the runs' grid) ...", flush=True)
    floor = floors(objects, settings, args.scale)
    checks = targets(rows, rec_model, rec_strategy, budget, floor) if rec_model in models else []
    for text, ok in checks:
        print(f"  {'PASS' if ok else 'MISS'}  {text}")
    summary = {
        "settings": {
            "objects": list(objects),
            "strategies": list(strategies),
            "models": list(models),
            "configs": [f"{s}:{m}" for s, m in configs],
            "seeds": seeds,
            "budget_m": budget,
            "checkpoints_m": list(cps),
            # objects (and every length setting) at this multiple of the paper's size; the
            # travels above and in the rows are paper-scale metres (the probe went scale x them)
            "scale": args.scale,
            "mesh_resolution": args.mesh_resolution,
            "hausdorff_samples": args.hausdorff_samples,
            "dtype": "float64",
            "simulator": "idealised (jaxgpis.sim.kinematic)",
            # the configuration the targets judge (the recommended one unless --targets-for)
            "recommended": {"model": rec_model, "strategy": rec_strategy},
            "targets_for_recommended": judged is None,
        },
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "loadavg": os.getloadavg(),
            # the 1-minute load average at the end of each run (runs logged before it was
            # recorded have none)
            "loadavg_runs": _load_range(runs),
            "python": sys.version.split()[0],
            "jax": jax.__version__,
            # the code (git commit, uncommitted changes) each run was made with; runs logged
            # before it was recorded count as "unrecorded"
            "code_of_runs": _code_of_runs(runs),
        },
        "missing_runs": missing,
        "rows": rows,
        "floors": floor,
        "targets": [{"target": t, "pass": ok} for t, ok in checks],
        "seconds": time.perf_counter() - t_start,
    }
    atomic_write(results_dir / f"{stem}.json", json.dumps(summary, indent=1, default=float))
    table = markdown(summary)
    atomic_write(results_dir / f"{stem}.md", table + "\n")
    print(table)
    print(f"wrote {results_dir / (stem + '.json')} and {jsonl}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
