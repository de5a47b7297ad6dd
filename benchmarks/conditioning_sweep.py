"""Accuracy of accepted GPIS models under ill-conditioning, per pivot tolerance (issue 14).

Run from the repository root (``PYTHONPATH=.`` picks this checkout's ``jaxgpis``)::

    PYTHONPATH=. .venv/bin/python benchmarks/conditioning_sweep.py            # 40 seeds
    PYTHONPATH=. .venv/bin/python benchmarks/conditioning_sweep.py --seeds 5  # quick look

Random ill-conditioned models: 8-30 contacts on a sphere of radius 0.15 (label 0), 6 free points
at 0.3 (label 1), and 0-30 near-duplicates within ``delta`` (log-uniform 1e-9 .. 1e-2) of the
contacts (odd seeds: of random contacts; even seeds: all of one contact), in random order; noise
log-uniform in 1e-9 .. 0.3 (10 % exactly 0); IMQ kernel, l = 0.2, m = 1. Each model is built by
one batch ``fit`` and by one ``add`` per point (both jitted), in float64 and float32, with the
pivot tolerance ``eps^(2/3)`` (the library's) and ``100 eps`` (the former one, patched in). The
mean at 5 query points (3 near contacts, the centre, one outside) is compared with the exact GP
mean of the *accepted* points (``mpmath``, 40 digits). Reported per dtype, tolerance and mode:
the largest error of an accepted model, and how many models (fit) or points (add) were
rejected. Writes ``benchmarks/results/conditioning_sweep.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _mpref import mp_mean  # noqa: E402

import jaxgpis as gp  # noqa: E402
import jaxgpis.gpis.factor as _factor  # noqa: E402
import jaxgpis.gpis.update as _update  # noqa: E402
from jaxgpis.io import atomic_write  # noqa: E402

TOLERANCES = {
    "eps^(2/3)": lambda dt: float(jnp.finfo(dt).eps) ** (2.0 / 3.0),
    "100 eps": lambda dt: 100.0 * float(jnp.finfo(dt).eps),
}


def model(seed, dtype):
    rng = np.random.default_rng(seed)
    n0, ndup = int(rng.integers(8, 30)), int(rng.integers(0, 30))
    delta = 10 ** rng.uniform(-9, -2)
    noise = 0.0 if rng.uniform() < 0.1 else 10 ** rng.uniform(-9, -0.5)
    P = rng.normal(size=(n0, 3))
    P = 0.15 * P / np.linalg.norm(P, axis=1, keepdims=True)
    F = rng.normal(size=(6, 3))
    F = 0.3 * F / np.linalg.norm(F, axis=1, keepdims=True)
    centre = P[rng.integers(0, n0, ndup)] if seed % 2 else P[:1]
    D = centre + delta * rng.normal(size=(ndup, 3))
    X = np.vstack([P, F, D]).astype(dtype)
    y = np.r_[np.zeros(n0), np.ones(6), np.zeros(ndup)].astype(dtype)
    perm = rng.permutation(len(X))
    Q = np.vstack([P[:3] + 0.01 * rng.normal(size=(3, 3)), [[0, 0, 0], [0.2, 0.1, 0]]])
    return X[perm], y[perm], Q.astype(dtype), dict(n0=n0, ndup=ndup, delta=delta, noise=noise)


def trial(seed, dtype, mode, fit, add, predict):
    X, y, Q, info = model(seed, dtype)
    p = gp.GPISParams(noise=info["noise"])
    if mode == "fit":
        s = fit(p, X, y, 128)
        keep = np.arange(len(X)) if int(s.status) == 0 else np.arange(0)
    else:
        s, keep = gp.init(p, 128, dtype=dtype), []
        for i, (x, c) in enumerate(zip(X, y, strict=True)):
            s = add(s, x, c)
            if int(s.status) == 0:
                keep.append(i)
        keep = np.asarray(keep, int)
    row = dict(seed=seed, mode=mode, points=len(X), accepted=len(keep), **info)
    if len(keep):
        mu = np.asarray(predict(s, jnp.asarray(Q))[0], np.float64)
        ref = mp_mean(X[keep], y[keep], 0.2, float(s.params.noise), 1.0, Q)
        row["err"] = float(np.max(np.abs(mu - ref)))
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--out", default="benchmarks/results/conditioning_sweep.json")
    args = ap.parse_args(argv)
    t0, load0 = time.time(), os.getloadavg()
    summary, rows = [], []
    for tname, tol in TOLERANCES.items():
        _update.pivot_rtol = _factor.pivot_rtol = tol  # the updates read it at trace time
        # fresh functions: a jit of the same function object would reuse the cached trace
        fit = jax.jit(lambda p, X, y, c: gp.fit(p, X, y, c), static_argnums=3)
        add = jax.jit(lambda s, x, c: gp.add(s, x, c))
        predict = jax.jit(gp.predict)
        for dtype in (np.float64, np.float32):
            for mode in ("fit", "add"):
                rs = [trial(s, dtype, mode, fit, add, predict) for s in range(args.seeds)]
                errs = [r["err"] for r in rs if "err" in r]
                summary.append(
                    dict(
                        pivot_rtol=tname,
                        dtype=np.dtype(dtype).name,
                        mode=mode,
                        models=len(rs),
                        models_with_points=len(errs),
                        points=sum(r["points"] for r in rs),
                        accepted=sum(r["accepted"] for r in rs),
                        max_err=max(errs) if errs else None,
                        median_err=float(np.median(errs)) if errs else None,
                    )
                )
                print(json.dumps(summary[-1]), flush=True)
                for r in rs:
                    rows.append(dict(pivot_rtol=tname, dtype=np.dtype(dtype).name, **r))
    out = dict(
        benchmark="conditioning_sweep",
        jaxgpis=gp.__file__,
        settings=dict(seeds=args.seeds, kernel="imq", length_scale=0.2, prior_mean=1.0, dps=40),
        machine=dict(platform=platform.platform(), python=sys.version.split()[0]),
        jax=jax.__version__,
        load_avg_start=load0,
        load_avg_end=os.getloadavg(),
        wall_seconds=round(time.time() - t0, 1),
        summary=summary,
        trials=rows,
    )
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    atomic_write(args.out, json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
