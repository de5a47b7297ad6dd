"""Regenerate every benchmark table of the README from the committed ``benchmarks/results/*.json``.

Each table sits between two marker comments in ``README.md``::

    <!-- report.py:begin NAME -->
    ... generated: the table and a line with the settings that produced it ...
    <!-- report.py:end NAME -->

and is rebuilt from its results file only (NAME is a key of :data:`SECTIONS`), with the settings
the file records (checkpoints, seeds, resolution, dtype, machine, load average). Everything
outside the markers is left alone. Run::

    python benchmarks/report.py            # rewrite the README's tables in place
    python benchmarks/report.py --check    # exit 1 (and print a diff) if they differ
    python benchmarks/report.py --print exploration   # one section to stdout

Needs only the standard library (no jax): the default test suite runs ``--check``
(``tests/test_benchmark_report.py``).
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path

from jaxgpis.io import atomic_write

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
README = ROOT / "README.md"
MARKER = re.compile(
    r"(<!-- report\.py:begin (?P<name>[a-z0-9_]+) -->\n)(?P<body>.*?)"
    r"(<!-- report\.py:end (?P=name) -->)",
    re.S,
)


# ----------------------------------------------------------------------------------------------
# formatting


def seconds(t: float | None) -> str:
    """A duration with 3 significant digits: ``0.256 ms``, ``13.7 ms``, ``216 ms``, ``1.31 s``."""
    if t is None or not math.isfinite(t):
        return "-"
    return f"{1000 * t:.3g} ms" if t < 0.9995 else f"{t:.3g} s"


def num(v: float | None, fmt: str = "{:.2f}") -> str:
    return "-" if v is None or not math.isfinite(v) else fmt.format(v)


def med_range(med, lo, hi, n: int, fmt: str) -> str:
    """``median [min, max]`` (just the median for a single run)."""
    if med is None:
        return "-"
    if n > 1:
        return f"{fmt.format(med)} [{fmt.format(lo)}, {fmt.format(hi)}]"
    return fmt.format(med)


def table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def interp(xs: list, ys: list, x: float) -> float | None:
    """``ys`` at ``x`` by linear interpolation (None outside the range or at a missing value)."""
    pts = [(a, b) for a, b in zip(xs, ys, strict=True) if b is not None]
    if not pts or x < pts[0][0] - 0.05 or x > pts[-1][0] + 0.05:
        return None
    for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
        if x0 <= x <= x1:
            return y0 + (y1 - y0) * (x - x0) / (x1 - x0) if x1 > x0 else y1
    return pts[0][1] if x < pts[0][0] else pts[-1][1]


def _load(v) -> str:
    return "-" if v is None else f"{v:.1f}"


def settings_line(data: dict, file: str, what: str) -> str:
    """The italic line under a table: source file, date, what was run, machine and load."""
    m = data.get("machine", {})
    cpus = m.get("cpu_count", m.get("cpus"))
    model = m.get("cpu_model")
    machine = f"{cpus} CPUs" + (f" ({model})" if model else "")
    machine += f", jax {m['jax']}" if "jax" in m else ""
    start = data.get("load_average_start") or m.get("loadavg")
    end = data.get("load_average_end")
    load = f"load average {_load(start[0])} at the start" if start else "load not recorded"
    if end:
        load += f", {_load(end[0])} at the end"
    date = data.get("started_utc", "")[:10]
    src = f"`benchmarks/results/{file}`" + (f" ({date})" if date else "")
    return f"*{src}: {what}; {machine}; {load}.*"


# ----------------------------------------------------------------------------------------------
# sections


def _rows_by_key(data: dict) -> dict[tuple, dict]:
    """A shapes summary's rows by ``(object, strategy, model, travel)`` (travel None: the
    row of per-run values)."""
    return {(r["object"], r["strategy"], r["model"], r.get("travel")): r for r in data["rows"]}


def shapes(res: dict, file: str = "shapes.json") -> str:
    """Shape accuracy (``benchmarks/shapes.py``): per object, strategy and model, Hausdorff (% of
    the bounding-box diagonal) at the checkpoints, Chamfer and U at the last, travel to 5 %.
    ``file``: the results file (``shapes_8m.json``: the 8 m run of ``--tag shapes_8m``)."""
    data = res[file]
    st = data["settings"]
    cps = st["checkpoints_m"]
    by = _rows_by_key(data)

    def cell(s, fmt="{:.1f}"):
        return med_range(s["median"], s["min"], s["max"], s["n"], fmt)

    head = ["object", "strategy", "model"] + [f"H % at {t:g} m" for t in cps]
    head += [f"C % at {cps[-1]:g} m", f"U at {cps[-1]:g} m", "travel to H <= 5 %", "runs not ok"]
    rows = []
    for obj in st["objects"]:
        for strat in st["strategies"]:
            for model in st["models"]:
                if (obj, strat, model, cps[-1]) not in by:
                    continue
                last = by[obj, strat, model, cps[-1]]
                reach = by[obj, strat, model, None]["travel_to_5pct_median_m"]
                rows.append(
                    [obj, strat, model]
                    + [cell(by[obj, strat, model, t]["hausdorff_pct"]) for t in cps]
                    + [cell(last["chamfer_pct"], "{:.2f}"), cell(last["uncertainty"], "{:.2f}")]
                    + ["not reached" if reach is None else f"{reach:.2f} m"]
                    + [", ".join(by[obj, strat, model, None].get("not_ok", [])) or "-"]
                )
    missing = data.get("missing_runs", [])
    pairs = (
        f"strategy:model pairs {', '.join(st['configs'])}"
        if "configs" in st
        else f"{len(st['strategies'])} strategies x {len(st['models'])} models"
    )
    what = (
        f"{len(st['objects'])} objects x {pairs} x {st['seeds']} seeds, "
        f"{st['budget_m']:g} m, checkpoints "
        f"{', '.join(f'{t:g}' for t in cps)} m, metric meshes at {st['mesh_resolution']} cells "
        f"per axis, {st['hausdorff_samples']} surface samples, {st['dtype']}, "
        f"{st['simulator']}; median [min, max] over the seeds; {len(missing)} runs missing"
    )
    out = table(head, rows) + "\n\n" + settings_line(data, file, what)
    if data.get("floors"):
        parts = ", ".join(
            f"{obj} {f['hausdorff_pct']:.1f} / {f['chamfer_pct']:.2f}"
            for obj, f in data["floors"].items()
        )
        out += (
            "\n\nThe metric grid's own floor (the true surface meshed on the runs' grid: what "
            "the grid does to the truth itself; a learned surface smoother or thicker than the "
            "truth, e.g. a thin wall learned as a shell, can measure below it), Hausdorff / "
            f"Chamfer % of the diagonal: {parts}."
        )
    checks = data.get("targets", [])
    if checks:
        rec = st.get("recommended", {})
        n_pass = sum(bool(c["pass"]) for c in checks)
        out += (
            f"\n\nTargets for the recommended configuration ({rec.get('strategy')} + "
            f"{rec.get('model')}): {n_pass} of {len(checks)} PASS; the MISSes:\n\n"
            + "\n".join(f"- {c['target']}" for c in checks if not c["pass"])
        )
    return out


def shapes_scale(res: dict, file: str = "shapes_x1.json", ref: str = "shapes_8m.json") -> str:
    """The same configurations at another object scale (``benchmarks/shapes.py --scale``, every
    length setting scaled to the object) next to the paper-scale runs: per object and
    configuration, median Hausdorff (% of the diagonal) at 4 and 8 m (paper-scale metres of
    travel), Chamfer at the last checkpoint, the travel to 5 %, and the largest difference of the
    median Hausdorff over the common checkpoints."""
    data, base = res[file], res[ref]
    st = data["settings"]
    scale = st.get("scale", 1.0)
    cps = [t for t in st["checkpoints_m"] if t in base["settings"]["checkpoints_m"]]
    by = _rows_by_key(data)
    ref_by = _rows_by_key(base)
    shown = [t for t in (4.0, 8.0) if t in cps]
    last = cps[-1]
    head = ["object", "configuration"]
    for t in shown:
        head += [f"H % at {t:g} m (paper scale / x{scale:g})"]
    head += [f"C % at {last:g} m", "travel to H <= 5 %", "largest H difference (points)"]

    def med(d, key, field):
        r = d.get(key)
        return None if r is None else r[field]["median"]

    def reach(d, key):
        r = d.get(key)
        if r is None:
            return "-"
        v = r["travel_to_5pct_median_m"]
        return "not reached" if v is None else f"{v:.2f} m"

    rows = []
    for obj in st["objects"]:
        for pair in st["configs"]:
            strat, model = pair.split(":")
            if (obj, strat, model, last) not in ref_by:
                continue
            row = [obj, f"{strat} + {model}"]
            h = {  # median Hausdorff: (paper scale, this scale)
                t: (
                    med(ref_by, (obj, strat, model, t), "hausdorff_pct"),
                    med(by, (obj, strat, model, t), "hausdorff_pct"),
                )
                for t in cps
            }
            for t in shown:
                row.append(f"{num(h[t][0], '{:.1f}')} / {num(h[t][1], '{:.1f}')}")
            ca = med(ref_by, (obj, strat, model, last), "chamfer_pct")
            cb = med(by, (obj, strat, model, last), "chamfer_pct")
            row.append(f"{num(ca)} / {num(cb)}")
            key = (obj, strat, model, None)
            row.append(f"{reach(ref_by, key)} / {reach(by, key)}")
            diffs = [abs(a - b) for a, b in h.values() if a is not None and b is not None]
            row.append(num(max(diffs), "{:.1f}") if diffs else "-")
            rows.append(row)
    missing = data.get("missing_runs", [])
    what = (
        f"objects at {scale:g} times the paper-scale size (the YCB scans at x{2.5 * scale:g}) "
        f"with ExploreConfig().scaled({scale:g}); {len(st['objects'])} objects x "
        f"{', '.join(st['configs'])} x {st['seeds']} seeds, {st['budget_m']:g} m of paper-scale "
        f"travel ({scale * st['budget_m']:g} m real), metric meshes at "
        f"{st['mesh_resolution']} cells, {st['hausdorff_samples']} surface samples, "
        f"{st['dtype']}; medians over the seeds, each cell paper scale / this scale "
        f"(`{ref}`); {len(missing)} runs missing"
    )
    out = table(head, rows) + "\n\n" + settings_line(data, file, what)
    mine, theirs = data.get("targets", []), base.get("targets", [])
    if mine:

        def name(t):  # the target without its measured numbers
            return t["target"].split(" (")[0]

        ref_pass = {name(t): t["pass"] for t in theirs}
        flips = [t for t in mine if name(t) in ref_pass and t["pass"] != ref_pass[name(t)]]
        out += (
            f"\n\nTargets for the recommended configuration at this scale: "
            f"{sum(bool(t['pass']) for t in mine)} of {len(mine)} PASS (paper scale: "
            f"{sum(bool(t['pass']) for t in theirs)} of {len(theirs)}); those that differ:"
            + ("\n\n" + "\n".join(
                f"- {'PASS' if t['pass'] else 'MISS'} here: {t['target']}" for t in flips
            ) if flips else " none")
        )  # fmt: skip
    return out


def shapes_fine(res: dict) -> str:
    """Thin walls (``benchmarks/shapes.py --final-resolution``): per object and configuration,
    Hausdorff at the last checkpoint on the usual metric meshes and the final model meshed
    finer, with the finer grid's own floor."""
    data = res["shapes_fine.json"]
    st = data["settings"]
    last = st["checkpoints_m"][-1]
    by = _rows_by_key(data)
    pairs = [tuple(c.split(":")) for c in st["configs"]]

    def cell(s, fmt="{:.1f}"):
        return med_range(s["median"], s["min"], s["max"], s["n"], fmt)

    fine_res = None
    head = ["object", "configuration", f"H % at {last:g} m ({st['mesh_resolution']} cells)"]
    rows = []
    for obj in st["objects"]:
        for strat, model in pairs:
            end, done = by.get((obj, strat, model, last)), by.get((obj, strat, model, None))
            if end is None or done is None:
                continue
            fine_res = done.get("fine_resolution", fine_res)
            rows.append(
                [obj, f"{strat} + {model}", cell(end["hausdorff_pct"])]
                + [
                    cell(done["fine_hausdorff_pct"]) if "fine_hausdorff_pct" in done else "-",
                    cell(done["fine_chamfer_pct"], "{:.2f}") if "fine_chamfer_pct" in done else "-",
                    cell(done["fine_floor_pct"]) if "fine_floor_pct" in done else "-",
                    cell(end["uncertainty"], "{:.2f}"),
                    f"{done['seeds'] if 'seeds' in done else end['seeds']}",
                    ", ".join(done.get("not_ok", [])) or "-",
                ]
            )
    head += [
        f"final H % ({fine_res} cells)",
        f"final C % ({fine_res} cells)",
        f"floor H % ({fine_res} cells)",
        f"U at {last:g} m",
        "seeds",
        "runs not ok",
    ]
    missing = data.get("missing_runs", [])
    what = (
        f"{', '.join(st['objects'])} x {', '.join(st['configs'])}, up to {st['seeds']} seeds "
        f"(the seeds column), {st['budget_m']:g} m, metric meshes at {st['mesh_resolution']} "
        f"cells and the final model at {fine_res} cells, {st['hausdorff_samples']} surface "
        f"samples, {st['dtype']}, {st['simulator']}; median [min, max]; "
        f"{len(missing)} runs not run"
    )
    return table(head, rows) + "\n\n" + settings_line(data, "shapes_fine.json", what)


def shape_claims(res: dict) -> str:
    """The paper's Fig. 3e/3f claims against the shape benchmark's medians: per object and
    sliding configuration, whether it is below both touch-probing baselines (random and active,
    under the paper's model) in U (Fig. 3e) and in Hausdorff (Fig. 3f) at each checkpoint from
    1 m on."""
    data = res["shapes.json"]
    st = data["settings"]
    cps = [t for t in st["checkpoints_m"] if t >= 1.0]
    by = _rows_by_key(data)
    rec = st.get("recommended", {})
    rec_pair = (rec.get("strategy"), rec.get("model"))
    pairs = [tuple(c.split(":")) for c in st.get("configs", [])] or [
        (s, m) for m in st["models"] for s in st["strategies"]
    ]
    sliding = [p for p in pairs if p[0] not in ("random_probe", "active_probe")]
    probes = ("random_probe", "active_probe")

    def med(obj, strat, model, t, field):
        r = by.get((obj, strat, model, t))
        return None if r is None else r[field]["median"]

    def verdict(obj, pair, t, field):
        a = med(obj, *pair, t, field)
        bs = [med(obj, p, "paper", t, field) for p in probes]
        if a is None or any(b is None for b in bs):
            return "-"
        return "yes" if all(a < b for b in bs) else "no"

    head = ["object", "configuration"]
    head += [f"U below both probes at {t:g} m" for t in cps]
    head += [f"H below both probes at {t:g} m" for t in cps]
    rows = []
    counts = {}
    for obj in st["objects"]:
        for pair in sliding:
            if (obj, *pair, cps[-1] if cps else None) not in by:
                continue
            u = [verdict(obj, pair, t, "uncertainty") for t in cps]
            h = [verdict(obj, pair, t, "hausdorff_m") for t in cps]
            name = f"{pair[0]} + {pair[1]}" + (" (recommended)" if pair == rec_pair else "")
            rows.append([obj, name, *u, *h])
            c = counts.setdefault(name, [0, 0, 0, 0])
            c[0] += u.count("yes")
            c[1] += len(u) - u.count("-")
            c[2] += h.count("yes")
            c[3] += len(h) - h.count("-")
    tally = "; ".join(
        f"{name}: U below both in {c[0]} of {c[1]}, Hausdorff below both in {c[2]} of {c[3]} "
        "(object, travel) cells"
        for name, c in counts.items()
    )
    return (
        table(head, rows)
        + "\n\n"
        + f"*From `benchmarks/results/shapes.json` (medians over {st['seeds']} seeds; the probes "
        f"under the paper's model). {tally}.*"
    )


def update_latency(res: dict) -> str:
    """GPIS core (``benchmarks/update_latency.py``): add vs the SciPy triangular-solve floor,
    refactorisation, add_many, remove; both dtypes; then the benchmark's own targets."""
    data = res["update_latency.json"]
    cfg, r = data["config"], data["results"]
    rows = []
    for u in r["updates"]:
        add, floor = u["add"]["timing"]["median"], u["scipy_solve"]["timing"]["median"]
        rows.append(
            [
                u["dtype"], str(u["n"]), str(u["capacity"]), seconds(add), seconds(floor),
                f"{add / floor:.1f}x", seconds(u["fit"]["timing"]["median"]),
                seconds(u["add_many"]["timing"]["median"]),
                seconds(u["remove_oldest"]["timing"]["median"]),
            ]
        )  # fmt: skip
    head = ["dtype", "n", "capacity", "add", "SciPy solve (floor)", "add / floor"]
    head += ["refactorise", f"add_many({cfg['k_many']})", "remove(0)"]
    big = [
        f"n = {b['n']} at capacity {b['capacity']}: {seconds(b['timing']['median'])} ({b['dtype']})"
        for b in r.get("add_big_capacity", [])
    ]
    targets = [
        f"{k}: {v['value']:.3g} (target {v['target']}, {v['result']})"
        for k, v in r.get("targets", {}).items()
        if v["result"] != "info" and "extract_mesh" not in k
    ]
    what = (
        f"median of {cfg['repeats']} repeats ({cfg['R']} chained adds), sizes "
        f"{', '.join(map(str, cfg['sizes']))}, points on a sphere of radius {cfg['radius']:g}"
    )
    out = table(head, rows) + "\n\n"
    out += "`add` on an oversized buffer: " + "; ".join(big) + ".\n"
    out += "Targets: " + "; ".join(targets) + ".\n\n"
    return out + settings_line(data, "update_latency.json", what)


def extract_mesh(res: dict) -> str:
    """``extract_mesh`` times (``benchmarks/update_latency.py``): geometry only and with the
    vertex variance, at 64 and 128 cells per axis; the breakdown at n = 2000."""
    data = res["update_latency.json"]
    r = data["results"]
    rows = []
    for m in r["mesh"]:
        if m["n"] not in (1024, 2000, 4096):
            continue
        cell = lambda k, m=m: seconds((m.get(k) or {}).get("timing", {}).get("median"))  # noqa: E731
        rows.append(
            [m["dtype"], str(m["n"]), str(m["res64_geometry"]["vertices"])]
            + [cell(k) for k in ("res64_geometry", "res64_variance")]
            + [cell(k) for k in ("res128_geometry", "res128_variance")]
        )
    head = ["dtype", "n", "vertices (64)", "64: geometry", "64: + variance"]
    head += ["128: geometry", "128: + variance"]
    parts = []
    for b in r.get("mesh_breakdown", []):
        parts.append(
            f"{b['dtype']}: grid {seconds(b['evaluate_grid']['median'])}, marching cubes "
            f"{seconds(b['marching_cubes']['median'])}, vertex normals "
            f"{seconds(b['evaluate_normals']['median'])}, vertex variance "
            f"{seconds(b['evaluate_variance']['median'])}"
        )
    targets = [
        f"{k}: {v['value']:.3g} s (target {v['target']}, {v['result']})"
        for k, v in r.get("targets", {}).items()
        if "extract_mesh" in k
    ]
    out = table(head, rows) + "\n\n"
    out += f"Breakdown at n = 2000, resolution 64 ({r['mesh_breakdown'][0]['vertices']} "
    out += "vertices): " + "; ".join(parts) + ".\n"
    out += "Targets: " + "; ".join(targets) + ".\n\n"
    what = "median of up to 3 calls after a first one, points on a sphere, bounds +-0.4 m"
    return out + settings_line(data, "update_latency.json", what)


LABELS = {
    "greedy": "greedy (eq. 28)",
    "global": "global (eq. 29)",
    "random_probe": "random touch probing",
    "active_probe": "active touch probing",
    "greedy_global": "greedy + global re-targeting (ours)",
}


def exploration(res: dict) -> str:
    """Strategy comparison (``benchmarks/exploration.py``): U and Hausdorff at each travel,
    median [min, max] over the seeds."""
    data = res["exploration.json"]
    comp = data["results"]["comparison"]
    out = []
    for shape, c in comp.items():
        travels = sorted({r["travel"] for r in c["table"]})
        strategies = list(dict.fromkeys(r["strategy"] for r in c["table"]))
        by = {(r["strategy"], r["travel"]): r for r in c["table"]}
        seeds = max(r["seeds"] for r in c["table"])
        head = ["strategy"] + [f"U at {t:g} m" for t in travels]
        head += [f"Hausdorff at {t:g} m" for t in travels]
        rows = []
        for s in strategies:
            cells = [LABELS.get(s, s)]
            for key, fmt in (("U", "{:.2f}"), ("H", "{:.3f}")):
                for t in travels:
                    r = by.get((s, t))
                    cells.append(
                        "-"
                        if r is None
                        else med_range(
                            r[f"{key}_median"], r[f"{key}_min"], r[f"{key}_max"], r["seeds"], fmt
                        )
                    )
            rows.append(cells)
        what = (
            f"{shape} (characteristic size {c['characteristic_size_m']:g} m), {seeds} seeds "
            f"(start directions of seeds 0-{seeds - 1}), travels "
            f"{', '.join(f'{t:g}' for t in travels)} m; U, Hausdorff [m]; median [min, max]; "
            "idealised simulator, float64; metric mesh resolution not recorded in the file"
        )
        out.append(table(head, rows) + "\n\n" + settings_line(data, "exploration.json", what))
    return "\n\n".join(out)


def normals_latency(res: dict) -> str:
    """One contact's update with and without normal rows (``benchmarks/normals.py``)."""
    data = res["normals.json"]
    lat = data["results"]["latency"]
    sizes = list(dict.fromkeys((r["n"], r["capacity"]) for r in lat))
    kinds = list(dict.fromkeys(r["update"] for r in lat))
    by = {(r["n"], r["update"]): r for r in lat}
    names = {"value (1 row)": "value (1 row)", "tangent (3 rows)": "+ tangent normal (3 rows)"}
    names["gradient (4 rows)"] = "+ full gradient (4 rows)"
    head = ["n", "capacity"] + [names.get(k, k) for k in kinds]
    rows = []
    for n, cap in sizes:
        cells = [str(n), str(cap)]
        for k in kinds:
            r = by[n, k]
            t = seconds(r["time"]["median"])
            cells.append(t if r["ratio"] == 1.0 else f"{t} ({r['ratio']:.2g}x)")
        rows.append(cells)
    what = "one update jitted and donated, median; float64"
    return table(head, rows) + "\n\n" + settings_line(data, "normals.json", what)


def _normals_exploration(data: dict, file: str, travels: tuple) -> str:
    runs = data["results"]["exploration"]
    last = travels[-1]
    head = ["shape, strategy, normals"] + [f"H at {t:g} m" for t in travels]
    head += [f"normal error at {last:g} m", f"U at {last:g} m", f"rows at {last:g} m"]
    rows, skipped = [], []
    for r in runs:
        if len(r["travel"]) < 2:  # a run that ended at its first checkpoint
            skipped.append(f"{r['strategy']}, {r['normals']}")
            continue
        at = lambda f, t, r=r: interp(r["travel"], r[f], t)  # noqa: E731
        normals = r["normals"] + (" (paper)" if r["normals"] == "none" else "")
        cells = [f"{r['shape']}, {r['strategy']}, {normals}"]
        cells += [num(at("hausdorff", t), "{:.3f}") for t in travels]
        ne = at("normal_error_deg", last)
        cells += ["-" if ne is None else f"{ne:.1f}°", num(at("uncertainty", last))]
        cells.append(str(r["n_rows"][-1]))
        rows.append(cells)
    budget = data.get("config", {}).get("budget")
    what = (
        f"seed 0, {budget:g} m, the idealised sensor reads the true normal at every contact; "
        "normal error = mean angle between the GP normal and the true normal at 4,000 "
        "true-surface samples; H [m] interpolated at the travels; float64"
    )
    if skipped:
        what += f"; left out (ended at the first checkpoint): {'; '.join(skipped)}"
    return table(head, rows) + "\n\n" + settings_line(data, file, what)


def normals_box(res: dict) -> str:
    """Exploring the box with normal observations (``benchmarks/normals.py``)."""
    return _normals_exploration(res["normals_box.json"], "normals_box.json", (1.0, 2.0, 4.0))


def normals_bowl(res: dict) -> str:
    """Exploring the bowl with normal observations (``benchmarks/normals.py --shapes bowl``)."""
    return _normals_exploration(res["normals_bowl.json"], "normals_bowl.json", (1.0, 2.0))


def rollout_throughput(res: dict) -> str:
    """Closed loop in MJX vs C MuJoCo (``benchmarks/rollout_throughput.py``): simulated seconds
    per wall second by batch size, compile time; the C loop's time shares."""
    data = res["rollout_throughput.json"]
    cfg, r = data["config"], data["results"]
    # each robot's section may come from its own run (``--robot arm``): its own settings
    own = {robot: r[robot].get("config", cfg) for robot in cfg["robots"]}
    batches = sorted({b for c in own.values() for b in c["batches"]})
    head = ["scene", "C MuJoCo seq"] + [f"MJX batch {b}" for b in batches]
    head += ["compile (MJX)"]
    rows, shares = [], []
    for robot in cfg["robots"]:
        x = r[robot]
        by = {m["batch"]: m for m in x["mjx"]}
        cells = [x["scene"], f"{x['c']['sim_s_per_s']:.1f}"]
        cells += [
            f"{by[b]['sim_s_per_s']:.1f} ({by[b]['speedup_vs_c']:.1f}x)" if b in by else "-"
            for b in batches
        ]
        comp = [m["lower_s"] + m["compile_s"] for m in x["mjx"]]
        cells.append(f"{min(comp):.0f}-{max(comp):.0f} s")
        rows.append(cells)
        c = x["c"]
        # the PD ran as jitted calls (older results) or as HostPD's NumPy between mj_step1/2
        host = "share_pd_host" in c
        pd_share = c["share_pd_host" if host else "share_pd_calls"]
        pd_us = c["pd_host_us_per_step" if host else "pd_call_us"]
        shares.append(
            [x["scene"]]
            + [f"{100 * c['share_mj_step']:.1f} %", f"{100 * pd_share:.1f} %"]
            + [f"{100 * c[k]:.1f} %" for k in ("share_ik_calls", "share_slow_calls")]
            + [f"{100 * c['share_python_glue']:.1f} %", f"{pd_us:.0f} us"]
        )
    shead = ["C loop: share of wall time", "mj_step", "1 kHz PD", "100 Hz IK calls"]
    shead += ["5 Hz GP calls", "Python glue", "one PD step"]
    parts = []
    for robot, c in own.items():
        dtype = "float64" if c.get("x64") else "float32"
        when = r[robot].get("started_utc", "")[:16].replace("T", " ")
        load = r[robot].get("load_average_start")
        parts.append(
            f"{r[robot]['scene']}: {c['duration']:g} s runs, MJX vmap batches "
            f"{', '.join(map(str, c['batches']))} vs {c['c_runs']} C MuJoCo runs one after "
            f"another, {dtype}"
            + (f", run {when} UTC" if when else "")
            + (f" at load {load[0]:.1f}" if load else "")
        )
    what = (
        "simulated seconds per wall second (same controller in both loops; compile = lower + "
        "compile); " + "; ".join(parts)
    )
    out = table(head, rows) + "\n\n" + table(shead, shares) + "\n\n"
    return out + settings_line(data, "rollout_throughput.json", what)


def streaming(res: dict) -> str:
    """Dense tactile streams (``benchmarks/streaming.py``): ingest rate, resident memory, the
    worst case, and the blended mesh against the exact model, per results file."""
    head = ["object, samples", "dtype", "samples/s", "frame median / max", "RSS first / last"]
    head += ["worst case per sample", "Hausdorff: stream / exact n = 5000", "targets"]
    rows, lines = [], []
    for file in STREAMING_FILES:
        if file not in res:
            continue
        data = res[file]
        cfg, r = data["config"], data["results"]
        acc = {a["dtype"]: a for a in r.get("accuracy", [])}
        targets = {t["dtype"]: t for t in r.get("targets", [])}
        for ing in r["ingest"]:
            dt = ing["dtype"]
            mem = ing["memory"]
            fs = ing["frame_seconds"]
            wc = ing.get("worst_case") or {}
            a = acc.get(dt)
            t = targets.get(dt, {})
            rows.append(
                [
                    f"{cfg['object'].split(' (')[0]}, {ing['samples']:,}",
                    dt,
                    f"{ing['samples_per_second']:,.0f}",
                    f"{seconds(fs['median'])} / {seconds(fs['max'])}",
                    f"{mem[0]['rss_bytes'] / 2**20:.0f} / {mem[-1]['rss_bytes'] / 2**20:.0f} MiB",
                    seconds(wc["per_sample_seconds"]) if wc else "-",
                    f"{1000 * a['hausdorff_true']:.1f} / {1000 * a['hausdorff_exact_model']:.1f} mm"
                    if a
                    else "-",
                    ", ".join(f"{k} {v}" for k, v in t.items() if k != "dtype") or "-",
                ]
            )
        what = (
            f"{cfg['samples']:,} samples in frames of {cfg['frame']} ({cfg['frames']}), "
            f"{cfg['cells_per_axis']}^3 cells of capacity {cfg['capacity']}, overlap "
            f"{cfg['overlap']:g}, spacing {cfg['spacing']:g} m, mesh resolution {cfg['resolution']}"
        )
        lines.append(settings_line(data, file, what))
    return table(head, rows) + "\n\n" + "\n\n".join(lines)


def update_scale(res: dict) -> str:
    """Updates whose cost follows n (``benchmarks/update_latency.py --scale-only``): add,
    remove and the greedy step at capacity 2n against the SciPy floor, with the targets."""
    data = res["update_latency_scale.json"]
    sc = data["results"]["scale"]
    med = lambda e, k: e[k]["timing"]["median"]  # noqa: E731
    head = ["dtype", "n", "capacity", "add", "SciPy solve (floor)", "add / floor"]
    head += ["add in lax.scan", "SciPy solve back to back", "scan / back to back"]
    head += ["remove(0)", "remove(0) / add", "add, then greedy step", "fused", "Hz (fused)"]
    head += ["factor copies"]
    rows = []
    for e in sc["entries"]:
        add, floor, rm = med(e, "add"), med(e, "scipy_solve"), med(e, "remove_oldest")
        step = med(e, "add_greedy")
        # results from before the fused step (strategies.add_and_greedy) have none
        fused = med(e, "add_greedy_fused") if "add_greedy_fused" in e else None
        # nor the in-loop add from before the lax.scan measurement
        scan = med(e, "add_scan") if "add_scan" in e else None
        hot = med(e, "scipy_solve_hot") if "scipy_solve_hot" in e else floor
        copies = sum(len(e[k].get("hlo_factor_copies", [])) for k in ("add", "remove_oldest"))
        rows.append(
            [e["dtype"], str(e["n"]), str(e["capacity"]), seconds(add), seconds(floor)]
            + [f"{add / floor:.2f}x"]
            + ([seconds(scan), seconds(hot), f"{scan / hot:.2f}x"] if scan else ["-"] * 3)
            + [seconds(rm), f"{rm / add:.2f}x", seconds(step)]
            + ([seconds(fused), f"{1 / fused:.0f}"] if fused else ["-", f"{1 / step:.0f}"])
            + [str(copies)]
        )
    big = "; ".join(
        f"n = {b['n']} at capacity {b['capacity']}: {seconds(med(b, 'add'))} ({b['dtype']})"
        for b in sc["big_capacity"]
    )
    targets = "; ".join(
        f"{k}: {v['value']:.3g} (target {v['target']}, {v['result']})"
        for k, v in sc["targets"].items()
    )
    e0 = sc["entries"][0]
    order = (
        "add, SciPy solve and remove(0) interleaved (one of each per round, the add n -> n + 1, "
        "the remove back), "
        if "interleaved" in e0
        else ""
    )
    what = (
        f"{order}median of {e0['repeats']} donated calls per cell, compile apart, "
        f"solves backend `{sc['backend']}`; fused: `strategies.add_and_greedy` (the add and the "
        "jets at the new contact from one solve); add in lax.scan: per add, "
        f"{e0.get('add_scan', {}).get('adds_per_call', '-')} adds in one donated jitted "
        "`lax.scan` (median over the calls), against the SciPy solve called back to back; "
        "factor copies: (cap, cap) copies in the "
        "compiled HLO of add and remove"
    )
    out = table(head, rows) + f"\n\n`add` in an oversized buffer: {big}.\n"
    out += f"Targets: {targets}.\n\n"
    return out + settings_line(data, "update_latency_scale.json", what)


def update_scale_sync(res: dict) -> str:
    """The scale section again with every call on the calling thread
    (``update_latency.py --scale-only --sync-dispatch``): the small-n cost of the hand-off to
    XLA's worker thread, against the default (asynchronous) run."""
    data = res["update_latency_scale_sync.json"]
    base = res["update_latency_scale.json"]["results"]["scale"]["entries"]
    med = lambda e, k: e[k]["timing"]["median"]  # noqa: E731
    by = {(e["dtype"], e["n"]): e for e in base}
    head = ["dtype", "n", "add (sync)", "add (default)", "SciPy solve (floor)", "add / floor"]
    head += ["empty call (sync)", "fused (sync)", "Hz (fused, sync)"]
    rows = []
    for e in data["results"]["scale"]["entries"]:
        add, floor = med(e, "add"), med(e, "scipy_solve")
        b = by.get((e["dtype"], e["n"]))
        rows.append(
            [e["dtype"], str(e["n"]), seconds(add), seconds(med(b, "add")) if b else "-"]
            + [seconds(floor), f"{add / floor:.2f}x", seconds(med(e, "dispatch"))]
            + [seconds(med(e, "add_greedy_fused")), f"{1 / med(e, 'add_greedy_fused'):.0f}"]
        )
    what = (
        "`jax_cpu_enable_async_dispatch=False`, otherwise the settings of the table above "
        "(its add in the default column, from `update_latency_scale.json`)"
    )
    return table(head, rows) + "\n\n" + settings_line(data, "update_latency_scale_sync.json", what)


def planning(res: dict) -> str:
    """Global re-plan and mesh-with-variance latency (``benchmarks/planning.py``): the paper's
    planner against the fast one, plan quality, ``extract_mesh`` settings, targets."""
    data = res["planning.json"]
    r = data["results"]
    head = ["n", "cells", "paper: re-plan", "fast: re-plan", "fast: mesh alone", "speed-up"]
    head += ["warped length fast / paper", "target variance fast / paper"]
    rows = []
    for e in r["replan"]:
        f, p, q = e["fast"], e["paper"], e["quality"]
        rows.append(
            [str(e["n"]), str(e["resolution"]), seconds(p["timing"]["median_s"])]
            + [seconds(f["timing"]["median_s"]), seconds(f["mesh_timing"]["median_s"])]
            + [f"{e['speedup']:.1f}x", f"{q['warped_length_ratio']:.4f}"]
            + [f"{q['target_variance_ratio']:.4f}"]
        )
    m = r["mesh5000"]
    mhead = [f"extract_mesh n = {m['n']}, resolution {m['resolution']}", "median", "CPU"]
    mhead += ["max relative error of the vertex variance"]
    mrows = []
    for name in ("exact", "lowrank", "planning", "geometry_only"):
        if name not in m:
            continue
        x = m[name]
        err = x.get("variance_max_rel_error")
        mrows.append(
            [name.replace("_", " "), seconds(x["timing"]["median_s"])]
            + [seconds(x["timing"]["median_cpu_s"]), "-" if err is None else f"{err:.1e}"]
        )
    targets = "; ".join(
        f"{k}: {seconds(v['value_s'])} (target {v['target_s']:g} s, {v['verdict']})"
        for k, v in r["targets"].items()
    )
    what = "medians of wall time (CPU time beside it), the box fitted to n contacts"
    out = table(head, rows) + "\n\n" + table(mhead, mrows) + f"\n\nTargets: {targets}.\n\n"
    return out + settings_line(data, "planning.json", what)


def mesh_sdf(res: dict) -> str:
    """The mesh SDF's grid path against its exact all-faces SDF (``benchmarks/mesh_sdf.py``)."""
    data = res["mesh_sdf.json"]
    cfg, objs = data["config"], data["results"]["objects"]
    head = ["object (x2.5)", "faces", "index build", "dtype", "grid path", "exact (all faces)"]
    head += ["speed-up", "max error within the band", "off the band / cell"]
    rows = []
    for name, o in objs.items():
        for dt, x in o["dtypes"].items():
            rows.append(
                [name, f"{o['faces']:,}", seconds(o["build_s"]), dt]
                + [seconds(x["grid_s"]["median"]), seconds(x["exact_s"]["median"])]
                + [f"{x['speedup']:.0f}x ({'PASS' if x['pass'] else 'MISS'})"]
                + [f"{x['max_err_in_band']:.1e}", f"{x['off_band_err_over_cell']:.2f}"]
            )
    o0 = next(iter(objs.values()))
    what = (
        f"median of {cfg['repeats']} batched calls on {cfg['n']} points (about half within the "
        f"band of {o0['band']:g} m), cell {o0['cell']:g} m, at most {o0['window']} candidate "
        f"faces a query; target speed-up {data['results']['target_speedup']:g}x"
    )
    return table(head, rows) + "\n\n" + settings_line(data, "mesh_sdf.json", what)


def peers(res: dict) -> str:
    """jaxgpis against other GP libraries (``benchmarks/peers.py``): add one observation and
    predict mean and variance at the queries, median, and the ratio to jaxgpis."""
    data = res["peers.json"]
    cfg, r = data["config"], data["results"]
    names = [p for p in ("jaxgpis", "tinygp", "sklearn", "numpy", "gpytorch")
             if p not in r["skipped"]]  # fmt: skip
    head = ["n"] + [{"numpy": "numpy/scipy refit"}.get(p, p) for p in names]
    rows = []
    for row in r["rows"]:
        cells = [str(row["n"])]
        for p in names:
            x = row.get(p)
            t = None if x is None else seconds(x["timing"]["median"])
            cells.append("-" if x is None else f"{t} ({x['ratio_to_jaxgpis']:.1f}x)")
        rows.append(cells)
    vers = ", ".join(f"{k} {v}" for k, v in r["versions"].items())
    what = (
        f"add one observation and predict mean and variance at {cfg['n_query']} points, paper's "
        f"kernel ({cfg['kernel']}, l = {cfg['l']:g}, sigma_n = {cfg['sigma_n']:g}), float64, one "
        f"BLAS thread; (ratio to jaxgpis); every peer's posterior within "
        f"{r['largest_difference_from_numpy']:.1e} of numpy's; {vers}"
    )
    return table(head, rows) + "\n\n" + settings_line(data, "peers.json", what)


def arm_bowl(res: dict) -> str:
    """The paper's robot experiment right way up (``benchmarks/arm_bowl.py``): exploration of
    the upright bowl by the arm, then the two normal-finding steps against the shortest path on
    the true surface."""
    data = res["arm_bowl.json"]
    cfg, r = data["config"], data["results"]
    ex, nf = r["exploration"], r["normal_finding"]
    head = ["phase", "status", "contact after first touch", "travel", "result"]
    rows = [
        [
            f"exploration, {cfg['explore_s']:g} s",
            ex["status"],
            f"{100 * ex['contact_fraction_after_first_touch']:.1f} %",
            f"{ex['travel']:.2f} m",
            f"{ex['contacts']} contacts, lowest tip {ex['tip_z_min']:.3f} m (z limit "
            f"{cfg['z_limit']:.3f} m), first impact {ex['impact_force']:.1f} N",
        ]
    ]
    runs = [("", nf)]
    if "normal_finding_after_exploration" in r:  # the paper's order, in one run
        after = r["normal_finding_after_exploration"]
        runs.append((f"after {after['explore_s']:g} s of exploration: ", after))
    for label, run in runs:
        for k, st in enumerate(run["steps"]):
            nd = ", ".join(f"{v:.2f}" for v in st["n_desired"])
            if st["found"]:
                res_ = (
                    f"found at {st['t']:.1f} s ({st.get('criterion') or 'threshold'}), a = "
                    f"{st['a']:.3f}, true cos {st['true_cos']:.3f}; geodesic "
                    f"{st['geodesic']:.3f} m: **{st['travel_over_geodesic']:.2f}x**"
                )
                travel = f"{st['travel']:.3f} m"
            else:
                res_, travel = "not found within the budget", "-"
            rows.append(
                [
                    f"{label}normal step {k + 1}, n_d = ({nd})",
                    run["status"],
                    f"{100 * run['contact_fraction_after_first_touch']:.1f} %",
                    travel,
                    res_,
                ]
            )
    what = (
        f"{cfg['bowl']}; arm home {cfg['home']}, approach along {cfg['start_direction']}; "
        f"{cfg['loop']}; normal-finding budget {cfg['normal_budget_s']:g} s"
    )
    best = []
    for label, run in runs:
        if "best_a_on_reachable_surface" in run:
            vals = ", ".join(
                f"n_d{k + 1} {b['max_a_on_surface']:.3f} (true cos there {b['true_cos_there']:.2f})"
                for k, b in enumerate(run["best_a_on_reachable_surface"])
            )
            best.append(f"{label or 'from the first contact: '}{vals}")
    extra = (
        "\n\nThe highest a(x) the run's final GPIS gives anywhere on the true surface the ball "
        "can touch (20,000 surface samples above the z limit): " + "; ".join(best) + "."
        if best
        else ""
    )
    return table(head, rows) + extra + "\n\n" + settings_line(data, "arm_bowl.json", what)


def shape_errors(res: dict) -> str:
    """Where a learned shape is wrong (``benchmarks/shape_errors.py``): the regions behind the
    Hausdorff error, in both directions, and whether the probe touched them."""
    data = res["shape_errors.json"]
    cfg = data["config"]

    def box(b):
        if b is None:
            return "-"
        lo, hi = b
        return ", ".join(f"{'xyz'[k]} [{lo[k]:.3f}, {hi[k]:.3f}]" for k in range(3))

    head = [
        "object, seed",
        "H % at the end",
        "missing (true samples)",
        "contacts within the tolerance of them",
        "spurious (mesh vertices)",
        "highest-variance vertex",
    ]
    rows = []
    for r in data["results"]["runs"]:
        if "missing" not in r:  # a run with no learned surface
            rows.append([f"{r['object']}, {r['seed']}", r["status"], "-", "-", "-", "-"])
            continue
        mi, sp, hv = r["missing"], r["spurious"], r["highest_variance_vertex"]
        rows.append(
            [
                f"{r['object']}, {r['seed']}",
                f"{r['hausdorff_pct']:.1f}",
                f"{mi['count']} of {mi['of']}: {box(mi.get('bbox'))}",
                f"{mi.get('contacts_within_tolerance', 0)} of {r['contacts']}",
                f"{sp['count']} of {sp['of']}: {box(sp.get('bbox'))}",
                f"{tuple(round(v, 3) for v in hv['at'])}: {hv['variance']:.3f} (median "
                f"{hv['median_vertex_variance']:.4f})",
            ]
        )
    what = (
        f"strategy {cfg['strategy']}, model {cfg['model'] or 'the config default'}, "
        f"{cfg['budget']:g} m, seeds "
        f"{', '.join(map(str, cfg['seeds']))}; tolerance {100 * cfg['tolerance']:g} % of the "
        f"diagonal; metric mesh at {cfg['mesh_resolution']} cells, "
        f"{cfg['hausdorff_samples']} true-surface samples; float64"
    )
    return table(head, rows) + "\n\n" + settings_line(data, "shape_errors.json", what)


def physics_impacts(res: dict) -> str:
    """First-contact impacts over 8 approach directions (``benchmarks/physics_impacts.py``),
    with and without the slow-down near the predicted surface."""
    data = res["physics_impacts.json"]
    head = ["robot", "slow-down", "worst first impact / f_max", "within 2 f_max", "statuses"]
    rows = []
    for r in data["results"]["runs"]:
        sts = r["status"]
        counts = {s: sts.count(s) for s in dict.fromkeys(sts)}
        rows.append(
            [
                r["robot"],
                f"{r['v_contact']:g} m/s within {r['slow_distance']:g} m"
                if r["slow_down"]
                else "off",
                f"{r['max_impact_over_f_max']:.2f}x (f_max {r['f_max']:g} N)",
                "yes" if r["all_within_2_f_max"] else "no",
                ", ".join(f"{n} {s}" for s, n in counts.items()),
            ]
        )
    what = (
        f"{data['config']['directions']} approach directions per robot, filtered force, "
        f"float{'64' if data['config']['x64'] else '32'}"
    )
    return table(head, rows) + "\n\n" + settings_line(data, "physics_impacts.json", what)


def physics_vs_ideal(res: dict) -> str:
    """Exploration in the MJX physics loop next to the idealised simulator on the box
    (``benchmarks/physics_vs_ideal.py``): median U and Hausdorff at the same travels."""
    data = res["physics_vs_ideal.json"]
    cfg, rows_in = data["config"], data["results"]["table"]
    cps = cfg["checkpoints_m"]
    head = ["world", "strategy"] + [f"U at {c:g} m" for c in cps]
    head += [f"H at {c:g} m (cm)" for c in cps]
    rows = []
    for world in dict.fromkeys(r["world"] for r in rows_in):
        for strat in dict.fromkeys(r["strategy"] for r in rows_in):
            rs = {
                r["travel_m"]: r for r in rows_in if (r["world"], r["strategy"]) == (world, strat)
            }
            if not rs:
                continue

            def cell(c, field, fmt, rs=rs):
                if c not in rs or not rs[c]["runs"]:
                    return "-"
                few = rs[c]["runs"] < cfg["seeds"]  # the other runs ended before this travel
                return num(rs[c][field], fmt) + (f" ({rs[c]['runs']} run)" if few else "")

            rows.append(
                [world, strat]
                + [cell(c, "U_median", "{:.2f}") for c in cps]
                + [cell(c, "hausdorff_cm", "{:.1f}") for c in cps]
            )
    statuses = sorted({f"{r['world'].split()[0]} {r['strategy']} seed {r['seed']}: {r['status']}"
                       for r in data["results"]["runs"] if r["status"] != "ok"})  # fmt: skip
    what = (
        f"{cfg['shape']}, {cfg['model']}, {cfg['seeds']} seeds, {cfg['budget_m']:g} m; "
        f"{cfg['physics']}; metric meshes at {cfg['resolution']} cells, "
        f"{cfg['hausdorff_samples']} samples; median over seeds"
        + (f"; not ok: {', '.join(statuses)}" if statuses else "")
    )
    return table(head, rows) + "\n\n" + settings_line(data, "physics_vs_ideal.json", what)


#: the streaming results files, in the README's order
STREAMING_FILES = ("streaming.json", "streaming_box.json", "streaming_1m.json")


#: README section name -> (results files it reads, builder)
SECTIONS: dict[str, tuple[tuple[str, ...], Callable[[dict], str]]] = {
    "shapes": (("shapes.json",), shapes),
    "shape_claims": (("shapes.json",), shape_claims),
    "shapes_fine": (("shapes_fine.json",), shapes_fine),
    "shapes_8m": (("shapes_8m.json",), lambda res: shapes(res, "shapes_8m.json")),
    "shapes_x1": (("shapes_x1.json", "shapes_8m.json"), shapes_scale),
    "update_latency": (("update_latency.json",), update_latency),
    "update_scale": (("update_latency_scale.json",), update_scale),
    "update_scale_sync": (
        ("update_latency_scale_sync.json", "update_latency_scale.json"),
        update_scale_sync,
    ),
    "extract_mesh": (("update_latency.json",), extract_mesh),
    "exploration": (("exploration.json",), exploration),
    "normals_latency": (("normals.json",), normals_latency),
    "normals_box": (("normals_box.json",), normals_box),
    "normals_bowl": (("normals_bowl.json",), normals_bowl),
    "rollout_throughput": (("rollout_throughput.json",), rollout_throughput),
    "streaming": (STREAMING_FILES, streaming),
    "planning": (("planning.json",), planning),
    "mesh_sdf": (("mesh_sdf.json",), mesh_sdf),
    "peers": (("peers.json",), peers),
    "arm_bowl": (("arm_bowl.json",), arm_bowl),
    "physics_impacts": (("physics_impacts.json",), physics_impacts),
    "physics_vs_ideal": (("physics_vs_ideal.json",), physics_vs_ideal),
    "shape_errors": (("shape_errors.json",), shape_errors),
}


# ----------------------------------------------------------------------------------------------
# the README


def section(name: str, results: Path = RESULTS) -> str:
    """The generated markdown of one section (without the markers)."""
    if name not in SECTIONS:
        raise KeyError(f"unknown section {name!r}; known: {', '.join(SECTIONS)}")
    files, build = SECTIONS[name]
    res = {}
    for f in files:
        try:
            res[f] = json.loads((results / f).read_text())
        except (OSError, ValueError) as e:
            raise SystemExit(f"report.py: cannot read {results / f}: {e}") from None
    return build(res)


def render(text: str, results: Path = RESULTS) -> str:
    """``text`` (the README) with every marked section regenerated.

    Raises:
        SystemExit: an unknown section name, or a section of :data:`SECTIONS` without markers.
    """
    found = []

    def repl(m: re.Match) -> str:
        found.append(m["name"])
        body = section(m["name"], results)
        return f"{m.group(1)}{body}\n{m.group(4)}"

    out = MARKER.sub(repl, text)
    missing = sorted(set(SECTIONS) - set(found))
    if missing:
        raise SystemExit(f"report.py: no markers for {', '.join(missing)} in the README")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if the README differs")
    ap.add_argument("--print", dest="show", metavar="SECTION", help="print one section")
    ap.add_argument("--readme", type=Path, default=README)
    ap.add_argument("--results", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    if args.show:
        print(section(args.show, args.results))
        return 0
    old = args.readme.read_text()
    new = render(old, args.results)
    if args.check:
        if new == old:
            print(f"report.py: the tables of {args.readme} match {args.results}")
            return 0
        sys.stdout.writelines(
            difflib.unified_diff(
                old.splitlines(True), new.splitlines(True), "README.md", "generated"
            )
        )
        print(
            f"report.py: the tables of {args.readme} differ from {args.results}: run "
            "`python benchmarks/report.py` and commit the README",
            file=sys.stderr,
        )
        return 1
    if new != old:
        atomic_write(args.readme, new)
        print(f"report.py: rewrote the tables of {args.readme}")
    else:
        print(f"report.py: {args.readme} is up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
