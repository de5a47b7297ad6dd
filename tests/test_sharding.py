"""Sharded sweeps (jaxgpis.sharding): sharded_vmap equals the plain vmap on one device (in this
process), on two forced host devices and on two processes under ``jax.distributed`` (in
subprocesses, since the device count is fixed when JAX starts); padding; bad input.

Targets: ``vmap`` of :func:`jaxgpis.fit` over length scales followed by mean/variance, the
idealised explorer's greedy sliding segment (``sim.kinematic.greedy_segment``, vmapped over
start points) and, marked slow, the MJX batch rollout.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgpis as gp
from jaxgpis.sharding import (
    batch_mesh,
    batch_sharding,
    pad_batch,
    replicate,
    shard_batch,
    sharded_vmap,
    unpad,
)

ROOT = Path(__file__).resolve().parents[1]
RTOL, ATOL = 1e-11, 1e-13  # float64: the sharded program differs only in its per-device batch


def _problem(n=40, q=12, seed=0):
    rng = np.random.default_rng(seed)
    X = jnp.asarray(rng.uniform(-0.4, 0.4, (n, 3)))
    y = jnp.asarray((rng.uniform(size=n) < 0.3).astype(float))
    Xq = jnp.asarray(rng.uniform(-0.5, 0.5, (q, 3)))
    return X, y, Xq


def _score(l, X, y, Xq):
    state = gp.fit(gp.GPISParams(length_scale=l), X, y, capacity=48)
    return gp.predict(state, Xq)


AXES = (0, None, None, None)
LS = jnp.linspace(0.1, 0.4, 5)  # 5 length scales: odd, so two devices need padding
_plain = jax.jit(jax.vmap(_score, in_axes=AXES))  # the unsharded reference


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(JAX_ENABLE_X64="1", OPENBLAS_NUM_THREADS="1", JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    env.update(extra)
    return env


def _run_script(tmp_path: Path, name: str, source: str, args=(), timeout=300, **env):
    script = tmp_path / name
    script.write_text(textwrap.dedent(source))
    p = subprocess.run(
        [sys.executable, str(script), *map(str, args)],
        env=_env(**env),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert p.returncode == 0, f"{name} failed:\n{p.stdout[-3000:]}\n{p.stderr[-6000:]}"
    return p


# ----------------------------------------------------------------------------------------------
# one device (this process)


def test_sharded_vmap_equals_vmap_on_one_device():
    assert len(jax.devices()) == 1
    X, y, Xq = _problem()
    mu, var = sharded_vmap(_score, in_axes=AXES)(LS, X, y, Xq)
    mu_ref, var_ref = _plain(LS, X, y, Xq)
    assert mu.shape == var.shape == (5, 12)
    np.testing.assert_allclose(mu, mu_ref, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(var, var_ref, rtol=RTOL, atol=ATOL)
    assert mu.sharding.spec == jax.sharding.PartitionSpec("batch")
    assert var.dtype == jnp.float64
    # the length scale matters: a wrong mapping (e.g. everything at ls[0]) would not pass
    assert not np.allclose(mu[0], mu[4])


def test_pytree_in_axes_static_args_and_keywords():
    X, y, Xq = _problem(seed=1)

    def f(p, kernel, X, *, capacity):
        state = gp.fit(gp.GPISParams(p["l"], p["noise"][0], p["noise"][1], kernel), X, y, capacity)
        return {"mean": gp.mean(state, Xq[0]), "n": state.n}

    ls, noise = jnp.array([0.15, 0.25]), jnp.array([0.2, 0.4])
    p = {"l": ls, "noise": (noise, 1.0)}
    g = sharded_vmap(f, in_axes=({"l": 0, "noise": (0, None)}, None, None), static_argnums=1)
    out = g(p, "se", X, capacity=64)
    ref = jax.jit(jax.vmap(lambda l, n: f({"l": l, "noise": (n, 1.0)}, "se", X, capacity=64)))
    np.testing.assert_allclose(out["mean"], ref(ls, noise)["mean"], rtol=RTOL, atol=ATOL)
    np.testing.assert_array_equal(out["n"], [40, 40])


def test_chunked_evaluation_equals_vmap():
    X, y, Xq = _problem()
    mu_ref, var_ref = _plain(LS, X, y, Xq)
    # 5 members, 2 at a time: lax.map over chunks plus a remainder
    mu, var = sharded_vmap(_score, in_axes=AXES, chunk=2)(LS, X, y, Xq)
    np.testing.assert_allclose(mu, mu_ref, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(var, var_ref, rtol=RTOL, atol=ATOL)

    # a cond whose branches mix per-member and replicated values (as gpis.add inside the
    # explorer's greedy segment does) must trace under shard_map
    def f(x, c):
        return jax.lax.cond(x > 0, lambda: x * c, lambda: c)

    x = jnp.array([-1.0, 2.0, 3.0])
    np.testing.assert_array_equal(sharded_vmap(f, in_axes=(0, None), chunk=2)(x, 5.0), [5, 10, 15])
    with pytest.raises(ValueError, match="chunk must be 'auto', a positive integer"):
        sharded_vmap(_score, chunk=0)


def test_pad_batch_repeats_the_last_member_and_unpad_cuts_it():
    keys = jax.random.split(jax.random.key(0), 3)
    tree = {"a": np.arange(6.0).reshape(3, 2), "b": jnp.arange(3), "k": keys}
    padded, n = pad_batch(tree, 4)
    assert n == 3
    np.testing.assert_array_equal(padded["a"], [[0, 1], [2, 3], [4, 5], [4, 5]])
    np.testing.assert_array_equal(padded["b"], [0, 1, 2, 2])
    np.testing.assert_array_equal(jax.random.key_data(padded["k"][3]), jax.random.key_data(keys[2]))
    same, n = pad_batch(tree, 3)
    assert same is tree and n == 3
    assert pad_batch(tree, 2, min_size=7)[0]["b"].shape == (8,)
    back = unpad(padded, 3)
    np.testing.assert_array_equal(back["a"], tree["a"])
    np.testing.assert_array_equal(back["b"], tree["b"])
    sharded, n = shard_batch(tree, batch_mesh())
    assert n == 3 and sharded["a"].sharding == batch_sharding(batch_mesh())
    np.testing.assert_array_equal(sharded["a"], tree["a"])
    rep = replicate({"x": np.ones(2), "s": 3.0})
    assert rep["s"] == 3.0 and rep["x"].sharding.spec == jax.sharding.PartitionSpec()


def test_batch_mesh():
    mesh = batch_mesh()
    assert mesh.axis_names == ("batch",) and mesh.shape["batch"] == len(jax.devices())
    assert mesh.axis_types == (jax.sharding.AxisType.Auto,)
    named = batch_mesh(jax.devices()[:1], axis_name="runs")
    assert named.axis_names == ("runs",)
    with pytest.raises(ValueError, match="not an axis"):
        batch_sharding(named, "batch")
    with pytest.raises(ValueError, match="no devices"):
        batch_mesh([])


def test_bad_input_gives_clear_value_errors():
    X, y, Xq = _problem()
    ls = jnp.array([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"different batch sizes \(argument 0: 3, argument 1: 40"):
        sharded_vmap(_score, in_axes=(0, 0, None, None))(ls, X, y, Xq)
    with pytest.raises(ValueError, match="argument 0 is a scalar"):
        sharded_vmap(_score, in_axes=AXES)(0.2, X, y, Xq)
    with pytest.raises(ValueError, match="only 0 .* or None"):
        sharded_vmap(_score, in_axes=(1, None, None, None))(ls, X, y, Xq)
    with pytest.raises(ValueError, match="4 entries .* 3 positional"):
        sharded_vmap(_score, in_axes=AXES)(ls, X, y)
    with pytest.raises(ValueError, match="static argument 1 cannot be batched"):
        sharded_vmap(_score, in_axes=(0, 0, None, None), static_argnums=1)(ls, 3, y, Xq)
    with pytest.raises(ValueError, match="nothing to batch over"):
        sharded_vmap(_score, in_axes=None)(ls, X, y, Xq)
    with pytest.raises(ValueError, match="empty batch"):
        sharded_vmap(_score, in_axes=AXES)(jnp.zeros(0), X, y, Xq)
    with pytest.raises(ValueError, match="not a prefix"):
        sharded_vmap(lambda p: p["a"], in_axes=({"b": 0},))({"a": ls})


# ----------------------------------------------------------------------------------------------
# two forced host devices (subprocess)

TWO_DEVICES = """
import functools
import os
import sys
import warnings

import jax

assert len(jax.devices()) == 2, jax.devices()
assert jax.config.jax_enable_x64
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

import jaxgpis as gp
from jaxgpis import acquisition, shapes
from jaxgpis.sharding import sharded_vmap
from jaxgpis.sim import kinematic
from tests.test_sharding import AXES, LS, _problem, _score

out = {}
# (1) vmap of fit over 5 length scales (odd: padded to 6) + predict
X, y, Xq = _problem()
ls = LS
out["fit_plain"] = jax.jit(jax.vmap(_score, in_axes=AXES))(ls, X, y, Xq)
sweep = sharded_vmap(_score, in_axes=AXES, chunk=None)  # the explicit vmap path
with warnings.catch_warnings(record=True) as caught:  # 2 CPU devices on 2 cores: a warning
    warnings.simplefilter("always")
    out["fit_sharded"] = sweep(ls, X, y, Xq)
cores = len(os.sched_getaffinity(0))
assert any("deadlock" in str(w.message) for w in caught) == (cores <= 2), caught
assert out["fit_sharded"][0].shape == (5, 12)
padded = sharded_vmap(_score, in_axes=AXES, unpad=False)(ls, X, y, Xq)
assert padded[0].shape == (6, 12) and padded[0].sharding.spec == P("batch")
assert len(padded[0].sharding.device_set) == 2
assert sorted(s.data.shape for s in padded[0].addressable_shards) == [(3, 12), (3, 12)]
# a multiple of the device count: no cut, stays sharded (and reuses the padded compilation)
even = sweep(jnp.append(ls, 0.45), X, y, Xq)
assert even[0].sharding.spec == P("batch") and len(even[0].sharding.device_set) == 2
out["fit_even"] = even
hlo = sweep.lower(ls, X, y, Xq)[0].compile().as_text()
assert "f64[3,48,48]" in hlo, "per-device program should hold 3 of the 6 Gram factors"
# the default picks the safe path where the deadlock hazard exists (2 CPU devices, 2 cores)
auto = sharded_vmap(_score, in_axes=AXES)
assert auto.chunk == (1 if cores <= 2 else None), auto.chunk
out["fit_auto"] = auto(ls, X, y, Xq)
out["fit_local"] = sharded_vmap(_score, in_axes=AXES, process_local=True)(ls, X, y, Xq)
chunked = sharded_vmap(_score, in_axes=AXES, chunk=1, unpad=False)(ls, X, y, Xq)
assert len(chunked[0].sharding.device_set) == 2 and chunked[0].shape == (6, 12)
out["fit_chunked"] = tuple(a[:5] for a in chunked)

# (2) the idealised explorer's greedy sliding segment, vmapped over 3 start points
box = shapes.Box()
X0 = jnp.asarray(box.sample_surface(24, 2))
state0 = jax.jit(gp.fit, static_argnums=3)(gp.GPISParams(), X0, jnp.zeros(24), 48)
seg = functools.partial(
    kinematic.greedy_segment, shape=box, acquisition=acquisition.variance, spacing=0.02,
    alpha=0.04, max_steps=16,
)
p0 = jnp.asarray(box.sample_surface(3, 3))
args = (state0, p0, jnp.zeros((3, 3)), jnp.zeros(()), jnp.asarray(0.15), jnp.zeros((17, 3)),
        jnp.int32(0))
axes = (None, 0, 0, None, None, None, None)
def keep(r):  # state.X, p, travel, path, count
    return (r[0].X, r[0].n, r[1], r[3], r[4], r[5])
out["greedy_plain"] = keep(jax.jit(jax.vmap(seg, in_axes=axes))(*args))
r = sharded_vmap(seg, in_axes=axes, unpad=False)(*args)
assert len(r[1].sharding.device_set) == 2 and r[1].shape == (4, 3)
out["greedy_sharded"] = keep(jax.tree.map(lambda a: a[:3], r))

flat = {f"{k}_{i}": np.asarray(v) for k, vs in out.items() for i, v in enumerate(vs)}
np.savez(sys.argv[1], **flat)
"""


def _compare(res, a: str, b: str, n: int) -> None:
    for i in range(n):
        x, y = res[f"{a}_{i}"], res[f"{b}_{i}"]
        assert x.shape == y.shape, (a, b, i)
        np.testing.assert_allclose(x, y, rtol=RTOL, atol=ATOL, err_msg=f"{a} vs {b}, output {i}")


class _Background:
    """A script run in a subprocess, started early so it overlaps the in-process tests."""

    def __init__(self, tmp: Path, name: str, source: str, args=(), **env):
        script = tmp / name
        script.write_text(textwrap.dedent(source))
        self.name = name
        self.proc = subprocess.Popen(
            [sys.executable, str(script), *map(str, args)],
            env=_env(**env),
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    def wait(self, timeout: float = 300) -> None:
        try:
            so, se = self.proc.communicate(timeout=timeout)
        finally:
            self.kill()
        assert self.proc.returncode == 0, f"{self.name} failed:\n{so[-3000:]}\n{se[-6000:]}"

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


@pytest.fixture(scope="module", autouse=True)
def two_devices_run(request, tmp_path_factory):
    """The two-device script, started at the first test of this module when its test is
    selected (it runs on the second core while the in-process tests run)."""
    wanted = any(
        item.name == "test_two_host_devices_sharded_sweeps_equal_plain_vmap"
        for item in request.session.items
    )
    if not wanted:
        yield None
        return
    tmp = tmp_path_factory.mktemp("two_devices")
    out = tmp / "two.npz"
    run = _Background(
        tmp,
        "two_devices.py",
        TWO_DEVICES,
        [out],
        XLA_FLAGS="--xla_force_host_platform_device_count=2",
    )
    yield run, out
    run.kill()


def test_two_host_devices_sharded_sweeps_equal_plain_vmap(two_devices_run):
    run, out = two_devices_run
    run.wait()
    res = np.load(out)
    _compare(res, "fit_sharded", "fit_plain", 2)
    _compare(res, "fit_local", "fit_plain", 2)
    _compare(res, "fit_chunked", "fit_plain", 2)
    _compare(res, "fit_auto", "fit_plain", 2)
    for i in range(2):
        np.testing.assert_allclose(
            res[f"fit_even_{i}"][:5], res[f"fit_plain_{i}"], rtol=RTOL, atol=ATOL
        )
    _compare(res, "greedy_sharded", "greedy_plain", 6)
    # the runs really slid (travel reached, points added) and differ from each other
    travel, n = res["greedy_plain_3"], res["greedy_plain_1"]
    assert np.all(travel >= 0.15) and np.all(n > 24)
    assert np.ptp(res["greedy_plain_2"], axis=0).max() > 0.05


# ----------------------------------------------------------------------------------------------
# two processes under jax.distributed (one CPU device each, gloo collectives; slow: ~10 s of
# CPU for two JAX start-ups and compilations)

TWO_PROCESSES = """
import sys

import jax

jax.distributed.initialize(f"localhost:{sys.argv[2]}", num_processes=2, process_id=int(sys.argv[1]))
pid = jax.process_index()
assert jax.process_count() == 2 and len(jax.devices()) == 2 and len(jax.local_devices()) == 1
import numpy as np
from jax.experimental import multihost_utils

from jaxgpis.sharding import sharded_vmap
from tests.test_sharding import AXES, LS, _problem, _score

X, y, Xq = (np.asarray(a) for a in _problem())
ls = np.asarray(LS)
# every process passes the whole batch; the result is global (read with process_allgather)
mu, var = sharded_vmap(_score, in_axes=AXES)(ls, X, y, Xq)
assert mu.shape == (5, 12) and not mu.is_fully_addressable
mu, var = (multihost_utils.process_allgather(a, tiled=True) for a in (mu, var))
# each process passes its own slice (3 and 2 runs) and gets its own slice back
mine = ls[:3] if pid == 0 else ls[3:]
mu_l, var_l = sharded_vmap(_score, in_axes=AXES, process_local=True)(mine, X, y, Xq)
assert mu_l.shape == (len(mine), 12), mu_l.shape
np.savez(sys.argv[3], mu=mu, var=var, mu_l=np.asarray(mu_l), var_l=np.asarray(var_l))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_processes_under_jax_distributed(tmp_path):
    script = tmp_path / "two_processes.py"
    script.write_text(textwrap.dedent(TWO_PROCESSES))
    port = _free_port()
    outs = [tmp_path / f"p{i}.npz" for i in range(2)]
    procs = [
        subprocess.Popen(
            [sys.executable, str(script), str(i), str(port), str(outs[i])],
            env=_env(),
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    logs = []
    try:
        for p in procs:
            logs.append(p.communicate(timeout=240))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    for p, (so, se) in zip(procs, logs, strict=True):
        assert p.returncode == 0, f"{so[-2000:]}\n{se[-5000:]}"
    mu_ref, var_ref = _plain(LS, *_problem())
    r = [np.load(o) for o in outs]
    for i in range(2):
        np.testing.assert_allclose(r[i]["mu"], mu_ref, rtol=RTOL, atol=ATOL)
        np.testing.assert_allclose(r[i]["var"], var_ref, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(
        np.concatenate([r[0]["mu_l"], r[1]["mu_l"]]), mu_ref, rtol=RTOL, atol=ATOL
    )
    np.testing.assert_allclose(
        np.concatenate([r[0]["var_l"], r[1]["var_l"]]), var_ref, rtol=RTOL, atol=ATOL
    )


# ----------------------------------------------------------------------------------------------
# MJX batch rollout on two forced host devices (slow: two compilations of the rollout program)

MJX_TWO_DEVICES = """
import json
import sys

import jax

assert len(jax.devices()) == 2, jax.devices()
import dataclasses

import numpy as np

from jaxgpis.shapes import Box
from jaxgpis.sharding import sharded_vmap
from jaxgpis.sim.rollout import RolloutConfig, rollout_fn, stack_configs
from jaxgpis.sim.scenes import make_scene

scene = make_scene(Box(size=(0.2, 0.2, 0.2)), probe_start=(0.16, 0.0, 0.0))
base = RolloutConfig(duration=0.8, v_approach=0.25)  # first contact after ~0.25 s
cfgs = [base, dataclasses.replace(base, alpha=0.02),
        dataclasses.replace(base, start_direction=(-1.0, 0.05, 0.05))]
stacked = stack_configs(cfgs)
cfg = jax.tree.map(lambda a: jax.numpy.asarray(a, np.int32 if a.dtype.kind == "i" else float),
                   stacked)
keys = jax.random.split(jax.random.key(3), 3)
batched, d0 = rollout_fn(scene, base, batched=True)
single, _ = rollout_fn(scene, base, batched=False)
plain = batched(scene.mjx_model, d0, cfg, keys)
sh = sharded_vmap(single, in_axes=(None, None, 0, 0), unpad=False)(scene.mjx_model, d0, cfg, keys)
assert len(sh.tip.sharding.device_set) == 2 and sh.tip.shape[0] == 4
sh = jax.tree.map(lambda a: a[:3], sh)
fields = ("status", "tip", "force", "n_points", "travel")
np.savez(sys.argv[1], **{f"plain_{f}": np.asarray(getattr(plain, f)) for f in fields},
         **{f"sharded_{f}": np.asarray(getattr(sh, f)) for f in fields})
print(json.dumps({"status": np.asarray(plain.status).tolist()}))
"""


@pytest.mark.slow
def test_two_host_devices_mjx_batch_rollout_equals_plain(tmp_path):
    pytest.importorskip("mujoco.mjx")
    out = tmp_path / "mjx.npz"
    p = _run_script(
        tmp_path,
        "mjx_two.py",
        MJX_TWO_DEVICES,
        [out],
        timeout=900,
        XLA_FLAGS="--xla_force_host_platform_device_count=2",
    )
    status = json.loads(p.stdout.strip().splitlines()[-1])["status"]
    assert status == [0, 0, 0]
    res = np.load(out)
    np.testing.assert_array_equal(res["sharded_status"], res["plain_status"])
    np.testing.assert_array_equal(res["sharded_n_points"], res["plain_n_points"])
    np.testing.assert_allclose(res["sharded_tip"], res["plain_tip"], atol=1e-9)
    np.testing.assert_allclose(res["sharded_force"], res["plain_force"], atol=1e-6)
    np.testing.assert_allclose(res["sharded_travel"], res["plain_travel"], atol=1e-9)
    assert res["plain_n_points"][:, -1].min() >= 2
