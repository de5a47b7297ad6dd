"""Latency of the GPIS updates against a refactorisation and the BLAS floor, plus predict and mesh.

Run from the repository root::

    .venv/bin/python benchmarks/update_latency.py            # full run, ~20 min on 2 cores
    .venv/bin/python benchmarks/update_latency.py --quick    # n = 256, 512, 1024 only, < 2 min
    .venv/bin/python benchmarks/update_latency.py --scale-only   # the scale section, ~5 min
    .venv/bin/python benchmarks/update_latency.py --scale-only --sync-dispatch   # the same,
        # every call on the calling thread (update_latency_scale_sync.json)
    .venv/bin/python benchmarks/update_latency.py --out /tmp/ul.json

The scale section (``_update_scale.py``, first in a full run) judges the targets of issue 12 at
n = 512, 2048, 5000 with capacity 2n in both dtypes: ``add`` against the SciPy floor, ``remove``
against ``add``, the GP update plus the greedy direction in Hz, and the cost at a large capacity.

For n in 256 ... 4096 and float32/float64 it measures, on a GPIS fitted to n points of a sphere
(radius 0.25):

* ``add`` as an update loop runs it: ``jax.jit(jaxgpis.add, donate_argnums=0)`` with the
  returned state fed back in, R adds from n to n + R - 1 (median per add), at capacity
  ``default_capacity(n + R)``; and at n = 256 and 1024 with capacity 4096, to show that the cost
  follows the capacity (the library's answer is ``ensure_capacity``, which grows geometrically);
* ``add_many`` of 16 points, ``remove`` of the oldest (index 0: the whole trailing block is
  updated) and of the newest point, all jitted with the state donated; each call gets a fresh
  copy of the state at exactly n (copied outside the timed region);
* ``fit`` jitted (Cholesky of the n x n G plus building the state), the full refactorisation;
* ``scipy.linalg.solve_triangular`` with a Fortran-ordered n x n factor (the practical floor),
  and the same at the capacity (the padded factor the library really solves with);
* ``predict`` of 10,000 points (jitted);
* ``extract_mesh`` at resolution 64 and 128 (bounds [-0.4, 0.4]^3), geometry only and with the
  vertex variance, for n <= 2048, n = 2000 (the target) and n = 4096 (resolution 128 skipped
  there when the estimate exceeds 60 s).

Compile time is measured apart, with ``jax.jit(f).lower(...).compile()``. It also searches the
compiled HLO of the donated ``add`` (and of ``add_many``/``remove``) for a copy or transpose of
the (cap, cap) factor. Results: tables on stdout, JSON in ``benchmarks/results/``.
"""

from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import _update_scale  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402
from _common import (  # noqa: E402
    Bench,
    Timing,
    block,
    compile_seconds,
    fmt_seconds,
    hlo_aliased_params,
    hlo_big_copies,
    hlo_op_summary,
    loglog_slope,
    print_table,
    time_calls,
    time_chain,
)
from skimage import measure  # noqa: E402

import jaxgpis as gp  # noqa: E402

RADIUS = 0.25
BOUNDS = np.array([[-0.4] * 3, [0.4] * 3])
N_PREDICT = 10_000
K_MANY = 16
BIG_CAP = 4096
MESH_TARGET_N = 2000
MESH_SKIP_S = 60.0

TARGETS = {  # the targets, all for float64
    "add_vs_refactor": 50.0,  # fit / add >= 50 at n = 2048
    "add_vs_scipy": 2.5,  # add / scipy solve <= 2.5 at n = 2048
    "growth_exponent": (1.7, 2.3),  # log-log slope of add time against n, "about 2"
    "mesh64_geometry_s": 0.3,  # extract_mesh at n = 2000, resolution 64
    "mesh64_variance_s": 1.0,
}


def sphere_points(n: int, seed: int) -> np.ndarray:
    P = np.random.default_rng(seed).normal(size=(n, 3))
    return RADIUS * P / np.linalg.norm(P, axis=1, keepdims=True)


def copy_state(state: gp.GPISState) -> gp.GPISState:
    """Fresh device buffers (for a function that donates its input)."""
    return jax.tree.map(jnp.copy, state)


class Runner:
    def __init__(self, args, bench: Bench):
        self.args = args
        self.bench = bench
        self.quick = args.quick
        self.params = gp.GPISParams()
        self.fit_ = jax.jit(gp.fit, static_argnames="capacity")
        self.add_ = jax.jit(gp.add, donate_argnums=0)
        self.add_many_ = jax.jit(gp.add_many, donate_argnums=0)
        self.remove_ = jax.jit(gp.remove, donate_argnums=0)
        self.predict_ = jax.jit(gp.predict)
        self.R = 24 if self.quick else 32
        self.reps = 5 if self.quick else 10

    # -- helpers ---------------------------------------------------------------------------

    def data(self, n: int, extra: int, dtype):
        P = sphere_points(n + extra, seed=n).astype(dtype)
        return P, np.zeros(n + extra, dtype)

    def fit_state(self, P, y, n: int, cap: int) -> gp.GPISState:
        state = block(self.fit_(self.params, jnp.asarray(P[:n]), jnp.asarray(y[:n]), capacity=cap))
        if int(state.status) != gp.Status.OK or int(state.n) != n:
            raise RuntimeError(f"fit failed at n={n}: status {int(state.status)}")
        return state

    def add_chain(self, base: gp.GPISState, P, y, n: int) -> tuple[Timing, dict]:
        """Warm up on a copy, then time R chained donated adds from exactly n."""
        R = self.R
        xs = [(jnp.asarray(P[n + i]), jnp.asarray(y[n + i])) for i in range(R)]
        lo, co, compiled = compile_seconds(self.add_, copy_state(base), *xs[0])
        hlo = compiled.as_text()
        warm = copy_state(base)
        for i in range(3):
            warm = block(self.add_(warm, *xs[i]))
        del warm
        timing, state = time_chain(self.add_, copy_state(base), xs)
        if int(state.n) != n + R or int(state.n_rejected) != 0:
            raise RuntimeError(f"add chain at n={n}: n={int(state.n)}, status {int(state.status)}")
        cap = base.capacity
        info = {
            "compile_s": lo + co,
            "lower_s": lo,
            "hlo_factor_copies": hlo_big_copies(hlo, (cap, cap)),
            "hlo_input_output_alias": hlo_aliased_params(hlo),
        }
        return timing, info

    def donated_calls(self, fn, base, extra_args, reps) -> tuple[Timing, float]:
        """Compile time and median of ``fn(copy_of_base, *extra_args)`` over fresh copies."""
        lo, co, compiled = compile_seconds(fn, copy_state(base), *extra_args)
        timing = time_calls(
            fn, repeats=reps, warmup=2, setup=lambda: (copy_state(base), *extra_args)
        )
        return timing, lo + co, compiled.as_text()

    # -- one (dtype, n) --------------------------------------------------------------------

    def updates(self, n: int, dtype) -> dict:
        b = self.bench
        tag = f"n={n} {np.dtype(dtype).name}"
        R = self.R
        P, y = self.data(n, R + K_MANY, dtype)
        cap = gp.default_capacity(n + R)
        out: dict = {"n": n, "dtype": np.dtype(dtype).name, "capacity": cap, "R": R}

        fit_reps = 3 if (n >= 4096 or self.quick) else 5
        b.progress(f"{tag}: fit (compile + {fit_reps} runs), capacity {cap}")
        Xj, yj = jnp.asarray(P[:n]), jnp.asarray(y[:n])
        lo, co, _ = compile_seconds(self.fit_, self.params, Xj, yj, capacity=cap)
        fit_t = time_calls(
            lambda: self.fit_(self.params, Xj, yj, capacity=cap),
            repeats=fit_reps,
            warmup=1,
        )
        out["fit"] = {"timing": fit_t, "compile_s": lo + co}
        base = self.fit_state(P, y, n, cap)

        b.progress(f"{tag}: add x{R} chained (donated)")
        add_t, info = self.add_chain(base, P, y, n)
        out["add"] = {"timing": add_t, **info}

        b.progress(f"{tag}: add_many({K_MANY}), remove(0), remove(n-1)")
        Xm, ym = jnp.asarray(P[n + R : n + R + K_MANY]), jnp.asarray(y[n + R : n + R + K_MANY])
        reps = 5 if n >= 4096 else self.reps
        t, c, hlo = self.donated_calls(self.add_many_, base, (Xm, ym), reps)
        out["add_many"] = {
            "k": K_MANY,
            "timing": t,
            "compile_s": c,
            "hlo_factor_copies": hlo_big_copies(hlo, (cap, cap)),
        }
        for name, i in (("remove_oldest", 0), ("remove_newest", n - 1)):
            t, c, hlo = self.donated_calls(self.remove_, base, (jnp.int32(i),), reps)
            out[name] = {
                "index": i,
                "timing": t,
                "compile_s": c,
                "hlo_factor_copies": hlo_big_copies(hlo, (cap, cap)),
            }

        b.progress(f"{tag}: scipy solve_triangular at n and at the capacity")
        Lt = np.asarray(base.Lt)
        rhs = np.random.default_rng(1).normal(size=cap).astype(dtype)
        for name, m in (("scipy_solve", n), ("scipy_solve_cap", cap)):
            L = np.asfortranarray(Lt[:m, :m].T)
            v = rhs[:m].copy()
            out[name] = {
                "size": m,
                "timing": time_calls(
                    lambda L=L, v=v: scipy.linalg.solve_triangular(
                        L, v, lower=True, check_finite=False
                    ),
                    repeats=200,
                    warmup=5,
                    max_seconds=1.0 if self.quick else 2.0,
                ),
            }

        b.progress(f"{tag}: predict {N_PREDICT} points")
        Xq = jnp.asarray(
            np.random.default_rng(2).uniform(BOUNDS[0], BOUNDS[1], (N_PREDICT, 3)).astype(dtype)
        )
        lo, co, _ = compile_seconds(self.predict_, base, Xq)
        out["predict"] = {
            "m": N_PREDICT,
            "timing": time_calls(
                self.predict_,
                (base, Xq),
                repeats=5,
                warmup=1,
                max_seconds=1.0 if self.quick else 4.0,
            ),
            "compile_s": lo + co,
        }
        b.check_load(tag)
        self.base = base  # reused by the mesh benchmark
        return out

    def add_big_capacity(self, n: int, dtype) -> dict:
        tag = f"n={n} {np.dtype(dtype).name}"
        self.bench.progress(f"{tag}: add x{self.R} chained at capacity {BIG_CAP}")
        P, y = self.data(n, self.R + K_MANY, dtype)
        base = self.fit_state(P, y, n, BIG_CAP)
        t, info = self.add_chain(base, P, y, n)
        return {"n": n, "dtype": np.dtype(dtype).name, "capacity": BIG_CAP, "timing": t, **info}

    # -- extract_mesh ----------------------------------------------------------------------

    def mesh(self, state: gp.GPISState, n: int, dtype, ref: dict | None) -> dict:
        tag = f"n={n} {np.dtype(dtype).name}"
        out: dict = {"n": n, "dtype": np.dtype(dtype).name, "capacity": state.capacity}
        resolutions = (64,) if self.quick else (64, 128)
        for res in resolutions:
            for with_var in (False, True):
                key = f"res{res}_{'variance' if with_var else 'geometry'}"
                if ref is not None and res == 128:
                    # t128(n) ~ t64(n) * t128(ref) / t64(ref)
                    kind = key.split("_", 1)[1]
                    t64, r64, r128 = (
                        _t(out.get(f"res64_{kind}")),
                        _t(ref.get(f"res64_{kind}")),
                        _t(ref.get(key)),
                    )
                    est = None if None in (t64, r64, r128) else t64 * r128 / r64
                    if est is not None and est > MESH_SKIP_S:
                        self.bench.progress(
                            f"{tag}: extract_mesh {key} skipped (estimated {est:.0f} s "
                            f"> {MESH_SKIP_S:.0f} s)"
                        )
                        out[key] = {"skipped": True, "estimated_s": est}
                        continue
                self.bench.progress(f"{tag}: extract_mesh {key}")
                # the first call compiles the chunk kernels (once per capacity and dtype)
                t0 = time.perf_counter()
                m = gp.extract_mesh(state, BOUNDS, res, with_variance=with_var)
                first = time.perf_counter() - t0
                reps = 0 if first > 20 else (1 if (first > 5 or res == 128) else 3)
                if self.quick:
                    reps = min(reps, 1)
                timing = (
                    time_calls(
                        lambda res=res, with_var=with_var: gp.extract_mesh(
                            state, BOUNDS, res, with_variance=with_var
                        ),
                        repeats=reps,
                        warmup=0,
                    )
                    if reps
                    else Timing.of([first])
                )
                r = np.linalg.norm(m.vertices, axis=1)
                out[key] = {
                    "first_call_s": first,
                    "timing": timing,
                    "timing_is_first_call": reps == 0,
                    "vertices": len(m.vertices),
                    "faces": len(m.faces),
                    "radius_error_max": float(np.abs(r - RADIUS).max()) if len(r) else None,
                }
        return out

    def mesh_breakdown(self, state: gp.GPISState, dtype) -> dict:
        """Where the time of ``extract_mesh(res 64)`` goes, with the public building blocks.

        ``evaluate_mean``/``evaluate_normals`` each call ``weights(state)`` eagerly (one per
        refinement level of ``evaluate_grid`` plus one for the normals), so its eager and jitted
        costs are both reported.
        """
        tag = f"n={state.n} {np.dtype(dtype).name}"
        self.bench.progress(f"{tag}: extract_mesh res 64 breakdown")
        reps = 1 if self.quick else 2
        w_jit = jax.jit(gp.weights)
        out = {
            "weights_eager": time_calls(gp.weights, (state,), repeats=3, warmup=1),
            "weights_jit": time_calls(w_jit, (state,), repeats=5, warmup=1),
        }
        grid = {}

        def run_grid():
            grid["values"], grid["axes"] = gp.evaluate_grid(state, BOUNDS, 64)

        out["evaluate_grid"] = time_calls(run_grid, repeats=reps, warmup=0)
        axes = grid["axes"]
        spacing = tuple(float(a[1] - a[0]) for a in axes)
        mc = {}

        def run_mc():
            mc["v"] = measure.marching_cubes(grid["values"], level=0.0, spacing=spacing)[0]

        out["marching_cubes"] = time_calls(run_mc, repeats=reps, warmup=0)
        verts = (mc["v"] + np.array([a[0] for a in axes])).astype(state.dtype)
        out["vertices"] = len(verts)
        out["evaluate_normals"] = time_calls(
            gp.evaluate_normals, (state, verts), repeats=reps, warmup=0
        )
        out["evaluate_variance"] = time_calls(
            gp.evaluate_variance, (state, verts), repeats=reps, warmup=0
        )
        return {"n": int(state.n), "dtype": np.dtype(dtype).name, **out}

    def mesh_sizes(self, sizes, dtype):
        targets = {MESH_TARGET_N} if (dtype == np.float64 or not self.quick) else set()
        ns = sorted({n for n in sizes if n <= 2048} | targets)
        return ns + ([4096] if 4096 in sizes else [])


# ----------------------------------------------------------------------------------------------
# reporting


def _t(entry) -> float | None:
    if isinstance(entry, Timing):
        return entry.median
    if entry is None or entry.get("skipped"):
        return None
    return entry["timing"].median


def _ratio(a, b) -> str:
    return "-" if a is None or b is None or b == 0 else f"{a / b:.3g}x"


def report(results: dict) -> dict:
    upd = results["updates"]
    rows = []
    for e in upd:
        add = _t(e["add"])
        rows.append(
            {
                "dtype": e["dtype"],
                "n": e["n"],
                "cap": e["capacity"],
                "add": fmt_seconds(add),
                "add min": fmt_seconds(e["add"]["timing"].min),
                f"add_many{K_MANY}": fmt_seconds(_t(e["add_many"])),
                "rm[0]": fmt_seconds(_t(e["remove_oldest"])),
                "rm[n-1]": fmt_seconds(_t(e["remove_newest"])),
                "fit": fmt_seconds(_t(e["fit"])),
                "fit min": fmt_seconds(e["fit"]["timing"].min),
                "scipy(n)": fmt_seconds(_t(e["scipy_solve"])),
                "scipy(cap)": fmt_seconds(_t(e["scipy_solve_cap"])),
                "fit/add": _ratio(_t(e["fit"]), add),
                "add/scipy(n)": _ratio(add, _t(e["scipy_solve"])),
                "add/scipy(cap)": _ratio(add, _t(e["scipy_solve_cap"])),
                "add spread": f"{100 * e['add']['timing'].spread:.0f}%",
            }
        )
    cols = list(rows[0])
    print()
    print_table(rows, cols, "Update latency (median; add = per add over a chained, donated loop)")

    rows = [
        {
            "dtype": e["dtype"],
            "n": e["n"],
            "cap": e["capacity"],
            "predict 10k": fmt_seconds(_t(e["predict"])),
            "compile add": fmt_seconds(e["add"]["compile_s"]),
            "add_many": fmt_seconds(e["add_many"]["compile_s"]),
            "remove": fmt_seconds(e["remove_oldest"]["compile_s"]),
            "fit": fmt_seconds(e["fit"]["compile_s"]),
            "predict": fmt_seconds(e["predict"]["compile_s"]),
            "(cap,cap) copies in HLO: add/add_many/rm": "/".join(
                str(len(e[k]["hlo_factor_copies"])) for k in ("add", "add_many", "remove_oldest")
            ),
        }
        for e in upd
    ]
    print()
    print_table(rows, list(rows[0]), "Predict (10,000 points) and compile times")

    big = results["add_big_capacity"]
    if big:
        rows = []
        for e in big:
            ref = next(u for u in upd if u["n"] == e["n"] and u["dtype"] == e["dtype"])
            rows.append(
                {
                    "dtype": e["dtype"],
                    "n": e["n"],
                    "cap": e["capacity"],
                    "add": fmt_seconds(_t(e)),
                    "small cap": ref["capacity"],
                    "add (small cap)": fmt_seconds(_t(ref["add"])),
                    "time ratio": _ratio(_t(e), _t(ref["add"])),
                    "cap^2 ratio": f"{(e['capacity'] / ref['capacity']) ** 2:.3g}x",
                }
            )
        print()
        print_table(
            rows,
            list(rows[0]),
            "add cost follows the capacity, not n (fixed buffers are solved in full; grow them "
            "with jaxgpis.ensure_capacity, which doubles)",
        )

    mesh = results["mesh"]
    if mesh:
        rows = []
        for e in mesh:
            row = {"dtype": e["dtype"], "n": e["n"], "cap": e["capacity"]}
            for res in (64, 128):
                g, v = e.get(f"res{res}_geometry"), e.get(f"res{res}_variance")
                row[f"{res} geometry"] = "skip" if g and g.get("skipped") else fmt_seconds(_t(g))
                row[f"{res} +variance"] = "skip" if v and v.get("skipped") else fmt_seconds(_t(v))
                src = g if g and not g.get("skipped") else v
                row[f"{res} verts"] = src["vertices"] if src and not src.get("skipped") else None
            rows.append(row)
        print()
        print_table(rows, list(rows[0]), "extract_mesh (bounds [-0.4, 0.4]^3, sphere r = 0.25)")

    if results["mesh_breakdown"]:
        rows = []
        for e in results["mesh_breakdown"]:
            rows.append(
                {
                    "dtype": e["dtype"],
                    "n": e["n"],
                    "verts": e["vertices"],
                    "evaluate_grid": fmt_seconds(_t(e["evaluate_grid"])),
                    "marching_cubes": fmt_seconds(_t(e["marching_cubes"])),
                    "normals": fmt_seconds(_t(e["evaluate_normals"])),
                    "variance": fmt_seconds(_t(e["evaluate_variance"])),
                    "weights eager": fmt_seconds(_t(e["weights_eager"])),
                    "weights jit": fmt_seconds(_t(e["weights_jit"])),
                }
            )
        print()
        print_table(
            rows,
            list(rows[0]),
            "extract_mesh res 64 breakdown (grid and normals each include eager weights() calls)",
        )

    return targets(results)


def targets(results: dict) -> dict:
    upd = results["updates"]
    rows, summary = [], {}

    def get(n, dtype):
        return next((u for u in upd if u["n"] == n and u["dtype"] == dtype), None)

    for dtype in ("float64", "float32"):
        judged = dtype == "float64"
        e = get(2048, dtype)
        if e is not None:
            add = _t(e["add"])
            val = _t(e["fit"]) / add
            rows.append(_target_row("fit / add at n=2048", dtype, val, ">= 50x", val >= 50, judged))
            val = e["fit"]["timing"].min / add
            rows.append(
                _target_row("fit (fastest run) / add at n=2048", dtype, val, "", None, False)
            )
            val = add / _t(e["scipy_solve"])
            ok = val <= TARGETS["add_vs_scipy"]
            rows.append(
                _target_row("add / scipy solve at n=2048", dtype, val, "<= 2.5x", ok, judged)
            )
            val = add / _t(e["scipy_solve_cap"])
            rows.append(
                _target_row("add / scipy solve at cap (n=2048)", dtype, val, "", None, False)
            )
        pts = sorted((u["n"], _t(u["add"]), u["capacity"]) for u in upd if u["dtype"] == dtype)
        if len(pts) >= 2:
            ns, ts, caps = zip(*pts, strict=True)
            lo, hi = TARGETS["growth_exponent"]
            s = loglog_slope(ns, ts)
            label = f"add growth exponent vs n ({ns[0]}-{ns[-1]})"
            rows.append(_target_row(label, dtype, s, "~2 (1.7-2.3)", lo <= s <= hi, judged))
            s2 = loglog_slope(caps, ts)
            rows.append(_target_row("add growth exponent vs capacity", dtype, s2, "", None, False))
        m = next(
            (x for x in results["mesh"] if x["n"] == MESH_TARGET_N and x["dtype"] == dtype), None
        )
        if m is not None:
            for key, tgt in (("res64_geometry", 0.3), ("res64_variance", 1.0)):
                val = _t(m.get(key))
                if val is not None:
                    rows.append(
                        _target_row(
                            f"extract_mesh n=2000 {key}",
                            dtype,
                            val,
                            f"< {tgt} s",
                            val < tgt,
                            judged,
                        )
                    )
    for r in rows:
        summary[f"{r['metric']} [{r['dtype']}]"] = {
            "value": r["_value"],
            "target": r["target"],
            "result": r["result"],
        }
    print()
    print_table(
        rows,
        ["metric", "dtype", "value", "target", "result"],
        "Targets (judged for float64; float32 shown for information)",
    )
    return summary


def _target_row(metric, dtype, value, target, ok, judged) -> dict:
    if ok is None or not target:
        result = "info"
    elif judged:
        result = "PASS" if ok else "MISS"
    else:
        result = "(pass)" if ok else "(miss)"
    if "mesh" in metric:
        shown = fmt_seconds(value)
    elif "exponent" in metric:
        shown = f"{value:.2f}"
    else:
        shown = f"{value:.3g}x"
    return {
        "metric": metric,
        "dtype": dtype,
        "value": shown,
        "target": target or "-",
        "result": result,
        "_value": value,
    }


def hlo_summary(results: dict) -> None:
    print()
    found = [
        (e["dtype"], e["n"], k, e[k]["hlo_factor_copies"])
        for e in results["updates"]
        + [{"dtype": b["dtype"], "n": b["n"], "add": b} for b in results["add_big_capacity"]]
        for k in ("add", "add_many", "remove_oldest")
        if k in e and e[k]["hlo_factor_copies"]
    ]
    add_found = [f for f in found if f[2] == "add"]
    print(
        "HLO check, donated add: "
        + (
            "copy/transpose of the (cap, cap) factor FOUND in "
            + ", ".join(f"{d} n={n}" for d, n, _, _ in add_found)
            if add_found
            else "no copy or transpose of the (cap, cap) factor in any compiled add"
        ),
        flush=True,
    )
    alias = results["updates"][0]["add"]["hlo_input_output_alias"]
    # state leaves flatten as X, y, Lt, ...: output 2 must alias parameter 2 for an in-place add
    print(
        "  donated add: the factor Lt (output 2) is "
        + (
            "aliased to its input buffer (updated in place)"
            if "{2}: (2, " in alias
            else "NOT aliased to its input buffer"
        )
        + f"; {alias.count('may-alias')} of the outputs alias inputs",
        flush=True,
    )
    for kind in ("add_many", "remove_oldest"):
        cases = [(d, n, hits) for d, n, k, hits in found if k == kind]
        if not cases:
            print(f"  {kind}: no (cap, cap) copy or transpose", flush=True)
            continue
        counts = sorted({len(h) for _, _, h in cases})
        ops = "; ".join(sorted({hlo_op_summary(h) for _, _, hits in cases for h in hits}))
        print(
            f"  {kind}: {'/'.join(map(str, counts))} (cap, cap) copy/transpose per compiled "
            f"function in {len(cases)} case(s): {ops}",
            flush=True,
        )


# ----------------------------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="n = 256, 512, 1024, fewer repeats")
    ap.add_argument(
        "--out",
        default=None,
        help="JSON output path (default: benchmarks/results/update_latency.json, or "
        "update_latency_scale.json with --scale-only)",
    )
    ap.add_argument("--scale-only", action="store_true", help="only the scale section")
    ap.add_argument(
        "--scale-sizes",
        default=",".join(map(str, _update_scale.SIZES)),
        help="n of the scale section (capacity 2n), comma-separated",
    )
    ap.add_argument("--scale-repeats", type=int, default=32, help="calls per median (>= 20)")
    ap.add_argument(
        "--sync-dispatch",
        action="store_true",
        help="run every call on the calling thread (jax_cpu_enable_async_dispatch=False: no "
        "hand-off to XLA's worker thread); with --scale-only, default output "
        "update_latency_scale_sync.json",
    )
    args = ap.parse_args(argv)
    if args.sync_dispatch:
        # before the first computation: the CPU client reads it when it dispatches
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    results_dir = Path(__file__).resolve().parent / "results"
    if args.out is None:
        name = "update_latency_scale.json" if args.scale_only else "update_latency.json"
        if args.sync_dispatch:
            name = name.replace(".json", "_sync.json")
        args.out = str(results_dir / name)
    sizes = [256, 512, 1024] if args.quick else [256, 512, 1024, 2048, 4096]
    dtypes = [np.float64, np.float32]
    scale_sizes = tuple(int(s) for s in args.scale_sizes.split(","))
    bench = Bench(
        "update_latency",
        quick=args.quick,
        sizes=sizes,
        k_many=K_MANY,
        scale_only=args.scale_only,
        scale_sizes=scale_sizes,
        scale_repeats=args.scale_repeats,
        sync_dispatch=args.sync_dispatch,
    )
    warnings.filterwarnings("ignore", message="Some donated buffers were not usable")
    scale = _update_scale.run(bench, scale_sizes, args.scale_repeats)
    if args.scale_only:
        bench.finish({"scale": scale}, args.out)
        for w in bench.warnings:
            print(w, flush=True)
        return 0
    run = Runner(args, bench)
    results: dict = {
        "scale": scale,
        "updates": [],
        "add_big_capacity": [],
        "mesh": [],
        "mesh_breakdown": [],
    }
    bench.config.update(R=run.R, repeats=run.reps, bounds=BOUNDS.tolist(), radius=RADIUS)

    for dtype in dtypes:
        mesh_ns = run.mesh_sizes(sizes, dtype)
        for n in sorted(set(sizes) | set(mesh_ns)):
            base = None
            if n in sizes:
                results["updates"].append(run.updates(n, dtype))
                base = run.base
            if n in (256, 1024):
                results["add_big_capacity"].append(run.add_big_capacity(n, dtype))
            if n in mesh_ns:
                if base is None:
                    P, y = run.data(n, 0, dtype)
                    base = run.fit_state(P, y, n, gp.default_capacity(n + run.R))
                results["mesh"].append(run.mesh(base, n, dtype, _mesh_reference(results, n, dtype)))
                if n == MESH_TARGET_N:
                    results["mesh_breakdown"].append(run.mesh_breakdown(base, dtype))
            del base
            run.base = None

    summary = report(results)
    hlo_summary(results)
    results["targets"] = summary
    bench.finish(results, args.out)
    for w in bench.warnings:
        print(w, flush=True)
    return 0


def _mesh_reference(results: dict, n: int, dtype) -> dict | None:
    """For n = 4096: the mesh entry of the largest smaller n with resolution-128 timings."""
    if n < 4096:
        return None
    name = np.dtype(dtype).name
    prev = [m for m in results["mesh"] if m["dtype"] == name and m["n"] < n]
    prev = [m for m in prev if _t(m.get("res128_geometry")) is not None]
    return max(prev, key=lambda m: m["n"]) if prev else None


if __name__ == "__main__":
    raise SystemExit(main())
