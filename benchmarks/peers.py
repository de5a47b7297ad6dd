"""Peers side by side: add one observation, then predict mean and variance at 1,000 points.

Run from the repository root (needs the optional extra ``peers``: tinygp, scikit-learn, and
for GPyTorch torch + gpytorch)::

    .venv/bin/python benchmarks/peers.py            # n = 1024, 2048, 4096
    .venv/bin/python benchmarks/peers.py --quick    # n = 1024 only
    .venv/bin/python benchmarks/peers.py --skip gpytorch

The model is the paper's everywhere: the IMQ kernel ``k = (r^2 + l^2)^(-1/2)`` with l = 0.2
(``= (1/l) (1 + r^2/l^2)^(-1/2)``, a rational-quadratic kernel with ``alpha = 1/2`` and length
scale ``l`` times the constant ``1/l``), noise sigma_n = 0.3, prior mean 1; data: n contacts
(label 0) on a sphere of radius 0.25 and 5 % free points (label 1) on a sphere of 0.5; one new
contact; 1,000 query points near the surface; float64.

* **jaxgpis**: ``add`` (jitted, state donated, capacity ``default_capacity(n + 1)``: the
  library's 25 % headroom) then ``predict`` (jitted) -- the incremental update, O(n^2);
* **tinygp**: a ``GaussianProcess`` on the n + 1 points (``RationalQuadratic(alpha=0.5,
  distance=L2Distance())`` times ``1/l``) conditioned and evaluated at the queries, all in one
  jitted function: a refit, O(n^3);
* **scikit-learn**: ``GaussianProcessRegressor(ConstantKernel(1/l) * RationalQuadratic(l,
  alpha=0.5), alpha=sigma_n^2, optimizer=None)`` ``fit`` on the n + 1 points (targets minus the
  prior mean) and ``predict(return_std=True)``: a refit;
* **numpy/scipy**: ``cho_factor`` of the n + 1 points' Gram matrix, ``cho_solve`` for the
  weights, ``solve_triangular`` for the variance: a refit, the plain reference;
* **gpytorch** (if installed): an ``ExactGP`` (``ScaleKernel(RQKernel)``, ``ConstantMean``,
  fixed noise) whose prediction caches are warm at n, then ``get_fantasy_model`` with the new
  point (its incremental update) and the predictive mean and variance (Cholesky forced with
  ``max_cholesky_size``, float64, ``torch.set_num_threads(1)``).

Every peer's mean and variance are checked against the numpy reference (largest absolute
difference, stored). Timings: compilation / first call apart, then the median of the repeats;
ratios are peer / jaxgpis within this one run. ``OPENBLAS_NUM_THREADS=1`` (set before numpy is
imported unless given). Writes ``benchmarks/results/peers.json`` with the machine and load.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import contextlib  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg as sl  # noqa: E402
from _common import Bench, Timing, fmt_seconds, print_table, time_calls  # noqa: E402

import jaxgpis as gp  # noqa: E402

HERE = Path(__file__).resolve().parent
L, SIGMA, M0 = 0.2, 0.3, 1.0
N_QUERY = 1000
PEERS = ("jaxgpis", "tinygp", "sklearn", "numpy", "gpytorch")


def problem(n: int, seed: int = 0):
    """``(X (n, 3), y (n,), x_new (3,), y_new, Q (1000, 3))``."""
    rng = np.random.default_rng(seed)
    k_free = max(n // 20, 1)
    P = rng.normal(size=(n - k_free + 1, 3))
    P = 0.25 * P / np.linalg.norm(P, axis=1, keepdims=True)
    F = rng.normal(size=(k_free, 3))
    F = 0.5 * F / np.linalg.norm(F, axis=1, keepdims=True)
    X = np.vstack([P[:-1], F])
    y = np.r_[np.zeros(len(P) - 1), np.ones(k_free)]
    Q = rng.normal(size=(N_QUERY, 3))
    Q = (0.25 + rng.uniform(-0.05, 0.05, (N_QUERY, 1))) * Q / np.linalg.norm(Q, axis=1)[:, None]
    return X, y, P[-1], 0.0, Q


def imq(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    d2 = np.zeros((len(A), len(B)))
    for a in range(A.shape[1]):
        d2 += (A[:, a, None] - B[None, :, a]) ** 2
    return 1.0 / np.sqrt(d2 + L * L)


# ----------------------------------------------------------------------------------------------
# the peers: each returns (setup, run) where run() -> (mean, var) numpy after adding x_new


def numpy_peer(X, y, x_new, y_new, Q):
    X1, y1 = np.vstack([X, x_new]), np.r_[y, y_new]

    def run():
        G = imq(X1, X1)
        G[np.diag_indices_from(G)] += SIGMA**2
        c = sl.cho_factor(G, lower=True, check_finite=False)
        Ks = imq(X1, Q)
        mean = M0 + Ks.T @ sl.cho_solve(c, y1 - M0, check_finite=False)
        v = sl.solve_triangular(c[0], Ks, lower=True, check_finite=False)
        return mean, 1.0 / L - np.einsum("ij,ij->j", v, v)

    return None, run


def jaxgpis_peer(X, y, x_new, y_new, Q):
    n = len(X)
    base = gp.fit(gp.GPISParams(), X, y, capacity=gp.default_capacity(n + 1))
    add = jax.jit(gp.add, donate_argnums=0)
    predict = jax.jit(gp.predict)
    xq, xn, yn = jnp.asarray(Q), jnp.asarray(x_new), jnp.asarray(y_new, jnp.float64)

    def setup():
        return (jax.tree.map(jnp.copy, base),)

    def run(state):
        state = add(state, xn, yn)
        return predict(state, xq)

    t0 = time.perf_counter()
    s1 = add.lower(setup()[0], xn, yn).compile()
    p1 = predict.lower(base, xq).compile()
    compile_s = time.perf_counter() - t0
    del s1, p1
    return (setup, compile_s, base.capacity), run


def tinygp_peer(X, y, x_new, y_new, Q):
    import tinygp

    kernel = (1.0 / L) * tinygp.kernels.RationalQuadratic(
        scale=L, alpha=0.5, distance=tinygp.kernels.distance.L2Distance()
    )

    @jax.jit
    def refit(X1, y1, Xq):
        g = tinygp.GaussianProcess(kernel, X1, diag=SIGMA**2, mean=M0)
        _, cond = g.condition(y1, Xq)
        return cond.loc, cond.variance

    X1, y1 = jnp.asarray(np.vstack([X, x_new])), jnp.asarray(np.r_[y, y_new])
    xq = jnp.asarray(Q)
    t0 = time.perf_counter()
    refit.lower(X1, y1, xq).compile()
    compile_s = time.perf_counter() - t0
    return (None, compile_s, None), lambda: refit(X1, y1, xq)


def sklearn_peer(X, y, x_new, y_new, Q):
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, RationalQuadratic

    kernel = ConstantKernel(1.0 / L, "fixed") * RationalQuadratic(
        length_scale=L, alpha=0.5, length_scale_bounds="fixed", alpha_bounds="fixed"
    )
    X1, y1 = np.vstack([X, x_new]), np.r_[y, y_new]

    def run():
        g = GaussianProcessRegressor(kernel, alpha=SIGMA**2, optimizer=None, normalize_y=False)
        g.fit(X1, y1 - M0)
        mean, std = g.predict(Q, return_std=True)
        return mean + M0, std**2

    return None, run


def gpytorch_peer(X, y, x_new, y_new, Q):
    import gpytorch
    import torch

    torch.set_num_threads(1)
    dt = torch.float64

    class Model(gpytorch.models.ExactGP):
        def __init__(self, tx, ty, lik):
            super().__init__(tx, ty, lik)
            self.mean_module = gpytorch.means.ConstantMean()
            self.covar_module = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RQKernel())

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(
                self.mean_module(x), self.covar_module(x)
            )

    tx, ty = torch.tensor(X, dtype=dt), torch.tensor(y, dtype=dt)
    lik = gpytorch.likelihoods.GaussianLikelihood().to(dt)
    model = Model(tx, ty, lik).to(dt)
    with torch.no_grad():
        lik.noise = SIGMA**2
        model.mean_module.constant.fill_(M0)
        model.covar_module.outputscale = 1.0 / L
        model.covar_module.base_kernel.lengthscale = L
        model.covar_module.base_kernel.alpha = 0.5
    model.eval()
    lik.eval()
    tq = torch.tensor(Q, dtype=dt)
    xn = torch.tensor(np.asarray(x_new)[None], dtype=dt)
    yn = torch.tensor([y_new], dtype=dt)

    def exact():
        stack = contextlib.ExitStack()
        stack.enter_context(gpytorch.settings.max_cholesky_size(10**6))  # no CG / Lanczos
        stack.enter_context(gpytorch.settings.fast_pred_var(False))
        stack.enter_context(torch.no_grad())
        return stack

    with exact():
        model(tq)  # warm the prediction caches at n (what get_fantasy_model updates)

    def run():
        with exact():
            f = model.get_fantasy_model(xn, yn)
            post = f(tq)
            return post.mean.numpy(), post.variance.numpy()

    return None, run


MAKERS = {
    "jaxgpis": jaxgpis_peer,
    "tinygp": tinygp_peer,
    "sklearn": sklearn_peer,
    "numpy": numpy_peer,
    "gpytorch": gpytorch_peer,
}


def available(name: str) -> str | None:
    """None if the peer can run, else why not."""
    mods = {"tinygp": ["tinygp"], "sklearn": ["sklearn"], "gpytorch": ["torch", "gpytorch"]}
    for mod in mods.get(name, []):
        try:
            __import__(mod)
        except ImportError as e:  # the optional extra is not installed
            return f"not installed ({e})"
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="n = 1024 only")
    ap.add_argument("--sizes", default=None, help="comma-separated n (default 1024,2048,4096)")
    ap.add_argument("--skip", default="", help="comma-separated peers to leave out")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "peers.json")
    args = ap.parse_args(argv)
    sizes = (
        [int(s) for s in args.sizes.split(",")]
        if args.sizes
        else ([1024] if args.quick else [1024, 2048, 4096])
    )
    skip = {s for s in args.skip.split(",") if s}
    bench = Bench("peers", sizes=sizes, n_query=N_QUERY, kernel="imq", l=L, sigma_n=SIGMA)
    versions = {}
    for name, mod in (("tinygp", "tinygp"), ("sklearn", "sklearn"), ("gpytorch", "gpytorch")):
        try:
            versions[name] = __import__(mod).__version__
        except ImportError:
            versions[name] = None
    try:
        import torch

        versions["torch"] = torch.__version__
    except ImportError:
        versions["torch"] = None
    results: dict = {"versions": versions, "skipped": {}, "rows": []}
    for name in PEERS:
        why = "skipped by --skip" if name in skip else available(name)
        if why:
            results["skipped"][name] = why
    for n in sizes:
        X, y, x_new, y_new, Q = problem(n)
        _, ref = numpy_peer(X, y, x_new, y_new, Q)
        mean_ref, var_ref = ref()
        reps = 7 if n <= 1024 else (5 if n <= 2048 else 3)
        row: dict = {"n": n, "repeats": reps}
        for name in PEERS:
            if name in results["skipped"]:
                continue
            bench.progress(f"n={n}: {name}")
            extra, run = MAKERS[name](X, y, x_new, y_new, Q)
            entry: dict = {}
            if name == "jaxgpis":
                setup, compile_s, cap = extra
                entry.update(compile_s=compile_s, capacity=cap)
                t = time_calls(run, repeats=reps, warmup=2, setup=setup)
                mean, var = (np.asarray(a) for a in run(*setup()))
            else:
                if extra is not None:
                    entry["compile_s"] = extra[1]
                t0 = time.perf_counter()
                mean, var = (np.asarray(a) for a in jax.block_until_ready(run()))
                entry["first_call_s"] = time.perf_counter() - t0
                t = time_calls(run, repeats=reps, warmup=1)
            entry["timing"] = t
            entry["max_abs_mean_diff"] = float(np.abs(mean - mean_ref).max())
            entry["max_abs_var_diff"] = float(np.abs(var - var_ref).max())
            row[name] = entry
            bench.check_load(f"{name} n={n}")
        base = row["jaxgpis"]["timing"].median
        for name in PEERS:
            if name in row:
                row[name]["ratio_to_jaxgpis"] = row[name]["timing"].median / base
        results["rows"].append(row)
    names = [p for p in PEERS if p not in results["skipped"]]
    table = []
    for row in results["rows"]:
        line = {"n": row["n"]}
        for name in names:
            e = row[name]
            tm: Timing = e["timing"]
            line[name] = f"{fmt_seconds(tm.median)} ({e['ratio_to_jaxgpis']:.1f}x)"
        table.append(line)
    print_table(table, ["n", *names], "add one point + predict mean and variance at 1,000 points")
    for name, why in results["skipped"].items():
        print(f"{name}: {why}")
    worst = max(
        max(row[name]["max_abs_mean_diff"], row[name]["max_abs_var_diff"])
        for row in results["rows"]
        for name in names
    )
    print(f"largest difference of any peer's mean/variance from the numpy reference: {worst:.1e}")
    results["largest_difference_from_numpy"] = worst
    bench.finish(results, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
