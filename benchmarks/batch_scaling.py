"""Why a batch of 128 MJX runs is slower per run than a batch of 32 (probe on the 0.2 m box;
``--robot arm``: the 7-joint arm on the upright bowl of ``rollout_throughput.py``, batches 8 to
128 and 128 as chunks of 8 and 32, into ``batch_scaling_arm.json``).

Measured in one process, interleaved (the machine is shared; ratios within one run):

* per-run wall time of ``batch_rollout`` at batch 32, 64 and 128 (one ``vmap``);
* the same 128 runs as 4 chunks of 32 inside one compiled program (``batch_rollout(...,
  chunk=32)``: ``lax.map`` over ``vmap``-ed chunks) and as 2 chunks of 64: if the chunked
  batch is as fast per run as batch 32, the cost comes from the size of the batch's working set
  (cache), not from the work or from dispatch;
* ``mjx.step`` alone in a ``lax.scan`` at batch 32 and 128 (constant control), to see whether the
  physics or the GP/controller part degrades;
* wall time and process CPU time (all threads; far less sensitive to other jobs on the shared
  machine than wall time; CPU / wall = the busy threads);
* the bytes per run of the loop's carry (``mjx.Data`` + GPIS + controller state) and of the
  recorded history, against the cache sizes of this CPU (``/sys/devices/system/cpu``).

Writes ``benchmarks/results/batch_scaling.json``. For the thread-pool question run it again on one
core with one XLA thread::

    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false" taskset -c 0 \
        python benchmarks/batch_scaling.py --out batch_scaling_1core.json

    python benchmarks/batch_scaling.py [--duration 2.0] [--reps 2]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import Bench, compile_seconds, print_table  # noqa: E402


def cache_sizes() -> dict[str, str]:
    out = {}
    base = Path("/sys/devices/system/cpu/cpu0/cache")
    for idx in sorted(base.glob("index*")) if base.exists() else []:
        try:
            lvl = (idx / "level").read_text().strip()
            typ = (idx / "type").read_text().strip()
            out[f"L{lvl} {typ}"] = (idx / "size").read_text().strip()
        except OSError:
            pass
    return out


def tree_bytes(tree) -> int:
    return int(sum(np.asarray(a).nbytes for a in jax.tree.leaves(tree)))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--out", default=None, help="file name under results/")
    ap.add_argument("--robot", choices=("probe", "arm"), default="probe")
    args = ap.parse_args()
    if args.out is None:
        args.out = "batch_scaling.json" if args.robot == "probe" else "batch_scaling_arm.json"
    from mujoco import mjx

    from jaxgpis.shapes import Box
    from jaxgpis.sim.physics.config import RolloutConfig, stack_configs
    from jaxgpis.sim.physics.mjx_loop import build_loop, compiler_options, rollout_fn
    from jaxgpis.sim.physics.scene import make_scene

    if args.robot == "probe":
        scene = make_scene(Box(size=(0.2, 0.2, 0.2)), probe_start=(0.16, 0.0, 0.0))
        base = RolloutConfig(duration=args.duration)
        variants = [(32, None), (64, None), (128, None), (128, 32), (128, 64)]
    else:  # the arm scene and config of rollout_throughput.py
        from rollout_throughput import _scene_and_config

        scene, base, _ = _scene_and_config("arm", args.duration)
        variants = [(8, None), (32, None), (64, None), (128, None), (128, 8), (128, 32)]
    bench = Bench(
        "batch_scaling",
        robot=args.robot,
        duration=args.duration,
        reps=args.reps,
        caches=cache_sizes(),
        xla_flags=os.environ.get("XLA_FLAGS", ""),
        cpu_affinity=sorted(os.sched_getaffinity(0)),
    )
    n_steps = int(round(args.duration / scene.mj_model.opt.timestep))

    def configs(b):
        cs = [
            dataclasses.replace(base, alpha=0.03 + 0.01 * (i % 3), start_jitter=0.003)
            for i in range(b)
        ]
        c = stack_configs(cs).resolved(scene)
        return jax.tree.map(lambda a: jnp.asarray(a, "int32" if a.dtype.kind == "i" else float), c)

    compiled = {}
    for b, ch in variants:
        f, d0 = rollout_fn(scene, base, batched=True, chunk=ch)
        cfg, ks = configs(b), jax.random.split(jax.random.key(0), b)
        bench.progress(f"compiling batch {b} chunk {ch}")
        lo, co, exe = compile_seconds(f, scene.mjx_model, d0, cfg, ks)
        jax.block_until_ready(exe(scene.mjx_model, d0, cfg, ks))
        compiled[(b, ch)] = (exe, d0, cfg, ks, lo + co)
    # mjx.step alone
    m = scene.mjx_model

    def step_only(b):
        d0 = jax.tree.map(lambda a: jnp.broadcast_to(a, (b,) + a.shape), scene.make_mjx_data())

        def run(d):
            d = jax.lax.scan(lambda d, _: (mjx.step(m, d), None), d, None, length=n_steps)[0]
            return jnp.sum(d.qpos) + jnp.sum(d.qvel)

        # the options the loop itself is compiled with (the arm's deep chain on CPU)
        f = jax.jit(jax.vmap(run), compiler_options=compiler_options(scene, batched=True))
        _, _, exe = compile_seconds(f, d0)
        jax.block_until_ready(exe(d0))
        return exe, d0

    # the chunked program computes the same runs (each run is independent of the others)
    outs = {k: compiled[k][0](scene.mjx_model, *compiled[k][1:4]) for k in ((128, None), (128, 32))}
    same = float(
        np.max(np.abs(np.asarray(outs[(128, None)].tip) - np.asarray(outs[(128, 32)].tip)))
    )
    bench.progress(f"chunked vs one vmap: max |tip difference| {same:.3g} m")
    steps = {b: step_only(b) for b in (32, 128)}
    times: dict = {k: [] for k in list(compiled) + [("step", 32), ("step", 128)]}
    cpu: dict = {k: [] for k in times}  # process CPU time (all threads): robust to other load
    loads = []
    for _ in range(args.reps):  # interleaved repeats
        for k, (exe, d0, cfg, ks, _) in compiled.items():
            loads.append(bench.check_load(str(k))[0])
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(exe(scene.mjx_model, d0, cfg, ks))
            times[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
        for b, (exe, d0) in steps.items():
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(exe(d0))
            times[("step", b)].append(time.perf_counter() - t0)
            cpu[("step", b)].append(time.process_time() - c0)
    # sizes per run
    c1 = jax.tree.map(lambda a: a[0], configs(1))
    d0 = scene.make_mjx_data()

    def init_carry(d0, cfg, key):
        loop = build_loop(scene.mjx_model, cfg, scene, c1.gp_capacity(0.001))
        return loop.init(d0, key)

    carry = jax.jit(init_carry)(d0, c1, jax.random.key(0))
    rows, res = [], {"runs": []}
    t32 = np.median(times[(32, None)]) / 32
    c32 = np.median(cpu[(32, None)]) / 32
    for (b, ch), v in times.items():
        if b == "step":
            continue
        per = float(np.median(v)) / b
        per_cpu = float(np.median(cpu[(b, ch)])) / b
        r = dict(
            batch=b,
            chunk=ch,
            wall_s=[float(x) for x in v],
            cpu_s=[float(x) for x in cpu[(b, ch)]],
            per_run_ms=1e3 * per,
            per_run_vs_batch32=per / t32,
            per_run_cpu_ms=1e3 * per_cpu,
            per_run_cpu_vs_batch32=per_cpu / c32,
            threads_busy=float(np.median(cpu[(b, ch)]) / np.median(v)),
            compile_s=compiled[(b, ch)][4],
        )
        res["runs"].append(r)
        rows.append(
            {
                k: r[k]
                for k in (
                    "batch",
                    "chunk",
                    "per_run_ms",
                    "per_run_vs_batch32",
                    "per_run_cpu_ms",
                    "per_run_cpu_vs_batch32",
                    "threads_busy",
                )
            }
        )
    s32 = np.median(times[("step", 32)]) / 32
    s128 = np.median(times[("step", 128)]) / 128
    sc32 = np.median(cpu[("step", 32)]) / 32
    sc128 = np.median(cpu[("step", 128)]) / 128
    res["mjx_step_only"] = dict(
        per_env_step_us_32=1e6 * s32 / n_steps,
        per_env_step_us_128=1e6 * s128 / n_steps,
        ratio_128_vs_32=s128 / s32,
        cpu_per_env_step_us_32=1e6 * sc32 / n_steps,
        cpu_per_env_step_us_128=1e6 * sc128 / n_steps,
        cpu_ratio_128_vs_32=sc128 / sc32,
    )
    res["bytes_per_run"] = dict(
        carry=tree_bytes(carry),
        mjx_data=tree_bytes(d0),
        gpis=tree_bytes(carry.slow.gp),
        history_per_run=int(
            (n_steps // 10) * (3 + 1 + 1 + scene.n_joints) * 4 + (n_steps // 200) * 10 * 4
        ),
    )
    res["loads"] = loads
    res["chunked_vs_vmap_max_tip_difference_m"] = same
    print_table(rows, list(rows[0]), title="per-run time against batch and chunking")
    bench.progress(f"mjx.step alone: {res['mjx_step_only']}; bytes/run: {res['bytes_per_run']}")
    bench.finish(res, Path(__file__).parent / "results" / args.out)


if __name__ == "__main__":
    main()
