"""Reproduce the core cases of the reliability issue (14) and say which hold.

Run from the repository root (``PYTHONPATH=.`` picks this checkout's ``jaxgpis`` instead of the
installed one; point it at another checkout to measure that one)::

    PYTHONPATH=. .venv/bin/python benchmarks/reliability_core.py
    PYTHONPATH=. .venv/bin/python benchmarks/reliability_core.py --out /tmp/rc.json

Every case is a bad input or a numerically bad model, tried the way a careless or hostile user
would, against the GPIS core (``jaxgpis.gpis``, kernels, numerics, priors, the predictions). A
case *holds* when the library gives a clear error naming the argument, or a flagged ``status``
with the previous state unchanged, and never a silent wrong number. The classes:

* ``shapes``: points of the wrong rank or dimension to the single-point and batch functions;
* ``params``: out-of-range hyperparameters, as host numbers, concrete device arrays and traced
  values (``vmap``/``jit``);
* ``leaks``: every rejection path leaves every leaf of the state finite, and gradients after
  later good updates are finite;
* ``normal``: the normal where the mean's gradient is round-off, and NaN queries;
* ``conditioning``: tiny noise with near-duplicate points, against an ``mpmath`` reference.

Prints one line per case and writes ``benchmarks/results/reliability_core.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import traceback

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _mpref import mp_mean  # noqa: E402

import jaxgpis as gp  # noqa: E402
from jaxgpis.io import atomic_write  # noqa: E402

NAN = float("nan")
CASES = []


def case(cls):
    def deco(fn):
        CASES.append((cls, fn.__name__, fn))
        return fn

    return deco


def raises(fn, *words):
    """(held, detail): ``fn()`` raises an error whose message contains every word."""
    try:
        out = fn()
    except Exception as e:  # noqa: BLE001 - any error counts, its message is judged
        msg = f"{type(e).__name__}: {e}"
        return all(w in str(e) for w in words), msg[:160]
    return False, f"no error, returned {_short(out)}"


def _short(x):
    try:
        return " ".join(np.array2string(np.asarray(x), precision=4, threshold=8).split())
    except Exception:  # noqa: BLE001
        return type(x).__name__


def _sphere_state(n=24, cap=64, dtype=np.float64, **kw):
    rng = np.random.default_rng(0)
    P = rng.normal(size=(n, 3))
    P = 0.15 * P / np.linalg.norm(P, axis=1, keepdims=True)
    return gp.fit(gp.GPISParams(**kw), P.astype(dtype), np.zeros(n, dtype), capacity=cap)


S = None  # the 3-D state the shape cases query


# ---------------------------------------------------------------------------------- shapes


@case("shapes")
def predict_points_5x4():
    return raises(lambda: gp.predict(S, jnp.zeros((5, 4))), "predict", "(k, 3)")


@case("shapes")
def predict_points_5x2():
    return raises(lambda: gp.predict(S, jnp.zeros((5, 2))), "predict", "(k, 3)")


@case("shapes")
def predict_points_5x4_in_jit():
    return raises(lambda: jax.jit(gp.predict)(S, jnp.zeros((5, 4))), "predict", "(k, 3)")


def _single(name):
    f = getattr(gp, name)

    def wrong_d():
        return raises(lambda: f(S, jnp.zeros(4)), name, "(3,)")

    def batch():
        return raises(lambda: f(S, jnp.zeros((3, 3))), name, "(3,)")

    wrong_d.__name__, batch.__name__ = f"{name}_point_of_4", f"{name}_batch_3x3"
    case("shapes")(wrong_d)
    case("shapes")(batch)


for _name in ("mean", "variance", "normal", "mean_grad", "variance_grad", "mean_hessian"):
    _single(_name)


@case("shapes")
def mean_in_jit_point_of_4():
    return raises(lambda: jax.jit(gp.mean)(S, jnp.zeros(4)), "mean", "(3,)")


# ---------------------------------------------------------------------------------- params


@case("params")
def length_scale_device_scalar_negative():
    return raises(lambda: gp.GPISParams(length_scale=jnp.float32(-0.2)), "length_scale")


@case("params")
def noise_device_array_negative():
    return raises(lambda: gp.GPISParams(noise=jnp.asarray(-1.0)), "noise")


@case("params")
def length_scale_batch_with_a_negative():
    return raises(lambda: gp.GPISParams(length_scale=jnp.asarray([0.2, -0.2])), "length_scale")


@case("params")
def prior_mean_nan():
    return raises(lambda: gp.GPISParams(prior_mean=NAN), "prior_mean")


@case("params")
def prior_mean_inf_device():
    return raises(lambda: gp.GPISParams(prior_mean=jnp.inf), "prior_mean")


def _vmap_fit_status(field, values):
    X = np.random.default_rng(1).uniform(-0.2, 0.2, (10, 3))

    def f(v):
        s = gp.fit(gp.GPISParams(**{field: v}), X, np.zeros(10), capacity=16)
        return s.status, gp.mean(s, jnp.zeros(3))

    return jax.vmap(f)(jnp.asarray(values))


@case("params")
def vmap_fit_negative_length_scale_flagged():
    status, mu = _vmap_fit_status("length_scale", [0.2, -0.2])
    held = int(status[0]) == 0 and int(status[1]) != 0 and np.isnan(float(mu[1]))
    return held, f"status {status.tolist()}, mean {np.asarray(mu).tolist()}"


@case("params")
def vmap_fit_nan_prior_mean_flagged():
    status, mu = _vmap_fit_status("prior_mean", [1.0, NAN])
    held = int(status[0]) == 0 and int(status[1]) != 0
    return held, f"status {status.tolist()}, mean {np.asarray(mu).tolist()}"


@case("params")
def jit_init_traced_negative_noise_then_add_flagged():
    def f(sn):
        s = gp.init(gp.GPISParams(noise=sn), 8)
        return gp.add(s, jnp.zeros(3), 0.0)

    s = jax.jit(f)(-0.3)
    held = int(s.status) != 0 and int(s.n) == 0
    return held, f"status {int(s.status)}, n {int(s.n)}"


# ---------------------------------------------------------------------------------- leaks


def _finite_state(s):
    return all(np.all(np.isfinite(np.asarray(leaf))) for leaf in jax.tree_util.tree_leaves(s))


def _after_good_adds(s):
    rng = np.random.default_rng(3)
    add = jax.jit(gp.add)
    for p in rng.normal(size=(6, 3)):
        s = add(s, jnp.asarray(0.15 * p / np.linalg.norm(p), s.dtype), jnp.zeros((), s.dtype))
    q = jnp.asarray([0.2, 0.1, 0.0], s.dtype)
    g = np.concatenate([np.asarray(gp.mean_grad(s, q)), np.asarray(gp.variance_grad(s, q))])
    return bool(np.all(np.isfinite(g)))


def _leak_case(make):
    s0, s = make()
    rejected = int(s.status) != 0
    finite = _finite_state(s)
    grads = _after_good_adds(s)
    return rejected and finite and grads, f"status {int(s.status)}, finite {finite}, grads {grads}"


def _base(gradients=False):
    s = gp.init(gp.GPISParams(), 32, gradients=gradients)
    return gp.add_many(s, jnp.asarray([[0.15, 0, 0], [0, 0.15, 0]]), jnp.zeros(2))


@case("leaks")
def jit_fit_nan_data():
    X = np.random.default_rng(0).normal(size=(8, 3))
    X[3, 1] = NAN
    return _leak_case(
        lambda: (None, jax.jit(gp.fit, static_argnums=3)(gp.GPISParams(), X, np.zeros(8), 32))
    )


@case("leaks")
def jit_add_nan():
    return _leak_case(lambda: (_base(), jax.jit(gp.add)(_base(), jnp.asarray([NAN, 0, 0]), 0.0)))


@case("leaks")
def jit_add_many_nan():
    X = jnp.asarray([[0.0, 0.15, NAN], [0.1, 0.0, 0.0]])
    return _leak_case(lambda: (_base(), jax.jit(gp.add_many)(_base(), X, jnp.zeros(2))))


@case("leaks")
def jit_add_normal_zero():
    s = _base(gradients=True)
    f = jax.jit(lambda s, x, n: gp.add_normal(s, x, n, value=0.0))
    return _leak_case(lambda: (s, f(s, jnp.asarray([0, 0, 0.15]), jnp.zeros(3))))


@case("leaks")
def jit_add_gradient_inf():
    s = _base(gradients=True)
    f = jax.jit(gp.add_gradient)
    return _leak_case(lambda: (s, f(s, jnp.asarray([0, 0, 0.15]), jnp.asarray([jnp.inf, 0, 0]))))


@case("leaks")
def jit_remove_bad_index():
    return _leak_case(lambda: (_base(), jax.jit(gp.remove)(_base(), 7)))


@case("leaks")
def jit_set_prior_nan():
    s = gp.init(gp.GPISParams(), 32, prior=gp.priors.constant_prior(1.0))
    s = gp.add_many(s, jnp.asarray([[0.15, 0, 0], [0, 0.15, 0]]), jnp.zeros(2))
    bad = gp.priors.constant_prior(1.0)._replace(center=jnp.asarray([NAN, 0.0, 0.0]))
    return _leak_case(lambda: (s, jax.jit(gp.set_prior)(s, bad)))


@case("leaks")
def jit_set_prior_none_with_traced_nan_prior_mean():
    def f(m):
        s = gp.init(gp.GPISParams(prior_mean=m), 32)
        s = gp.add_many(s, jnp.asarray([[0.15, 0, 0], [0, 0.15, 0]]), jnp.zeros(2))
        return gp.set_prior(s, None)

    s = jax.jit(f)(NAN)
    finite = all(np.all(np.isfinite(np.asarray(getattr(s, k)))) for k in ("X", "y", "Lt", "w", "n"))
    return int(s.status) != 0 and finite, f"status {int(s.status)}, buffers finite {finite}"


# ---------------------------------------------------------------------------------- normal


@case("normal")
def normal_at_a_round_off_gradient_is_undefined():
    # the centre of a regular octahedron of contacts: grad mu = 0 exactly, round-off ~ 1e-16
    P = 0.15 * np.vstack([np.eye(3), -np.eye(3)])
    s = gp.fit(gp.GPISParams(), P, np.zeros(6), capacity=8)
    g = np.asarray(gp.mean_grad(s, jnp.zeros(3)))
    n = np.asarray(gp.normal(s, jnp.zeros(3)))
    held = bool(np.all(np.isnan(n)))
    return held, f"|grad mu| = {np.linalg.norm(g):.1e}, normal {n.tolist()}"


@case("normal")
def nan_query_gives_nan_everywhere():
    out = {}
    for st_name, st in (("fitted", S), ("empty", gp.init(gp.GPISParams(), 8))):
        q = jnp.asarray([NAN, 0.0, 0.0])
        for name in ("mean", "variance", "normal", "mean_grad", "variance_grad", "mean_hessian"):
            out[f"{st_name}.{name}"] = bool(np.all(np.isnan(np.asarray(getattr(gp, name)(st, q)))))
        mu, var = gp.predict(st, jnp.asarray([[NAN, 0.0, 0.0], [0.1, 0.0, 0.0]]))
        out[f"{st_name}.predict"] = bool(np.isnan(mu[0]) and np.isnan(var[0]))
        out[f"{st_name}.predict_other_row"] = bool(np.isfinite(mu[1]) and np.isfinite(var[1]))
    bad = [k for k, v in out.items() if not v]
    return not bad, "all NaN" if not bad else f"finite: {bad}"


# ---------------------------------------------------------------------------------- conditioning


def _cluster(seed, k=10, delta=1e-7):
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(20, 3))
    P = 0.15 * P / np.linalg.norm(P, axis=1, keepdims=True)
    F = rng.normal(size=(6, 3))
    F = 0.3 * F / np.linalg.norm(F, axis=1, keepdims=True)
    C = P[0] + delta * rng.normal(size=(k, 3))
    X = np.vstack([P, F, C])
    y = np.r_[np.zeros(20), np.ones(6), np.zeros(k)]
    Q = np.vstack([P[0] + [0.01, 0, 0], P[0] * 1.3, [0, 0, 0], P[1] * 0.9])
    return X, y, Q


def _conditioning_case(dtype, mode, seed):
    X, y, Q = _cluster(seed)
    X, y, Q = X.astype(dtype), y.astype(dtype), Q.astype(dtype)
    p = gp.GPISParams(noise=1e-8)
    if mode == "fit":
        s = jax.jit(gp.fit, static_argnums=3)(p, X, y, 64)
        keep = np.arange(len(X)) if int(s.status) == 0 else np.arange(0)
    else:
        s, keep, add = gp.init(p, 64, dtype=dtype), [], jax.jit(gp.add)
        for i, (x, c) in enumerate(zip(X, y, strict=True)):
            s = add(s, x, c)
            if int(s.status) == 0:
                keep.append(i)
        keep = np.asarray(keep, int)
    if len(keep) == 0:
        return True, f"{mode}: rejected, status {int(s.status)}"
    mu = np.asarray(gp.predict(s, Q)[0], np.float64)
    ref = mp_mean(X[keep], y[keep], 0.2, float(s.params.noise), 1.0, Q)
    err = np.abs(mu - ref)
    tol = ACCURACY[np.dtype(dtype).name]
    held = bool(np.all(err <= tol))
    detail = (
        f"{mode}: {len(keep)} accepted, {int(s.n_rejected)} rejected, max |mu - ref| = "
        f"{err.max():.1e} (tol {tol:g}), worst relative {np.max(err / np.abs(ref)):.0%}"
    )
    return held, detail


#: the accuracy a model the library accepted should have (labels 0/1): eps^(1/3) of the dtype,
#: the bound that the pivot test of docs/architecture.md ("Numerical limits") gives
ACCURACY = {"float64": 1e-4, "float32": 2e-2}


for _dt in (np.float64, np.float32):
    for _mode in ("fit", "add"):
        for _seed in (0, 1):

            def _c(_dt=_dt, _mode=_mode, _seed=_seed):
                return _conditioning_case(_dt, _mode, _seed)

            _c.__name__ = f"tiny_noise_near_duplicates_{np.dtype(_dt).name}_{_mode}_{_seed}"
            case("conditioning")(_c)


def normal_timing(n=1000, cap=1024, m=1000, repeats=5):
    """Median seconds of ``vmap(normal)`` over ``m`` points at ``n`` data, against the former
    normal (``mean_grad`` normalised, no threshold), float64, jitted, compile excluded."""
    import time

    rng = np.random.default_rng(0)
    X = rng.normal(size=(n, 3))
    X = 0.25 * X / np.linalg.norm(X, axis=1, keepdims=True)
    s = gp.fit(gp.GPISParams(), X, np.zeros(n), capacity=cap)
    Q = jnp.asarray(0.3 * rng.uniform(-1, 1, (m, 3)))

    def former(state, x):
        g = gp.mean_grad(state, x)
        n2 = jnp.dot(g, g)
        ok = n2 > jnp.finfo(g.dtype).tiny
        return jnp.where(ok, g * jax.lax.rsqrt(jnp.where(ok, n2, 1.0)), 0.0)

    out = {}
    for name, f in (("normal", gp.normal), ("former_normal", former)):
        fj = jax.jit(jax.vmap(f, in_axes=(None, 0)))
        fj(s, Q).block_until_ready()
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            fj(s, Q).block_until_ready()
            ts.append(time.perf_counter() - t)
        out[name] = float(np.median(ts))
    out.update(n=n, capacity=cap, points=m, repeats=repeats, load_avg=os.getloadavg())
    return out


def main(argv=None):
    global S
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/results/reliability_core.json")
    ap.add_argument("--no-timing", action="store_true", help="skip the normal() timing")
    args = ap.parse_args(argv)
    S = _sphere_state()
    rows = []
    for cls, name, fn in CASES:
        try:
            held, detail = fn()
        except Exception as e:  # noqa: BLE001 - a crash of the case is a failure, recorded
            held, detail = False, f"crashed: {type(e).__name__}: {e}"[:200]
            traceback.print_exc(limit=2)
        rows.append(dict(cls=cls, case=name, held=bool(held), detail=detail))
        print(f"{'held' if held else 'NOT HELD':9s} {cls:13s} {name:48s} {detail}", flush=True)
    n_held = sum(r["held"] for r in rows)
    print(f"\n{n_held}/{len(rows)} held")
    timing = None
    if not args.no_timing and hasattr(gp.gpis, "normal_rtol"):
        timing = normal_timing()
        print(
            f"normal of {timing['points']} points at n = {timing['n']}: "
            f"{1e3 * timing['normal']:.1f} ms (former {1e3 * timing['former_normal']:.1f} ms)"
        )
    out = dict(
        benchmark="reliability_core",
        jaxgpis=gp.__file__,
        machine=dict(platform=platform.platform(), python=sys.version.split()[0]),
        load_avg=os.getloadavg(),
        jax=jax.__version__,
        held=n_held,
        total=len(rows),
        normal_timing=timing,
        cases=rows,
    )
    if args.out:
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        atomic_write(args.out, json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
