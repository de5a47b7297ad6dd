"""The scale section of ``update_latency.py``: updates whose cost follows n (issue 12, part 1).

For n = 512, 2048, 5000 at capacity 2n, float64 and float32, on a GPIS fitted to n points of a
sphere, it times (each a median over ``repeats`` >= 20 calls, compile time apart):

* ``add`` (``jax.jit(gp.add, donate_argnums=0)``), the SciPy floor
  (``scipy.linalg.solve_triangular`` on the Fortran-ordered n x n factor with one right-hand
  side, the issue's floor), BLAS ``?trsv`` itself (information) and ``remove`` of the oldest
  observation (index 0: the whole trailing block is updated), interleaved: one of each per
  round, the add taking n to n + 1 and the remove back, so the ratios compare calls made within
  milliseconds of each other (this machine's speed drifts between sections by up to 2x);
* ``remove`` of the newest observation, a chain of donated calls from n + R + 2;
* the GP update plus the greedy direction (eq. 28) at the new contact, one donated jitted step:
  fused (:func:`jaxgpis.strategies.add_and_greedy`: the add and the jets at the new point from
  one solve -- the target's number) and apart (``add`` then
  :func:`jaxgpis.strategies.greedy_direction`, two passes over the factor); the greedy
  direction alone, and through the generic autodiff path (three solves), for comparison;
* ``add`` at n = 512 in a buffer of 8192: the cost follows n, not the capacity;
* the dispatch floor: a donated jitted call on the same state that does no work (what any
  jitted update called from Python costs at least);
* ``add`` inside a jitted loop: ``SCAN_K`` adds in one donated ``lax.scan``, per add (what an
  add costs where the dispatch is paid once per loop, as in a user's jitted exploration loop),
  against the SciPy floor called back to back (both find their factor in cache);
* float32 against float64 at each n, interleaved: one add of each dtype per round, on two
  states of the same points (the target's ratio).

The compiled HLO of the donated add, remove and step is searched for a copy or transpose of the
(cap, cap) factor. Targets (the issue's): add <= 2x the SciPy floor, float32 add no slower than
float64, update + greedy (fused) >= 100 Hz at n = 5000, remove <= 3x add.
"""

from __future__ import annotations

import subprocess
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
from _common import (
    Bench,
    Timing,
    block,
    compile_seconds,
    fmt_seconds,
    hlo_aliased_params,
    hlo_big_copies,
    print_table,
    time_calls,
    time_chain,
)
from scipy.linalg import blas

import jaxgpis as gp
from jaxgpis import strategies
from jaxgpis.acquisition import variance as variance_acquisition
from jaxgpis.gpis import triangular

SIZES = (512, 2048, 5000)
BIG_CAP = 8192
TARGETS = {"add_vs_scipy": 2.0, "step_hz": 100.0, "remove_vs_add": 3.0}
SCAN_K = 16  # adds per jitted lax.scan call in the in-loop measurement


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _sphere(n: int, seed: int) -> np.ndarray:
    P = np.random.default_rng(seed).normal(size=(n, 3))
    return 0.25 * P / np.linalg.norm(P, axis=1, keepdims=True)


def _step(state, x, y):
    state = gp.add(state, x, y)
    return state, strategies.greedy_direction(state, x)


def _touch(state, x, y):
    # a donated call that reads its inputs and changes one scalar of the state: the fixed cost
    # of dispatching a jitted update of this pytree (no solve)
    bump = (0 * x[0] + 0 * y).astype(jnp.int32)
    return state._replace(n_rejected=state.n_rejected + bump)


def _scan_adds(state, X, Y):
    # SCAN_K adds in one jitted loop: the dispatch is paid once per call, not per add
    def body(s, xy):
        return gp.add(s, xy[0], xy[1]), None

    return jax.lax.scan(body, state, (X, Y))[0]


def _scan_remove_newest(state, k):
    # undo k adds (newest first), to run the next timed loop from the same n
    def body(s, _):
        return gp.remove(s, s.n - 1), None

    return jax.lax.scan(body, state, None, length=k)[0]


def _generic_greedy(state, x):
    # the autodiff path: jax.grad of the variance and gpis.normal (three solves)
    return strategies.greedy_direction(state, x, lambda s, x: variance_acquisition(s, x))


class Scale:
    def __init__(self, bench: Bench, repeats: int):
        self.bench = bench
        self.R = repeats
        self.fit = jax.jit(gp.fit, static_argnames="capacity")
        self.add = jax.jit(gp.add, donate_argnums=0)
        self.remove = jax.jit(gp.remove, donate_argnums=0)
        self.step = jax.jit(_step, donate_argnums=0)
        self.fused = jax.jit(strategies.add_and_greedy, donate_argnums=0)
        self.touch = jax.jit(_touch, donate_argnums=0)
        self.scan_adds = jax.jit(_scan_adds, donate_argnums=0)
        self.scan_undo = jax.jit(_scan_remove_newest, donate_argnums=0, static_argnums=1)
        self.greedy = jax.jit(strategies.greedy_direction)
        self.generic = jax.jit(_generic_greedy)

    def state(self, P, n, cap, dtype):
        X = jnp.asarray(P[:n], dtype)
        s = block(self.fit(gp.GPISParams(), X, jnp.zeros(n, dtype), capacity=cap))
        if int(s.status) != gp.Status.OK:
            raise RuntimeError(f"fit failed at n={n}")
        return s

    def one(self, n: int, dtype, cap: int | None = None) -> dict:
        b, R = self.bench, self.R
        cap = 2 * n if cap is None else cap
        name = np.dtype(dtype).name
        tag = f"n={n} cap={cap} {name}"
        P = _sphere(n + 4 * R + 10, seed=n).astype(dtype)
        out: dict = {"n": n, "capacity": cap, "dtype": name, "repeats": R}
        y0 = jnp.asarray(0.0, dtype)
        xs = [(jnp.asarray(P[n + k]), y0) for k in range(4 * R + 10)]
        # xs[0 : R + 2]: the interleaved adds; [R + 2 : 2 R + 4] the step chains; [2 R + 4 : ..
        # + SCAN_K] the scan; [3 R + 8 : 4 R + 10] the refill before the remove chain
        state = self.state(P, n, cap, dtype)
        lo, co, compiled = compile_seconds(self.add, state, *xs[0])
        hlo = compiled.as_text()
        del compiled
        out["add"] = {
            "compile_s": lo + co,
            "hlo_factor_copies": hlo_big_copies(hlo, (cap, cap)),
            "hlo_alias": hlo_aliased_params(hlo),
        }
        if cap != 2 * n:  # the oversized buffer: the add chain alone
            b.progress(f"{tag}: add x{R} chained (donated)")
            state = block(self.add(state, *xs[0]))
            state = block(self.add(state, *xs[1]))
            timing, state = time_chain(self.add, state, xs[2 : R + 2])
            if int(state.n) != n + R + 2 or int(state.n_rejected) != 0:
                raise RuntimeError(f"{tag}: add chain ended at n={int(state.n)}")
            out["add"]["timing"] = timing
            return out

        # add, the SciPy floor, BLAS trsv and remove(0) interleaved, one of each per round, so
        # that the ratios compare calls made within milliseconds of each other (on a shared
        # machine the speed drifts between sections by up to 2x). The floor solves the factor of
        # the same n (copied to a Fortran array first); add goes n -> n + 1, remove(0) back.
        b.progress(f"{tag}: add, SciPy floor, trsv, remove(0) interleaved x{R} (donated)")
        Lf = np.asfortranarray(np.asarray(state.Lt)[:n, :n].T)
        v = np.random.default_rng(1).normal(size=n).astype(dtype)
        trsv = blas.dtrsv if dtype == np.float64 else blas.strsv
        floor = lambda: scipy.linalg.solve_triangular(Lf, v, lower=True, check_finite=False)  # noqa: E731
        lo_r, co_r, compiled = compile_seconds(self.remove, state, jnp.int32(0))
        hlo_r = compiled.as_text()
        del compiled
        i0 = jnp.int32(0)
        times: dict = {"add": [], "scipy_solve": [], "blas_trsv": [], "remove_oldest": []}
        for k in range(R + 2):
            t0 = time.perf_counter()
            state = block(self.add(state, *xs[k]))
            t1 = time.perf_counter()
            floor()
            t2 = time.perf_counter()
            trsv(Lf, v, lower=1)
            t3 = time.perf_counter()
            state = block(self.remove(state, i0))
            t4 = time.perf_counter()
            if k >= 2:  # two warm-up rounds
                for key, t in zip(times, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                    times[key].append(t)
        if int(state.n) != n or int(state.n_rejected) != 0:
            raise RuntimeError(f"{tag}: the interleaved rounds ended at n={int(state.n)}")
        out["add"]["timing"] = Timing.of(times["add"])
        out["scipy_solve"] = {"timing": Timing.of(times["scipy_solve"])}
        out["blas_trsv"] = {"timing": Timing.of(times["blas_trsv"])}
        out["remove_oldest"] = {
            "timing": Timing.of(times["remove_oldest"]),
            "n_range": [n + 1, n],
            "compile_s": lo_r + co_r,
            "hlo_factor_copies": hlo_big_copies(hlo_r, (cap, cap)),
            "hlo_alias": hlo_aliased_params(hlo_r),
        }
        out["interleaved"] = "add, SciPy solve, trsv, remove(0) alternated, one each per round"
        # the floor back to back (its factor stays in cache from one call to the next): the
        # reference of the adds back to back inside one lax.scan below
        out["scipy_solve_hot"] = {"timing": time_calls(floor, repeats=max(R, 50), warmup=3)}
        # the dispatch floor: the same donated call pattern without any work
        state = block(self.touch(state, *xs[0]))
        timing, state = time_chain(self.touch, state, xs[2 : R + 2])
        out["dispatch"] = {"timing": timing}

        # add inside a jitted loop: SCAN_K adds per donated lax.scan call, per add; each timed
        # loop starts at the same n (the previous loop's adds removed again, untimed)
        b.progress(f"{tag}: add in lax.scan, {SCAN_K} per call, x{max(R // 4, 8)}")
        K = SCAN_K
        X = jnp.stack([x for x, _ in xs[2 * R + 4 : 2 * R + 4 + K]])  # points no chain uses
        Y = jnp.zeros(K, dtype)
        n0 = int(state.n)
        lo, co, _ = compile_seconds(self.scan_adds, state, X, Y)
        state = block(self.scan_undo(block(self.scan_adds(state, X, Y)), K))
        times = []
        for _ in range(max(R // 4, 8)):
            t0 = time.perf_counter()
            state = block(self.scan_adds(state, X, Y))
            times.append((time.perf_counter() - t0) / K)
            if int(state.n) != n0 + K or int(state.n_rejected) != 0:
                raise RuntimeError(f"{tag}: a scan of {K} adds ended at n={int(state.n)}")
            state = block(self.scan_undo(state, K))
        out["add_scan"] = {
            "timing": Timing.of(times),
            "adds_per_call": K,
            "n_range": [n0, n0 + K - 1],
            "compile_s": lo + co,
        }

        # the newest removed, from n + R + 2 back to n (refilled first, untimed)
        for x, y in xs[3 * R + 8 : 4 * R + 10]:
            state = self.add(state, x, y)
        state = block(state)
        b.progress(f"{tag}: remove_newest x{R} chained (donated)")
        times = []
        for k in range(R + 2):
            i = jnp.int32(int(state.n) - 1)
            t0 = time.perf_counter()
            state = block(self.remove(state, i))
            if k >= 2:
                times.append(time.perf_counter() - t0)
        out["remove_newest"] = {
            "timing": Timing.of(times),
            "n_range": [int(state.n) + R, int(state.n) + 1],
            "compile_s": lo_r + co_r,
        }
        # apart, then fused, on the same points: each chain adds R + 2 observations and
        # removes them again after, so both run at the same n
        for label, fn in (("add_greedy", self.step), ("add_greedy_fused", self.fused)):
            b.progress(f"{tag}: {label.replace('_', ' ')} x{R} chained (donated)")
            n0 = int(state.n)
            lo, co, compiled = compile_seconds(fn, state, *xs[R + 2])
            hlo = compiled.as_text()
            del compiled
            state, _ = block(fn(state, *xs[R + 2]))
            state, _ = block(fn(state, *xs[R + 3]))
            times, dirs = [], []
            for k in range(R):
                t0 = time.perf_counter()
                state, d = block(fn(state, *xs[R + 4 + k]))
                times.append(time.perf_counter() - t0)
                dirs.append(np.asarray(d))
            out[label] = {
                "timing": Timing.of(times),
                "n_range": [int(state.n) - R, int(state.n) - 1],
                "compile_s": lo + co,
                "direction_norm_median": float(np.median(np.linalg.norm(dirs, axis=1))),
                "hlo_factor_copies": hlo_big_copies(hlo, (cap, cap)),
            }
            out[label]["_dirs"] = dirs
            while int(state.n) > n0:  # back to where the chain started (newest first)
                state = block(self.remove(state, jnp.int32(int(state.n) - 1)))
        # the same steps, the same directions (up to rounding): the fused step is the same thing
        apart, fused = out["add_greedy"].pop("_dirs"), out["add_greedy_fused"].pop("_dirs")
        out["add_greedy_fused"]["max_direction_difference"] = float(
            np.max(np.abs(np.asarray(apart) - np.asarray(fused)))
        )
        x = xs[0][0]
        for label, fn in (("greedy", self.greedy), ("greedy_autodiff", self.generic)):
            b.progress(f"{tag}: {label} alone")
            lo, co, _ = compile_seconds(fn, state, x)
            out[label] = {
                "timing": time_calls(fn, (state, x), repeats=R, warmup=2),
                "compile_s": lo + co,
            }
        del state
        b.check_load(tag)
        return out

    def dtypes(self, n: int) -> dict:
        """float32 against float64 at the same n, interleaved: one donated add (then an untimed
        remove(0) back to n) of each dtype per round, on two states of the same points, so the
        ratio compares calls made within a millisecond of each other."""
        b, R = self.bench, self.R
        b.progress(f"n={n}: float32 and float64 adds interleaved x{R}")
        P = _sphere(n + R + 2, seed=n)
        states, xs = {}, {}
        for dtype in (np.float64, np.float32):
            states[dtype] = self.state(P.astype(dtype), n, 2 * n, dtype)
            xs[dtype] = [jnp.asarray(P[n + k].astype(dtype)) for k in range(R + 2)]
        times: dict = {np.float64: [], np.float32: []}
        i0 = jnp.int32(0)
        for k in range(R + 2):
            for dtype in (np.float64, np.float32):
                y = jnp.asarray(0.0, dtype)
                t0 = time.perf_counter()
                states[dtype] = block(self.add(states[dtype], xs[dtype][k], y))
                t = time.perf_counter() - t0
                states[dtype] = block(self.remove(states[dtype], i0))
                if k >= 2:
                    times[dtype].append(t)
        for dtype, s in states.items():
            if int(s.n) != n or int(s.n_rejected) != 0:
                raise RuntimeError(f"n={n} {np.dtype(dtype).name}: interleaved adds ended badly")
        return {
            "n": n,
            "float64": {"timing": Timing.of(times[np.float64])},
            "float32": {"timing": Timing.of(times[np.float32])},
        }


def run(bench: Bench, sizes=SIZES, repeats: int = 32) -> dict:
    scale = Scale(bench, repeats)
    res: dict = {
        "backend": triangular.backend(),
        "uptime_start": uptime(),
        "entries": [],
        "big_capacity": [],
    }
    for dtype in (np.float64, np.float32):
        for n in sizes:
            res["entries"].append(scale.one(n, dtype))
        res["big_capacity"].append(scale.one(min(sizes), dtype, cap=BIG_CAP))
    res["dtypes"] = [scale.dtypes(n) for n in sizes]
    res["uptime_end"] = uptime()
    res["targets"] = report(res)
    return res


def _t(e) -> float | None:
    return None if e is None else e["timing"].median


def report(res: dict) -> dict:
    rows = []
    for e in res["entries"]:
        add, sp = _t(e["add"]), _t(e["scipy_solve"])
        rows.append(
            {
                "dtype": e["dtype"],
                "n": e["n"],
                "cap": e["capacity"],
                "add": fmt_seconds(add),
                "scipy": fmt_seconds(sp),
                "trsv": fmt_seconds(_t(e["blas_trsv"])),
                "add/scipy": f"{add / sp:.2f}x",
                "add/trsv": f"{add / _t(e['blas_trsv']):.2f}x",
                "add in scan": fmt_seconds(_t(e.get("add_scan"))),
                "scipy b2b": fmt_seconds(_t(e.get("scipy_solve_hot"))),
                "rm[0]": fmt_seconds(_t(e["remove_oldest"])),
                "rm[n-1]": fmt_seconds(_t(e["remove_newest"])),
                "rm[0]/add": f"{_t(e['remove_oldest']) / add:.2f}x",
                "add+greedy": fmt_seconds(_t(e["add_greedy"])),
                "fused": fmt_seconds(_t(e["add_greedy_fused"])),
                "Hz (fused)": f"{1 / _t(e['add_greedy_fused']):.0f}",
                "greedy": fmt_seconds(_t(e["greedy"])),
                "greedy autodiff": fmt_seconds(_t(e["greedy_autodiff"])),
                "compile add": fmt_seconds(e["add"]["compile_s"]),
                "(cap,cap) copies add/rm/step": "/".join(
                    str(len(e[k]["hlo_factor_copies"]))
                    for k in ("add", "remove_oldest", "add_greedy_fused")
                ),
            }
        )
    print()
    print_table(
        rows,
        list(rows[0]),
        f"Updates at capacity 2n ({res['backend']} solves; "
        f"medians of {res['entries'][0]['repeats']} calls)",
    )
    rows = []
    for e in res["big_capacity"]:
        ref = next(u for u in res["entries"] if u["n"] == e["n"] and u["dtype"] == e["dtype"])
        rows.append(
            {
                "dtype": e["dtype"],
                "n": e["n"],
                "add at cap 2n": fmt_seconds(_t(ref["add"])),
                f"add at cap {e['capacity']}": fmt_seconds(_t(e["add"])),
                "ratio": f"{_t(e['add']) / _t(ref['add']):.2f}x",
                "cap^2 ratio": f"{(e['capacity'] / ref['capacity']) ** 2:.0f}x",
            }
        )
    print()
    print_table(rows, list(rows[0]), "The cost follows n, not the capacity")

    summary, rows = {}, []

    def target(metric, dtype, value, shown, goal, ok):
        summary[f"{metric} [{dtype}]"] = {"value": value, "target": goal, "result": ok}
        rows.append(
            {"metric": metric, "dtype": dtype, "value": shown, "target": goal, "result": ok}
        )

    by = {(e["n"], e["dtype"]): e for e in res["entries"]}
    for dtype in ("float64", "float32"):
        for n in sorted({e["n"] for e in res["entries"]}):
            e = by[(n, dtype)]
            r = _t(e["add"]) / _t(e["scipy_solve"])
            ok = "PASS" if r <= TARGETS["add_vs_scipy"] else "MISS"
            target(f"add / SciPy floor, n={n}", dtype, r, f"{r:.2f}x", "<= 2x", ok)
            if "add_scan" in e:  # the same add inside a jitted loop (dispatch paid per loop),
                # against the floor called back to back as well
                r = _t(e["add_scan"]) / _t(e.get("scipy_solve_hot", e["scipy_solve"]))
                ok = "PASS" if r <= TARGETS["add_vs_scipy"] else "MISS"
                label = f"(add in a jitted lax.scan / SciPy floor back to back), n={n}"
                target(label, dtype, r, f"{r:.2f}x", "<= 2x", ok)
            if "dispatch" in e:  # a jitted call that does nothing, against the same floor
                r = _t(e["dispatch"]) / _t(e["scipy_solve"])
                label = f"(empty donated jitted call / SciPy floor), n={n}"
                target(label, dtype, r, f"{r:.2f}x", "-", "info")
            r = _t(e["remove_oldest"]) / _t(e["add"])
            ok = "PASS" if r <= TARGETS["remove_vs_add"] else "MISS"
            target(f"remove(0) / add, n={n}", dtype, r, f"{r:.2f}x", "<= 3x", ok)
        n = max(e["n"] for e in res["entries"])
        hz = 1 / _t(by[(n, dtype)]["add_greedy_fused"])
        ok = "PASS" if hz >= TARGETS["step_hz"] else "MISS"
        target(f"add + greedy direction, n={n}", dtype, hz, f"{hz:.0f} Hz", ">= 100 Hz", ok)
        hz = 1 / _t(by[(n, dtype)]["add_greedy"])
        target(f"(apart: add, then greedy), n={n}", dtype, hz, f"{hz:.0f} Hz", "-", "info")
        # the floor of one pass: BLAS trsv, the add's own floor
        hz = 1 / _t(by[(n, dtype)]["blas_trsv"])
        label = f"(one trsv: the floor of any update), n={n}"
        target(label, dtype, hz, f"{hz:.0f} Hz", "-", "info")
    duel = {d["n"]: d for d in res.get("dtypes", [])}
    for n in sorted({e["n"] for e in res["entries"]}):
        if n in duel:  # the two dtypes interleaved (older results: from their own sections)
            r = _t(duel[n]["float32"]) / _t(duel[n]["float64"])
        else:
            r = _t(by[(n, "float32")]["add"]) / _t(by[(n, "float64")]["add"])
        ok = "PASS" if r <= 1.0 else "MISS"
        target(f"float32 add / float64 add, n={n}", "both", r, f"{r:.2f}x", "<= 1x", ok)
    print()
    print_table(rows, ["metric", "dtype", "value", "target", "result"], "Targets (issue 12)")
    return summary
