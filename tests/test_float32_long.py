"""Long runs of incremental updates in float32 stay close to the same run in float64.

A probe slides along a long random path over a sphere (contacts, label 0, every 1 cm) with a
free-space sample (label 1) after every fourth contact. The GPIS keeps a sliding window of the last
512 observations: once the buffer is full every :func:`jaxgpis.add` is preceded by
``jaxgpis.remove(state, 0)``, so a run of ``N`` updates is ``N`` adds and ``N - 512`` removes.
The same run is made in float32 and float64, and every 1000 updates the posterior mean and
variance at fixed probe points are compared with

* the float64 run (the drift of float32 incremental updates),
* a fresh float64 batch fit of the current window (the exact answer), and
* a fresh float32 batch fit of that window (the floor: what float32 can do without any history).

Measured (``docs/learning.md`` has the tables): with the paper's hyperparameters the float32 run
stays within 1.4e-4 (mean) and 4.5e-5 (variance) of float64 over 10,000 updates, flat in time and
within 2x (mean) / 5x (variance) of the float32 batch floor: no drift, no remedy needed. With
``sigma_n = 0.05`` the error plateaus after ~200 removes at 3-8x the floor (bounded by the window,
not growing with the run); refactorising every 25 updates brings it back to the floor.

Print the table with ``python tests/test_float32_long.py [N [noise [refactor_every]]]``.
"""

from __future__ import annotations

import sys
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

import jaxgpis
from jaxgpis import learn

CAPACITY = 512
CHECK_EVERY = 1000
RADIUS = 0.15


def sliding_path(n: int, seed: int = 0, step: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """``(n, 3)`` samples along a random sliding path on a sphere and ``(n,)`` 0/1 labels."""
    rng = np.random.default_rng(seed)
    p = np.array([RADIUS, 0.0, 0.0])
    t = np.array([0.0, 1.0, 0.0])
    X, y = np.empty((n, 3)), np.empty(n)
    for i in range(n):
        if i % 5 == 4:  # a free-space sample 3-9 cm off the surface
            X[i] = p * (1.0 + rng.uniform(0.2, 0.6))
            y[i] = 1.0
            continue
        nrm = p / np.linalg.norm(p)
        b = np.cross(nrm, t)
        ang = rng.normal(0.0, 0.35)
        t = np.cos(ang) * t + np.sin(ang) * b
        p = p + step * t
        p = RADIUS * p / np.linalg.norm(p)
        nrm = p / np.linalg.norm(p)
        t = t - (t @ nrm) * nrm
        t /= np.linalg.norm(t)
        X[i] = p
        y[i] = 0.0
    return X, y


def probe_points(seed: int = 1) -> np.ndarray:
    """``(300, 3)`` fixed probes: 200 within 2 cm of the sphere, 100 in free space."""
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = np.concatenate([RADIUS + rng.uniform(-0.02, 0.02, 200), rng.uniform(0.2, 0.3, 100)])
    return d * r[:, None]


def _step(carry, xy, refactor_every: int):
    state, t = carry
    x, c = xy
    if refactor_every:  # the remedy under test: refactorise every k updates (before the k-th)
        due = (t % refactor_every == 0) & (t > 0)
        state = lax.cond(due, learn.refactorize, lambda s: s, state)
    full = state.n >= state.capacity
    state = lax.cond(full, lambda s: jaxgpis.remove(s, jnp.int32(0)), lambda s: s, state)
    state = jaxgpis.add(state, x, c)
    return (state, t + 1), state.status


@partial(jax.jit, donate_argnums=0, static_argnames="refactor_every")
def _chunk(state, t0, X, y, refactor_every: int = 0):
    """``len(X)`` sliding-window updates in one ``lax.scan`` (the state is donated)."""
    step = partial(_step, refactor_every=refactor_every)
    (state, _), status = lax.scan(step, (state, t0), (X, y))
    return state, status


_fit = jax.jit(jaxgpis.fit, static_argnames="capacity")


def _errors(a, b) -> tuple[float, float]:
    return (
        float(np.max(np.abs(np.asarray(a[0], float) - np.asarray(b[0], float)))),
        float(np.max(np.abs(np.asarray(a[1], float) - np.asarray(b[1], float)))),
    )


def run_long(n_updates: int, params=None, refactor_every: int | None = None, seed: int = 0):
    """Run the float32 and float64 sliding-window GPIS side by side.

    Args:
        n_updates: number of :func:`jaxgpis.add` calls (a multiple of ``CHECK_EVERY``).
        params: hyperparameters (the paper's by default).
        refactor_every: if set, call :func:`jaxgpis.learn.refactorize` on the float32 state
            every this many updates, inside the scan, before the update (a divisor of
            ``CHECK_EVERY`` makes every checkpoint see ``refactor_every`` updates since the last
            refactorisation: the worst case).
        seed: path seed.

    Returns:
        ``(records, states)``: a list of dicts, one per checkpoint, with the max abs errors of
        mean (``m_*``) and variance (``v_*``) at the probes (the last also has the run time),
        and the final ``{dtype: state}``.
    """
    params = params or jaxgpis.GPISParams()
    X, y = sliding_path(n_updates, seed)
    Q = probe_points()
    states = {dt: jaxgpis.init(params, CAPACITY, 3, dt) for dt in (jnp.float32, jnp.float64)}
    records, seconds = [], 0.0
    for k in range(n_updates // CHECK_EVERY):
        sl = slice(k * CHECK_EVERY, (k + 1) * CHECK_EVERY)
        t0 = time.perf_counter()
        for dt in states:
            k_ref = refactor_every if dt == jnp.float32 and refactor_every else 0
            states[dt], status = _chunk(
                states[dt],
                jnp.int32(k * CHECK_EVERY),
                jnp.asarray(X[sl], dt),
                jnp.asarray(y[sl], dt),
                refactor_every=k_ref,
            )
            if int(jnp.max(status)) != 0:
                raise RuntimeError(f"{jnp.dtype(dt).name}: an update was rejected ({status.max()})")
        jax.block_until_ready(list(states.values()))
        seconds += time.perf_counter() - t0
        done = (k + 1) * CHECK_EVERY
        s32, s64 = states[jnp.float32], states[jnp.float64]
        Xw, yw = jaxgpis.valid_data(s64)
        batch64 = _fit(params, jnp.asarray(Xw), jnp.asarray(yw), capacity=CAPACITY)
        batch32 = _fit(
            params, jnp.asarray(Xw, jnp.float32), jnp.asarray(yw, jnp.float32), capacity=CAPACITY
        )
        p32 = jaxgpis.predict(s32, jnp.asarray(Q, jnp.float32))
        p64 = jaxgpis.predict(s64, jnp.asarray(Q))
        pb64 = jaxgpis.predict(batch64, jnp.asarray(Q))
        pb32 = jaxgpis.predict(batch32, jnp.asarray(Q, jnp.float32))
        rec = {"updates": done, "n": int(s32.n)}
        for name, (a, b) in {
            "32_vs_64run": (p32, p64),
            "32_vs_64batch": (p32, pb64),
            "64run_vs_64batch": (p64, pb64),
            "32batch_vs_64batch": (pb32, pb64),
        }.items():
            rec["m_" + name], rec["v_" + name] = _errors(a, b)
        records.append(rec)
    records[-1]["seconds"] = seconds
    records[-1]["mean_range"] = float(np.ptp(np.asarray(pb64[0])))
    records[-1]["var_max"] = float(np.max(np.asarray(pb64[1])))
    return records, states


# Tolerances (max abs error at the probes, paper's hyperparameters: posterior mean values span
# about 1.5 and the variance is at most k(x, x) = 5; see docs/learning.md for the measurements).
MEAN_TOL = 1e-3
VAR_TOL = 5e-4


def _check(records):
    for r in records:
        assert r["m_64run_vs_64batch"] < 1e-9 and r["v_64run_vs_64batch"] < 1e-9, r
        assert r["m_32_vs_64run"] < MEAN_TOL and r["v_32_vs_64run"] < VAR_TOL, r
        # no accumulation: incremental float32 is within a small factor of a fresh float32 fit
        assert r["m_32_vs_64batch"] < 5 * r["m_32batch_vs_64batch"] + 1e-4, r
        assert r["v_32_vs_64batch"] < 5 * r["v_32batch_vs_64batch"] + 1e-4, r


def test_float32_sliding_window_2000():
    """2,000 adds and 1,488 removes in float32 track float64 (the default-run version)."""
    records, states = run_long(2000)
    _check(records)
    # refactorize rebuilds exactly what a fresh float32 batch fit of the window gives
    s32 = states[jnp.float32]
    X, y = jaxgpis.valid_data(s32)
    fresh = _fit(s32.params, jnp.asarray(X), jnp.asarray(y), capacity=CAPACITY)
    Q = jnp.asarray(probe_points(), jnp.float32)
    for a, b in zip(
        jaxgpis.predict(learn.refactorize(s32), Q), jaxgpis.predict(fresh, Q), strict=True
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-4)


@pytest.mark.slow
def test_float32_sliding_window_10000():
    """10,000 adds and 9,488 removes in float32 track float64."""
    _check(run_long(10000)[0])


def _print_table(records) -> None:
    cols = [
        "updates",
        "m_32_vs_64run",
        "v_32_vs_64run",
        "m_32_vs_64batch",
        "v_32_vs_64batch",
        "m_32batch_vs_64batch",
        "v_32batch_vs_64batch",
        "m_64run_vs_64batch",
        "v_64run_vs_64batch",
    ]
    print(" ".join(f"{c:>20s}" for c in cols))
    for r in records:
        print(" ".join(f"{r[c]:>20d}" if c == "updates" else f"{r[c]:>20.2e}" for c in cols))
    print({k: v for k, v in records[-1].items() if k in ("seconds", "mean_range", "var_max")})


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10000
    noise = float(sys.argv[2]) if len(sys.argv) > 2 else 0.3
    every = int(sys.argv[3]) if len(sys.argv) > 3 else None
    _print_table(run_long(n, jaxgpis.GPISParams(0.2, noise), refactor_every=every)[0])
