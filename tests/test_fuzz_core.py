"""Table-driven fuzz of the GPIS core's public API (issue 14): every bad input gives a clear error
naming the argument (eagerly, and at trace time for shapes) or a flagged ``status`` with the
previous state unchanged -- never a silent wrong number, a NaN left in the state, or a random
normal. Small sizes and few compilations: the whole file runs in a few seconds."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgpis as gp
from jaxgpis import gpis, numerics, priors
from jaxgpis.gpis import Status

NAN, INF = math.nan, math.inf
CAP = 16
# one compiled fit for every small model of this file (eager fit runs op by op)
_FIT = jax.jit(gp.fit, static_argnums=3)


def _points(dtype, n=6, seed=0, r=0.15):
    P = np.random.default_rng(seed).normal(size=(n, 3))
    return (r * P / np.linalg.norm(P, axis=1, keepdims=True)).astype(dtype)


@pytest.fixture(scope="module")
def s3():
    """A small fitted 3-D value model (float64)."""
    return _FIT(gp.GPISParams(), _points(np.float64), np.zeros(6), CAP)


def _leaves(s):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(s)]


def assert_unchanged(new, old, *, except_status=True):
    """Every leaf of ``new`` equals ``old``'s (status and n_rejected aside)."""
    skip = {"status", "n_rejected"} if except_status else set()
    for f in gpis.GPISState._fields:
        if f in skip:
            continue
        a, b = getattr(new, f), getattr(old, f)
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=f)


def assert_all_finite(s):
    for leaf in _leaves(s):
        assert np.all(np.isfinite(leaf)), leaf


# ------------------------------------------------------------------------------------------
# shapes: single-point functions refuse batches and a wrong d, batch functions a wrong d

SINGLE = ["mean", "variance", "normal", "mean_grad", "variance_grad", "mean_hessian", "kappa"]
SHAPE_CASES = [(name, shape) for name in SINGLE for shape in [(4,), (2,), (3, 3), (1, 3), ()]]


@pytest.mark.parametrize(("name", "shape"), SHAPE_CASES)
def test_single_point_functions_refuse_wrong_shapes(s3, name, shape):
    f = getattr(gpis, name)
    words = rf"{name}: x must have shape \(3,\), got \({', '.join(map(str, shape))}"
    with pytest.raises(gp.GPISError, match=words):
        f(s3, jnp.zeros(shape))


@pytest.mark.parametrize("name", ["mean", "normal", "variance_grad"])
def test_single_point_shape_errors_also_at_trace_time(s3, name):
    f = jax.jit(getattr(gpis, name))
    with pytest.raises(gp.GPISError, match=rf"{name}: x must have shape \(3,\)"):
        f(s3, jnp.zeros(4))
    with pytest.raises(gp.GPISError, match="use jax.vmap"):
        f(s3, jnp.zeros((5, 3)))


@pytest.mark.parametrize("name", ["predict", "kappa_matrix"])
@pytest.mark.parametrize("shape", [(5, 4), (5, 2), (3,), (2, 3, 3)])
def test_batch_functions_refuse_wrong_shapes(s3, name, shape):
    f = getattr(gpis, name)
    with pytest.raises(gp.GPISError, match=rf"{name}: Xq must have shape \(k, 3\)"):
        f(s3, jnp.zeros(shape))
    with pytest.raises(gp.GPISError, match=rf"{name}: Xq must have shape \(k, 3\)"):
        jax.jit(f)(s3, jnp.zeros(shape))


def test_mean_with_weights_checks_the_weights_and_dtype(s3):
    b = gpis.weights(s3)
    with pytest.raises(gp.GPISError, match=r"mean_with_weights: b must have shape \(16,\)"):
        gpis.mean_with_weights(s3, b[:5], jnp.zeros(3))
    with pytest.raises(gp.GPISError, match="real array"):
        gp.mean(s3, np.array(["a", "b", "c"]))
    # integer points are promoted to the state's dtype, not rejected
    assert jax.eval_shape(gp.mean, s3, np.zeros(3, int)).dtype == s3.dtype


UPDATE_SHAPE_CASES = [
    ("add", lambda s: gp.add(s, np.zeros(4), 0.0), r"add: x must have shape \(3,\)"),
    ("add", lambda s: gp.add(s, np.zeros((2, 3)), 0.0), r"use jax.vmap"),
    ("add", lambda s: gp.add(s, np.zeros(3), np.zeros(2)), "y must be a scalar"),
    ("add_many", lambda s: gp.add_many(s, np.zeros((2, 2)), np.zeros(2)), r"\(k, 3\)"),
    ("add_many", lambda s: gp.add_many(s, np.zeros(3), np.zeros(1)), r"x\[None\]"),
    ("add_many", lambda s: gp.add_many(s, np.zeros((2, 3)), np.zeros(3)), r"y must have"),
    ("fit", lambda s: gp.fit(gp.GPISParams(), np.zeros(3), np.zeros(3)), r"X must .*\(k, d\)"),
    ("remove", lambda s: gp.remove(s, 1.5), "integer scalar"),
    ("remove", lambda s: gp.remove(s, 6), r"outside \[0, 6\)"),
    ("add_gradient", lambda s: gp.add_gradient(s, np.zeros(3), np.zeros(2)), r"g must have"),
    ("add_normal", lambda s: gp.add_normal(s, np.zeros(3), np.zeros(3)), "non-zero"),
    ("set_prior", lambda s: gp.set_prior(s, "box"), "PriorParams or None"),
]


@pytest.mark.parametrize(("name", "call", "words"), UPDATE_SHAPE_CASES)
def test_updates_refuse_bad_arguments_and_leave_the_state(s3, name, call, words):
    before = _leaves(s3)
    with pytest.raises(gp.GPISError, match=words) as e:
        call(s3)
    assert name in str(e.value)
    for a, b in zip(before, _leaves(s3), strict=True):
        np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------------------------------
# hyperparameters: host numbers, concrete device values and traced values

PARAM_CASES = [
    ("length_scale", 0.0),
    ("length_scale", -0.2),
    ("length_scale", NAN),
    ("length_scale", jnp.float32(-0.2)),
    ("length_scale", jnp.asarray([0.2, -0.1])),
    ("length_scale", np.float64(INF)),
    ("noise", -1.0),
    ("noise", jnp.asarray(-1e-3)),
    ("noise", INF),
    ("gradient_noise", jnp.asarray(NAN)),
    ("prior_mean", NAN),
    ("prior_mean", jnp.asarray(INF)),
    ("prior_mean", -INF),
    ("length_scale", "0.2"),
]


@pytest.mark.parametrize(("field", "value"), PARAM_CASES)
def test_params_refuse_bad_values_including_device_arrays(field, value):
    with pytest.raises(gp.GPISError, match=rf"GPISParams\.{field} must") as e:
        gp.GPISParams(**{field: value})
    if not isinstance(value, str):
        want = Status.BAD_PRIOR if field == "prior_mean" else Status.BAD_PARAMS
        assert e.value.status == want


def test_params_accept_good_values_and_rebuild_without_checks():
    p = gp.GPISParams(length_scale=jnp.asarray([0.1, 0.2]), noise=jnp.float32(0.0))
    assert p.length_scale.shape == (2,)
    # a pytree rebuild (jit outputs, tree maps) is not validated: no device read per rebuild
    neg = jax.tree.map(lambda v: -jnp.asarray(v), gp.GPISParams())
    assert float(neg.length_scale) == -0.2
    # ... but such parameters are refused where they are used
    with pytest.raises(gp.GPISError, match="length_scale"):
        gp.init(neg, 4)
    with pytest.raises(gp.GPISError, match="length_scale"):
        gp.fit(neg, np.zeros((2, 3)), np.zeros(2))


# (field, traced bad value, status): one row of a vmapped batch of parameter sets each
TRACED_PARAMS = [
    (None, None, Status.OK),
    ("length_scale", -0.2, Status.BAD_PARAMS),
    ("length_scale", 0.0, Status.BAD_PARAMS),
    ("noise", -0.3, Status.BAD_PARAMS),
    ("gradient_noise", NAN, Status.BAD_PARAMS),
    ("prior_mean", INF, Status.BAD_PRIOR),
    ("prior_mean", NAN, Status.BAD_PRIOR),
]


def test_traced_bad_params_are_flagged_never_used(dtype):
    X = _points(dtype)
    fields = ("length_scale", "noise", "prior_mean", "gradient_noise")
    rows = {f: [] for f in fields}
    for field, bad, _ in TRACED_PARAMS:
        for f in fields:
            rows[f].append(bad if f == field else getattr(gp.GPISParams(), f))
    # concrete bad values are refused when GPISParams is built: build it from traced ones
    batch = {f: jnp.asarray(v, dtype) for f, v in rows.items()}
    with pytest.raises(gp.GPISError, match="length_scale"):
        gp.GPISParams(**batch)
    q = jnp.asarray([0.2, 0.0, 0.0], dtype)

    def run(values):
        p = gp.GPISParams(**values)
        s = gp.fit(p, X, np.zeros(6, dtype), capacity=CAP)
        e = gp.add(gp.init(p, CAP, dtype=dtype), jnp.asarray(X[0]), jnp.zeros((), dtype))
        return s.status, s.n, e.status, e.n, gp.mean(s, q), gp.variance(e, q)

    st, n, st_e, n_e, mu, var = (np.asarray(o) for o in jax.jit(jax.vmap(run))(batch))
    want = [int(r[2]) for r in TRACED_PARAMS]
    assert st.tolist() == want and st_e.tolist() == want
    ok = np.asarray(want) == Status.OK
    np.testing.assert_array_equal(n, np.where(ok, 6, 0))
    np.testing.assert_array_equal(n_e, np.where(ok, 1, 0))
    # the predictions of a state with bad parameters are NaN, never a number made with |l|
    assert np.all(np.isfinite(mu[ok])) and np.all(np.isnan(mu[~ok]))
    assert np.all(np.isfinite(var[ok])) and np.all(np.isnan(var[~ok]))


# ------------------------------------------------------------------------------------------
# every rejection path under jit: status flagged, the state unchanged and finite, and later
# good updates give exactly the model without the rejected one


def _base(dtype, kind):
    """A small model with 6 points in a buffer of 16: values without noise (so that a duplicate
    is a bad pivot), values and gradient rows, or values with a prior function."""
    X = _points(dtype)
    if kind == "value":
        return _FIT(gp.GPISParams(noise=0.0), X, np.zeros(6, dtype), CAP)
    if kind == "gradients":
        s = gp.init(gp.GPISParams(), CAP, dtype=dtype, gradients=True)
    else:
        s = gp.init(gp.GPISParams(), CAP, dtype=dtype, prior=priors.constant_prior(1.0, dtype))
    return gp.add_many(s, X, np.zeros(6, dtype))


def _c(dtype, *v):
    """``_c(t, 0)`` a scalar, ``_c(t, 1, 2, 3)`` a vector, ``_c(t, [..], [..])`` rows."""
    return jnp.asarray(v if len(v) > 1 else v[0], dtype)


REJECTIONS = [
    # (name, base kind, jitted update of (state, dtype), expected status)
    ("add NaN x", "value", lambda s, t: gp.add(s, _c(t, NAN, 0, 0), _c(t, 0)), Status.NONFINITE),
    ("add inf y", "value", lambda s, t: gp.add(s, _c(t, 0, 0, 0), _c(t, INF)), Status.NONFINITE),
    ("add duplicate", "value", lambda s, t: gp.add(s, s.X[1], _c(t, 0)), Status.BAD_PIVOT),
    (
        "add_many NaN",
        "value",
        lambda s, t: gp.add_many(s, _c(t, [0, 0, 0], [NAN, 0, 0]), _c(t, 0, 0)),
        Status.NONFINITE,
    ),
    (
        "add_many full",
        "value",
        lambda s, t: gp.add_many(s, jnp.arange(33, dtype=t).reshape(11, 3), jnp.zeros(11, t)),
        Status.FULL,
    ),
    ("remove n", "value", lambda s, t: gp.remove(s, 6), Status.BAD_INDEX),
    (
        "add_normal zero",
        "gradients",
        lambda s, t: gp.add_normal(s, _c(t, 0, 0, 0.2), _c(t, 0, 0, 0), value=0.0),
        Status.NONFINITE,
    ),
    (
        "add_normal NaN",
        "gradients",
        lambda s, t: gp.add_normal(s, _c(t, 0, 0, 0.2), _c(t, NAN, 0, 1), magnitude=2.0),
        Status.NONFINITE,
    ),
    (
        "add_gradient inf",
        "gradients",
        lambda s, t: gp.add_gradient(s, _c(t, 0, 0, 0.2), _c(t, INF, 0, 0)),
        Status.NONFINITE,
    ),
    (
        "add_observations NaN coef",
        "gradients",
        lambda s, t: gp.add_observations(
            s, _c(t, [[0, 0, 0.2]]), _c(t, [[0, NAN, 0, 0]]), _c(t, [0])
        ),
        Status.NONFINITE,
    ),
    (
        "append_block NaN y",
        "value",
        lambda s, t: gpis.append_block(s, _c(t, [[0, 0, 0.2]]), _c(t, [NAN])),
        Status.NONFINITE,
    ),
    (
        "set_prior NaN centre",
        "prior",
        lambda s, t: gp.set_prior(
            s, priors.constant_prior(1.0, t)._replace(center=_c(t, NAN, 0, 0), weight=_c(t, 1))
        ),
        Status.BAD_PRIOR,
    ),
    (
        "set_prior inf m0",
        "prior",
        lambda s, t: gp.set_prior(s, priors.constant_prior(1.0, t)._replace(m0=_c(t, INF))),
        Status.BAD_PRIOR,
    ),
]


@jax.jit
def _follow_and_probe(s, x, q):
    """A good add at ``x``, then the gradients of the mean and of the variance at ``q``."""
    s = gp.add(s, x, jnp.zeros((), s.dtype))
    return s.n, gp.mean_grad(s, q), gp.variance_grad(s, q)


# float64 for every kind of state, float32 (the default dtype) for the value model
REJECTION_RUNS = [(np.float64, k) for k in ("gradients", "prior", "value")] + [
    (np.float32, "value")
]


@pytest.mark.parametrize(
    ("dtype", "kind"), REJECTION_RUNS, ids=[f"{np.dtype(d).name}-{k}" for d, k in REJECTION_RUNS]
)
def test_every_rejection_leaves_the_state_finite_and_unchanged(dtype, kind):
    rows = [r for r in REJECTIONS if r[1] == kind]
    base = _base(dtype, kind)
    # every update of this kind in one compiled program (few compilations)
    outs = jax.jit(lambda s: [update(s, dtype) for _, _, update, _ in rows])(base)
    good = jnp.asarray([0.0, 0.1, 0.05], dtype)
    q = jnp.asarray([0.2, 0.1, 0.0], dtype)
    n_ref, *want = _follow_and_probe(base, good, q)
    assert int(n_ref) == int(base.n) + 1
    for (name, _, _, status), new in zip(rows, outs, strict=True):
        assert int(new.status) == status, (name, Status(int(new.status)))
        assert int(new.n_rejected) == int(base.n_rejected) + 1, name
        assert_unchanged(new, base)
        assert_all_finite(new)
        # a later good update: finite gradients, the same model as without the rejected one
        n, *got = _follow_and_probe(new, good, q)
        assert int(n) == int(n_ref), name
        for g, w in zip(got, want, strict=True):
            assert np.all(np.isfinite(np.asarray(g))), (name, g)
            np.testing.assert_array_equal(np.asarray(g), np.asarray(w), err_msg=name)


def test_rejected_jitted_fit_and_set_prior_none_leave_no_nan(dtype):
    X = _points(dtype)
    X[2, 0] = NAN
    s = _FIT(gp.GPISParams(), X, np.zeros(6, dtype), CAP)
    assert int(s.status) == Status.NONFINITE and int(s.n) == 0
    assert_all_finite(s)
    assert_unchanged(s, gp.init(gp.GPISParams(), CAP, dtype=dtype))

    # set_prior(None) of a state whose (traced) prior_mean is NaN: flagged, w kept finite
    base = _base(dtype, "value")

    def f(m):
        s = base._replace(params=dataclasses.replace(base.params, prior_mean=m))
        return gp.set_prior(s, None)

    after = jax.jit(f)(jnp.asarray(NAN, dtype))
    assert int(after.status) == Status.BAD_PRIOR
    np.testing.assert_array_equal(np.asarray(after.w), np.asarray(base.w))
    assert np.isnan(float(jax.jit(gp.mean)(after, jnp.zeros(3, dtype))))  # the model says NaN


# ------------------------------------------------------------------------------------------
# predictions: NaN in -> NaN out; undefined normals are NaN, not a random unit vector

PREDICTIONS = ["mean", "variance", "normal", "mean_grad", "variance_grad", "mean_hessian"]


@functools.partial(jax.jit, static_argnums=2)
def _all_predictions(s, Q, names=tuple(PREDICTIONS)):
    """Single-point predictions at each row of ``Q`` (vmapped), and predict of ``Q``."""
    single = jax.vmap(lambda q: [getattr(gp, name)(s, q) for name in names])(Q)
    return single, gp.predict(s, Q)


# every prediction on a value model; on the other kinds of state (other kappa and prior code
# paths) the mean, the variance and a gradient
NAN_RUNS = [("value", tuple(PREDICTIONS))] + [
    (k, ("mean", "variance", "mean_grad")) for k in ("empty", "gradients", "prior")
]


@pytest.mark.parametrize(("kind", "names"), NAN_RUNS, ids=[r[0] for r in NAN_RUNS])
def test_a_nan_query_gives_nan_everywhere(kind, names):
    dtype = np.float64
    s = gp.init(gp.GPISParams(), CAP, dtype=dtype) if kind == "empty" else _base(dtype, kind)
    Q = jnp.asarray([[NAN, 0, 0], [0, INF, 0], [0.3, 0, 0]], dtype)
    single, (mu, var) = _all_predictions(s, Q, names)
    for name, out in zip(names, single, strict=True):
        out = np.asarray(out)
        assert np.all(np.isnan(out[:2])), (kind, name, out)
        if name != "normal" or kind != "empty":  # no data: the normal is undefined anyway
            assert np.all(np.isfinite(out[2])), (kind, name, out)
    assert np.all(np.isnan(mu[:2])) and np.all(np.isnan(var[:2]))
    assert np.isfinite(mu[2]) and np.isfinite(var[2])
    # the single-point functions agree with predict where finite
    np.testing.assert_allclose(np.asarray(single[0])[2], mu[2], rtol=1e-12)


def test_a_nan_query_in_float32():
    s = _base(np.float32, "value")
    Q = jnp.asarray([[NAN, 0, 0], [0.3, 0, 0]], np.float32)
    single, (mu, var) = _all_predictions(s, Q)
    for name, out in zip(PREDICTIONS, single, strict=True):
        out = np.asarray(out)
        assert out.dtype == np.float32, name
        assert np.all(np.isnan(out[0])) and np.all(np.isfinite(out[1])), (name, out)
    assert np.isnan(mu[0]) and np.isfinite(mu[1])
    assert abs(float(jnp.linalg.norm(single[2][1])) - 1) < 1e-5


@jax.jit
def _normal_probe(s, c, Q):
    n0 = jax.grad(lambda x: jnp.sum(gpis.normal_or_zero(s, x)))(c)
    normals = jax.vmap(lambda q: gp.normal(s, q))(Q)
    return gp.mean_grad(s, c), gp.normal(s, c), gpis.normal_or_zero(s, c), n0, normals


def test_normal_is_undefined_where_the_gradient_is_round_off(dtype):
    # centre of a regular octahedron of contacts: grad mu is exactly 0 by symmetry, and what
    # the arithmetic leaves (~1e-16 in float64, ~1e-8 in float32) has an arbitrary direction
    P = (0.15 * np.vstack([np.eye(3), -np.eye(3)])).astype(dtype)
    s = _FIT(gp.GPISParams(), P, np.zeros(6, dtype), CAP)
    c = jnp.zeros(3, dtype)
    # ...while points just off the centre, on the surface and outside have unit normals
    Q = jnp.asarray([[0.01, 0.0, 0.0], [0.15, 0.0, 0.0], [0.0, 0.3, 0.1]], dtype)
    g, n, n_or_0, dn, normals = (np.asarray(o) for o in _normal_probe(s, c, Q))
    assert np.linalg.norm(g) < 1e-6
    assert np.all(np.isnan(n))
    np.testing.assert_array_equal(n_or_0, 0.0)
    assert np.all(np.isfinite(dn))  # normal_or_zero: a finite (zero) gradient there
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)


def test_normal_threshold_is_the_documented_one():
    assert gpis.normal_rtol(np.float64) == pytest.approx(1000 * np.finfo(np.float64).eps)
    assert gpis.normal_rtol(np.float32) == pytest.approx(1000 * np.finfo(np.float32).eps)


# ------------------------------------------------------------------------------------------
# the shared validation helpers


@pytest.mark.parametrize(
    ("value", "kw", "ok"),
    [
        (jnp.asarray([0.1, 0.2]), dict(lo=0, lo_open=True), True),
        (jnp.float32(0.0), dict(lo=0), True),
        (jnp.asarray([0.1, -0.2]), dict(lo=0, lo_open=True), False),
        (np.asarray([[1.0, NAN]]), dict(), False),
        (jnp.asarray(2.0), dict(hi=1.0), False),
        (object(), dict(), False),
    ],
)
def test_check_array(value, kw, ok):
    if ok:
        np.testing.assert_array_equal(numerics.check_array(value, "v", **kw), np.asarray(value))
    else:
        with pytest.raises(ValueError, match="v must"):
            numerics.check_array(value, "v", **kw)


def test_nan_unless_finite_derivatives():
    f = lambda x: jnp.sum(x**3) + numerics.nan_unless_finite(x)  # noqa: E731
    probe = jax.jit(lambda x: (f(x), jax.grad(f)(x), jax.hessian(f)(x)))
    x = jnp.asarray([1.0, 2.0])
    v, g, H = probe(x)
    np.testing.assert_allclose(g, 3 * x**2)
    np.testing.assert_allclose(H, np.diag(6 * np.asarray(x)))
    v, g, H = probe(jnp.asarray([1.0, NAN]))
    assert np.isnan(v) and np.all(np.isnan(g)) and np.all(np.isnan(H))
