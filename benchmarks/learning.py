"""Hyperparameter learning: time to fit, and fixed (paper) against fitted hyperparameters.

Run from the repository root::

    .venv/bin/python benchmarks/learning.py              # fit times, n = 500, 1000, 2000
    .venv/bin/python benchmarks/learning.py --quick      # n = 500, 1000, fewer repeats
    .venv/bin/python benchmarks/learning.py --compare    # + the fixed-vs-fitted study (minutes)

**Fit times.** Data: ``n`` draws of a 3-D squared-exponential GP (``l = 0.3``, ``sigma = 0.1``)
at uniform points of the unit cube; the fit starts at ``l = 0.6``, ``sigma = 0.4``. For
float64 and float32 it times :func:`jaxgpis.learn.fit_hyperparameters` with L-BFGS (to its
default tolerance) and with Adam (a fixed number of steps, ``tol = 0``), compile time apart
(first call minus the median), the median over repeats, plus one LML value-and-gradient evaluation
(the unit of work: one Cholesky and one ``G^{-1}``).

**Fixed vs fitted** (``--compare``). For the box and the bowl, ``explore(shape, strategy,
budget=2.0, key=0)`` with the paper's hyperparameters (``greedy`` and ``random_probe``) gathers
the data; on the same data it compares the GPIS with the paper's ``l = 0.2, sigma_n = 0.3`` and
with L-BFGS-fitted values (default bounds, and with the noise kept >= 0.05), and scans a small
``(l, sigma_n)`` grid for the LML and the Hausdorff distance. The uncertainty measure (eq. 8) is
reported raw and divided by the prior variance ``k(x, x) = 1/l`` of the IMQ kernel (the raw value
is not comparable across length scales). Finally it explores again *with* the fitted values.

Results: tables on stdout, JSON in ``benchmarks/results/learning.json`` (and
``learning_compare.json``). OpenBLAS runs single-threaded unless ``OPENBLAS_NUM_THREADS`` is set.
"""

from __future__ import annotations

import os

# Multi-threaded OpenBLAS (which NumPy, SciPy and XLA:CPU's LAPACK calls all use here) degrades
# 10-60x when other jobs share the two cores: one thread gives stable timings. Set before the
# first import of numpy; an explicit OPENBLAS_NUM_THREADS in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import Bench, fmt_seconds, print_table, time_calls  # noqa: E402

import jaxgpis  # noqa: E402
from jaxgpis import learn  # noqa: E402
from jaxgpis.kernels import cross_covariance  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
TRUE = (0.3, 0.1)
INIT = jaxgpis.GPISParams(0.6, 0.4, 0.0, "se")


def gp_data(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(n, 3)`` uniform points and one draw ``y ~ N(0, K + sigma^2 I)`` of the SE GP."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(0.0, 1.0, (n, 3))
    K = np.asarray(cross_covariance(INIT.kernel_fn, jnp.asarray(X), jnp.asarray(X), TRUE[0]))
    L = np.linalg.cholesky(K + TRUE[1] ** 2 * np.eye(n))
    return X, L @ rng.standard_normal(n)


# ----------------------------------------------------------------------------------------------
# fit times


def time_fits(bench: Bench, sizes, dtypes, repeats: dict, adam_steps: int) -> list[dict]:
    rows = []
    for n in sizes:
        X64, y64 = gp_data(n)
        for dt in dtypes:
            X, y = jnp.asarray(X64, dt), jnp.asarray(y64, dt)
            p0 = INIT.cast(dt)
            vg = jax.jit(jax.value_and_grad(learn.log_marginal_likelihood))
            t_vg = time_calls(vg, (p0, X, y), repeats=repeats[n], warmup=1)
            for opt in ("lbfgs", "adam"):
                kw = dict(steps=adam_steps, tol=0.0) if opt == "adam" else {}
                bench.progress(f"n={n} {jnp.dtype(dt).name} {opt} ...")
                bench.check_load(f"n={n} {opt}")
                fn = lambda X, y, p0=p0, opt=opt, kw=kw: learn.fit_hyperparameters(  # noqa: E731
                    (X, y), init=p0, optimizer=opt, **kw
                )
                t0 = time.perf_counter()  # first call: compile + one run
                p, res = jax.block_until_ready(fn(X, y))
                first = time.perf_counter() - t0
                t = time_calls(fn, (X, y), repeats=repeats[n], warmup=0)
                comp = max(first - t.median, 0.0)
                rows.append(
                    {
                        "n": n,
                        "dtype": jnp.dtype(dt).name,
                        "optimizer": opt,
                        "compile_s": comp,
                        "fit": t,
                        "steps": int(res.steps),
                        "per_step_s": t.median / max(int(res.steps), 1),
                        "lml_grad": t_vg,
                        "converged": bool(res.converged),
                        "length_scale": float(p.length_scale),
                        "noise": float(p.noise),
                    }
                )
                bench.progress(
                    f"  fit {fmt_seconds(t.median)} ({int(res.steps)} steps), compile "
                    f"{fmt_seconds(comp)}, LML+grad {fmt_seconds(t_vg.median)}, "
                    f"l={float(p.length_scale):.3f} sigma={float(p.noise):.3f}"
                )
    return rows


# ----------------------------------------------------------------------------------------------
# fixed vs fitted


def _surface_metrics(state, shape, bounds, res: int = 40) -> dict:
    mesh = jaxgpis.extract_mesh(state, bounds, res)
    if mesh.is_empty:
        return {"hausdorff": float("nan"), "uncertainty": float("nan"), "u_rel": float("nan")}
    U = jaxgpis.surface_average(mesh.vertices, mesh.faces, mesh.variance)
    k0 = float(state.params.kernel_fn(jnp.zeros(3), jnp.zeros(3), state.params.length_scale))
    return {
        "hausdorff": jaxgpis.metrics.hausdorff(mesh, shape),
        "chamfer": jaxgpis.metrics.chamfer(mesh, shape),
        "uncertainty": float(U),
        "u_rel": float(U) / k0,
    }


def compare(bench: Bench, budget: float, strategies, grid: bool, reexplore: bool) -> dict:
    from jaxgpis.sim.kinematic import ExploreConfig, explore

    out: dict = {"runs": [], "grid": [], "reexplore": []}
    margin = ExploreConfig().margin
    shapes = {"box": jaxgpis.shapes.Box(), "bowl": jaxgpis.shapes.Bowl()}
    paper = jaxgpis.GPISParams()
    for sname, shape in shapes.items():
        bounds = shape.bounds(margin=margin)
        for strategy in strategies:
            bench.progress(f"explore {sname} {strategy} budget={budget} (paper's hyperparameters)")
            r = explore(shape, strategy, budget=budget, key=0)
            state = r.state
            n = int(state.n)
            frac_free = float(np.mean(np.asarray(state.y[:n])))
            variants = {
                "paper": (paper, None),
                "fitted": learn.fit_hyperparameters(state, init=paper),
                "fitted_noise>=0.05": learn.fit_hyperparameters(
                    state, init=paper, bounds={"noise": (0.05, 10.0)}
                ),
                "fitted_mean": learn.fit_hyperparameters(
                    state, init=paper, learn_prior_mean=True, bounds={"prior_mean": (-5.0, 5.0)}
                ),
            }
            for vname, (p, res) in variants.items():
                s = state if vname == "paper" else learn.refit(state, p)
                m = _surface_metrics(s, shape, bounds)
                row = {
                    "shape": sname,
                    "strategy": strategy,
                    "variant": vname,
                    "n": n,
                    "free_fraction": frac_free,
                    "length_scale": float(p.length_scale),
                    "noise": float(p.noise),
                    "prior_mean": float(p.prior_mean),
                    "lml": float(learn.state_log_marginal_likelihood(s)),
                    "fit_steps": None if res is None else int(res.steps),
                    **m,
                }
                out["runs"].append(row)
                bench.progress(
                    f"  {vname:>20s}: l={row['length_scale']:.3f} sigma={row['noise']:.3f} "
                    f"m={row['prior_mean']:.2f} LML={row['lml']:.1f} H={m['hausdorff']:.4f} "
                    f"U={m['uncertainty']:.4f} U/k0={m['u_rel']:.4f}"
                )
            if grid:
                for ls in (0.05, 0.1, 0.2, 0.4, 0.8):
                    for noise in (0.01, 0.03, 0.1, 0.3, 1.0):
                        p = jaxgpis.GPISParams(ls, noise)
                        s = learn.refit(state, p)
                        mesh = jaxgpis.extract_mesh(s, bounds, 40, with_variance=False)
                        H = (
                            float("nan")
                            if mesh.is_empty
                            else jaxgpis.metrics.hausdorff(mesh, shape)
                        )
                        out["grid"].append(
                            {
                                "shape": sname,
                                "strategy": strategy,
                                "length_scale": ls,
                                "noise": noise,
                                "lml": float(learn.state_log_marginal_likelihood(s)),
                                "hausdorff": H,
                            }
                        )
            if reexplore:
                p_fit = variants["fitted"][0]
                p_fit = jaxgpis.GPISParams(float(p_fit.length_scale), float(p_fit.noise))
                for vname, p in (("paper", paper), ("fitted", p_fit)):
                    rr = r if vname == "paper" else explore(shape, strategy, budget, p, key=0)
                    out["reexplore"].append(
                        {
                            "shape": sname,
                            "strategy": strategy,
                            "variant": vname,
                            "length_scale": float(p.length_scale),
                            "noise": float(p.noise),
                            "status": rr.status,
                            "n_points": int(rr.state.n),
                            "n_rejected": int(rr.state.n_rejected),
                            "travel": rr.travel.tolist(),
                            "hausdorff": rr.hausdorff.tolist(),
                            "uncertainty": rr.uncertainty.tolist(),
                        }
                    )
                    bench.progress(
                        f"  re-explore {vname}: H={rr.hausdorff[-1]:.4f} U={rr.uncertainty[-1]:.4f}"
                    )
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="n = 500, 1000 only, fewer repeats")
    ap.add_argument("--adam-steps", type=int, default=30)
    ap.add_argument("--no-float32", action="store_true")
    ap.add_argument("--compare", action="store_true", help="run the fixed-vs-fitted study")
    ap.add_argument("--compare-only", action="store_true")
    ap.add_argument("--budget", type=float, default=2.0)
    ap.add_argument("--out", default=str(RESULTS / "learning.json"))
    args = ap.parse_args(argv)

    if not args.compare_only:
        sizes = (500, 1000) if args.quick else (500, 1000, 2000)
        repeats = {500: 3 if args.quick else 5, 1000: 2 if args.quick else 3, 2000: 2}
        dtypes = (jnp.float64,) if args.no_float32 else (jnp.float64, jnp.float32)
        bench = Bench("learning", quick=args.quick, adam_steps=args.adam_steps, sizes=sizes)
        rows = time_fits(bench, sizes, dtypes, repeats, args.adam_steps)
        table = [
            {
                "n": r["n"],
                "dtype": r["dtype"],
                "optimizer": r["optimizer"],
                "fit (median)": fmt_seconds(r["fit"].median),
                "steps": r["steps"],
                "per step": fmt_seconds(r["per_step_s"]),
                "LML+grad": fmt_seconds(r["lml_grad"].median),
                "compile": fmt_seconds(r["compile_s"]),
                "l": r["length_scale"],
                "sigma": r["noise"],
            }
            for r in rows
        ]
        print_table(table, list(table[0]), title="time to fit hyperparameters (SE GP draws)")
        bench.finish({"fits": rows, "true": TRUE}, args.out)

    if args.compare or args.compare_only:
        bench = Bench("learning_compare", budget=args.budget)
        res = compare(bench, args.budget, ("greedy", "random_probe"), grid=True, reexplore=True)
        cols = ["shape", "strategy", "variant", "n", "length_scale", "noise", "prior_mean"]
        cols += ["lml", "hausdorff", "chamfer", "uncertainty", "u_rel"]
        print_table(res["runs"], cols, title="fixed vs fitted hyperparameters, same data")
        print_table(
            [{k: v for k, v in g.items()} for g in res["grid"]],
            ["shape", "strategy", "length_scale", "noise", "lml", "hausdorff"],
            title="(l, sigma_n) grid: LML and Hausdorff",
        )
        print_table(
            [
                {
                    **{k: r[k] for k in ("shape", "strategy", "variant", "length_scale", "noise")},
                    "H_final": r["hausdorff"][-1],
                    "U_final": r["uncertainty"][-1],
                }
                for r in res["reexplore"]
            ],
            ["shape", "strategy", "variant", "length_scale", "noise", "H_final", "U_final"],
            title="exploring with the fitted hyperparameters",
        )
        bench.finish(res, Path(args.out).with_name("learning_compare.json"))


if __name__ == "__main__":
    main()
