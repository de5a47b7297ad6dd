"""Sweep throughput with :func:`jaxgpis.sharding.sharded_vmap` on 1 and 2 (forced host) devices.

Run from the repository root::

    .venv/bin/python benchmarks/sweep.py              # fit, greedy, MJX; ~10-15 min on 2 cores
    .venv/bin/python benchmarks/sweep.py --quick      # smaller batches, fewer repeats
    .venv/bin/python benchmarks/sweep.py --targets fit,greedy --devices 1,2,4

Three sweeps, each one ``sharded_vmap`` call whose batch axis is split over a mesh of all
devices (float64):

* ``fit``: ``B`` GPIS fits over length scales (``n = 500`` points of the box, capacity 512),
  each followed by ``predict`` (mean and variance) at 1,000 query points: fits per second;
* ``greedy``: the idealised explorer's greedy sliding segment
  (``jaxgpis.sim.kinematic.greedy_segment``: GP update + eq.-28 step per sample, in a
  ``while_loop``) from ``B`` start points on the box, 0.3 m of travel each, GP of 200 surface
  points: segments per second;
* ``mjx``: ``B`` closed-loop MJX rollouts of 1 s (probe on a box, the jitted single-run program
  of ``rollout_fn``, vmapped): rollouts per minute.

Each sweep runs in two per-device modes: ``vmap`` (the default of ``sharded_vmap``: each device
evaluates its share as one vmap) and ``chunk=1`` (each device loops over its share one member at
a time, ``shard_map`` + ``lax.map``).

XLA fixes the device count when JAX starts, so every (device count, sweep, mode) runs in its own
subprocess of this script (``--worker``) with ``XLA_FLAGS=--xla_force_host_platform_device_count=k``
and a time limit: on XLA:CPU with as many devices as cores, jaxlib 0.10.2's batched LAPACK
kernels (Cholesky, triangular solve) can deadlock (each device program blocks a thread of the
shared intra-op pool waiting for sub-tasks queued on that same pool); such a run is reported as
``timeout``. Compile time (lower + compile) is reported apart from the steady state, the median
over repeats of the whole user-visible call (padding, placement, run, unpadding).

**Caveat.** Forced host devices are not extra hardware: they split the *same* CPU cores (2 on
the development machine), and one CPU device already spreads batched LAPACK calls over all
cores. A 2-device number here shows how two device programs share 2 cores, not what 2 GPUs give;
on real accelerators each device brings its own compute and the independent batch members need
no communication. Results: table on stdout, JSON in ``benchmarks/results/sweep.json``.
OpenBLAS runs single-threaded unless ``OPENBLAS_NUM_THREADS`` is set.
"""

from __future__ import annotations

import os

# Multi-threaded OpenBLAS degrades badly when jobs share the two cores: one thread gives stable
# timings. Set before the first import of numpy; an explicit OPENBLAS_NUM_THREADS wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
CAVEAT = (
    "forced host devices (--xla_force_host_platform_device_count) share the same CPU cores "
    "(2 here): a 2-device number shows how two device programs share those cores, not what "
    "two GPUs give"
)
MODES = {"vmap": None, "chunk1": 1}


# ----------------------------------------------------------------------------------------------
# worker: one device count, one sweep, one mode, in its own process


def _worker(args: argparse.Namespace) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, str(HERE))
    sys.path.insert(0, str(ROOT))
    from _common import block, time_calls

    import jaxgpis as gp
    from jaxgpis import acquisition, shapes
    from jaxgpis.sharding import sharded_vmap

    n_dev = len(jax.devices())
    assert n_dev == args.devices, (n_dev, args.devices)
    quick, chunk = args.quick, MODES[args.mode]
    box = shapes.Box()
    extra: dict = {}

    if args.target == "fit":
        B, repeats, unit, per = (8, 3, "fits/s", 1.0) if quick else (16, 7, "fits/s", 1.0)
        X = jnp.asarray(box.sample_surface(500, 0))
        Xq = jnp.asarray(np.random.default_rng(1).uniform(-0.4, 0.4, (1000, 3)))

        def score(l, X, y, Xq):
            state = gp.fit(gp.GPISParams(length_scale=l), X, y, capacity=512)
            return gp.predict(state, Xq)

        fn, axes = score, (0, None, None, None)
        call = (jnp.linspace(0.1, 0.4, B), X, jnp.zeros(500), Xq)
    elif args.target == "greedy":
        from jaxgpis.sim import kinematic

        B, repeats, unit, per = (4, 3, "segments/s", 1.0) if quick else (8, 5, "segments/s", 1.0)
        X0 = jnp.asarray(box.sample_surface(200, 2))
        state0 = jax.jit(gp.fit, static_argnums=3)(gp.GPISParams(), X0, jnp.zeros(200), 256)
        max_steps = 32
        fn = functools.partial(
            kinematic.greedy_segment,
            shape=box,
            acquisition=acquisition.variance,
            spacing=0.02,
            alpha=0.04,
            max_steps=max_steps,
        )
        axes = (None, 0, 0, None, None, None, None)
        call = (
            state0,
            jnp.asarray(box.sample_surface(B, 3)),
            jnp.zeros((B, 3)),
            jnp.zeros(()),
            jnp.asarray(0.3),
            jnp.zeros((max_steps + 1, 3)),
            jnp.int32(0),
        )
    elif args.target == "mjx":
        import dataclasses

        from jaxgpis.sim.rollout import RolloutConfig, rollout_fn, stack_configs
        from jaxgpis.sim.scenes import make_scene

        B, duration = (2, 1.0) if quick else (4, 1.0)
        repeats, unit, per = (2 if quick else 3), "rollouts/min", 60.0
        scene = make_scene(shapes.Box(size=(0.2, 0.2, 0.2)), probe_start=(0.16, 0.0, 0.0))
        base = RolloutConfig(duration=duration, v_approach=0.25)
        cfgs = [dataclasses.replace(base, alpha=0.03 + 0.01 * (i % 3)) for i in range(B)]
        fn, d0 = rollout_fn(scene, base, batched=False)
        dt = d0.qpos.dtype
        cfg = jax.tree.map(
            lambda a: jnp.asarray(a, jnp.int32 if a.dtype.kind == "i" else dt),
            stack_configs(cfgs),
        )
        axes = (None, None, 0, 0)
        call = (scene.mjx_model, d0, cfg, jax.random.split(jax.random.key(2), B))
        extra["sim_seconds_per_run"] = duration
    else:
        raise ValueError(f"unknown target {args.target!r}")

    sweep = sharded_vmap(fn, in_axes=axes, chunk=chunk)
    t0 = time.perf_counter()
    lowered, _, _ = sweep.lower(*call)
    t1 = time.perf_counter()
    lowered.compile()
    t2 = time.perf_counter()
    out = block(sweep(*call))  # the jit call reuses the compilation
    timing = time_calls(sweep, call, repeats=repeats, warmup=1)
    leaf = jax.tree.leaves(out)[0]
    row = dict(
        target=args.target,
        mode=args.mode,
        devices=n_dev,
        batch=B,
        lower_s=t1 - t0,
        compile_s=t2 - t1,
        wall=timing.as_dict(),
        throughput=B * per / timing.median,
        unit=unit,
        out_devices=len(leaf.sharding.device_set),
        **extra,
    )
    if args.target == "greedy":
        row["travel"] = np.asarray(out[3]).round(3).tolist()
    if args.target == "mjx":
        row["status"] = np.asarray(out.status).tolist()
        row["sim_s_per_s"] = B * extra["sim_seconds_per_run"] / timing.median
    print(
        f"  [devices={n_dev} {args.target} {args.mode}] B={B}: compile {t2 - t1:.2f} s, "
        f"{timing.median * 1e3:.1f} ms/call, {row['throughput']:.3g} {unit}",
        flush=True,
    )
    return row


# ----------------------------------------------------------------------------------------------
# driver


def _run_worker(k: int, target: str, mode: str, quick: bool, limit: float) -> dict:
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={k}"
    ).strip()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "w.json"
        cmd = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--worker",
            "--devices",
            str(k),
            "--targets",
            target,
            "--mode",
            mode,
            "--out",
            str(out),
        ]
        if quick:
            cmd.append("--quick")
        base = dict(target=target, mode=mode, devices=k)
        try:
            p = subprocess.run(
                cmd, env=env, cwd=ROOT, timeout=limit, capture_output=True, text=True
            )
        except subprocess.TimeoutExpired:
            return {**base, "error": f"timeout after {limit:.0f} s (deadlock)"}
        sys.stdout.write("".join(ln + "\n" for ln in p.stdout.splitlines() if "[devices=" in ln))
        if p.returncode != 0:
            tail = p.stderr.strip().splitlines()[-1:] or ["?"]
            return {**base, "error": f"exit {p.returncode}: {tail[0][:200]}"}
        return json.loads(out.read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--devices", default="1,2", help="comma-separated device counts")
    ap.add_argument("--targets", default="fit,greedy,mjx", help="fit, greedy, mjx")
    ap.add_argument("--modes", default="vmap,chunk1", help="vmap, chunk1")
    ap.add_argument("--mode", default="vmap", help=argparse.SUPPRESS)
    ap.add_argument("--limit", type=float, default=None, help="seconds per worker")
    ap.add_argument("--out", default=None)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        args.devices, args.target = int(args.devices), args.targets
        from jaxgpis.io import atomic_write

        atomic_write(args.out, json.dumps(_worker(args), default=float))
        return

    sys.path.insert(0, str(HERE))
    from _common import Bench, fmt_seconds, print_table

    counts = [int(c) for c in args.devices.split(",")]
    targets = args.targets.split(",")
    modes = args.modes.split(",")
    if "mjx" in targets:
        try:
            import mujoco.mjx  # noqa: F401
        except ImportError:
            print("mujoco.mjx not installed: mjx sweep skipped", flush=True)
            targets.remove("mjx")
    bench = Bench(
        "sweep", quick=args.quick, devices=counts, targets=targets, modes=modes, caveat=CAVEAT
    )
    rows: list[dict] = []
    for target in targets:
        limit = args.limit or (600.0 if target == "mjx" else 120.0)
        for mode in modes:
            for k in counts:
                bench.progress(f"{target}, {mode}, {k} device(s)")
                rows.append(_run_worker(k, target, mode, args.quick, limit))
                if "error" in rows[-1]:
                    bench.progress(f"  {rows[-1]['error']}")
                bench.check_load(f"{target} {mode} {k}")

    ref = {
        (r["target"], r["mode"]): r["throughput"]
        for r in rows
        if r["devices"] == min(counts) and "throughput" in r
    }
    table = []
    for r in rows:
        if "error" in r:
            table.append(
                dict(sweep=r["target"], mode=r["mode"], devices=r["devices"], throughput=r["error"])
            )
            continue
        base = ref.get((r["target"], r["mode"]))
        table.append(
            dict(
                sweep=r["target"],
                mode=r["mode"],
                devices=r["devices"],
                batch=r["batch"],
                compile=fmt_seconds(r["compile_s"]),
                median=fmt_seconds(r["wall"]["median"]),
                spread=f"{r['wall']['spread']:.0%}",
                throughput=f"{r['throughput']:.3g} {r['unit']}",
                vs_1=f"{r['throughput'] / base:.2f}x" if base else "-",
                out_on=r["out_devices"],
            )
        )
    print_table(
        table,
        [
            "sweep",
            "mode",
            "devices",
            "batch",
            "compile",
            "median",
            "spread",
            "throughput",
            "vs_1",
            "out_on",
        ],
        title="sweep throughput (float64; steady state = median of the whole call)",
    )
    print(f"CAVEAT: {CAVEAT}", flush=True)
    bench.finish({"caveat": CAVEAT, "rows": rows}, args.out or RESULTS / "sweep.json")


if __name__ == "__main__":
    main()
