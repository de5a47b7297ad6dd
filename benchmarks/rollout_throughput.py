"""Throughput of physics exploration runs: batched MJX (jaxgpis.sim.rollout.batch_rollout) vs the
same runs one after another on C MuJoCo with the same controller (jaxgpis.sim.rollout_c).

Reports simulated seconds per wall second and exploration runs per minute for batch sizes
1, 8, 32, 128 (``--quick``: 1, 8, 32 and shorter runs), compile time separately, and for the C
loop the share of wall time spent in ``mj_step`` (the rest is the jitted controller calls from
Python). Writes ``benchmarks/results/rollout_throughput.json``.

    python benchmarks/rollout_throughput.py [--quick] [--x64]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
from _common import Bench, compile_seconds, print_table, write_json  # noqa: F401


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--x64", action="store_true")
    args = ap.parse_args()
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import mujoco
    import numpy as np

    from jaxgpis.shapes import Box
    from jaxgpis.sim.rollout import RolloutConfig, rollout_fn, stack_configs
    from jaxgpis.sim.rollout_c import rollout_c
    from jaxgpis.sim.scenes import make_scene

    duration = 2.0 if args.quick else 4.0
    batches = (1, 8, 32) if args.quick else (1, 8, 32, 128)
    n_c = 3 if args.quick else 6
    bench = Bench("rollout_throughput", quick=args.quick, x64=args.x64, duration=duration,
                  batches=batches, c_runs=n_c)
    scene = make_scene(Box(size=(0.2, 0.2, 0.2)), probe_start=(0.16, 0.0, 0.0))
    base = RolloutConfig(duration=duration)

    def configs(b):
        return [dataclasses.replace(base, alpha=0.03 + 0.02 * (i % 3) / 2, start_jitter=0.003)
                for i in range(b)]

    rows, results = [], {"mjx": [], "c": None}
    # --- C MuJoCo, sequential ---------------------------------------------------------------
    bench.progress("C MuJoCo: warm-up (jit of the controller pieces)")
    t0 = time.perf_counter()
    rollout_c(scene, configs(1)[0], jax.random.key(0))
    c_compile = time.perf_counter() - t0
    keys = jax.random.split(jax.random.key(1), n_c)
    t0 = time.perf_counter()
    for i, c in enumerate(configs(n_c)):
        rollout_c(scene, c, keys[i])
    c_wall = (time.perf_counter() - t0) / n_c
    # pure physics share: the same number of mj_step calls with a constant control
    m, d = scene.mj_model, scene.make_mj_data()
    n_steps = int(round(duration / m.opt.timestep))
    t0 = time.perf_counter()
    for _ in range(n_steps):
        mujoco.mj_step(m, d)
    step_wall = time.perf_counter() - t0
    c_sps = duration / c_wall
    results["c"] = dict(wall_per_run=c_wall, sim_s_per_s=c_sps, runs_per_min=60 / c_wall,
                        warmup_s=c_compile, mj_step_share=step_wall / c_wall,
                        mj_step_only_sim_s_per_s=duration / step_wall)
    rows.append(dict(backend="C MuJoCo seq", batch=1, compile_s=c_compile, wall_s=c_wall,
                     sim_s_per_s=c_sps, runs_per_min=60 / c_wall, vs_C="1.00x"))
    bench.progress(f"C: {c_wall:.3f} s/run, mj_step share {step_wall / c_wall:.1%}")
    # --- MJX batched -------------------------------------------------------------------------
    for b in batches:
        cfg = stack_configs(configs(b))
        f, d0 = rollout_fn(scene, base, batched=True)
        dtype = d0.qpos.dtype
        cfg = jax.tree.map(
            lambda a, dt=dtype: jax.numpy.asarray(a, "int32" if a.dtype.kind == "i" else dt), cfg
        )
        ks = jax.random.split(jax.random.key(2), b)
        bench.progress(f"MJX batch {b}: compiling")
        lower_s, comp_s, compiled = compile_seconds(f, scene.mjx_model, d0, cfg, ks)
        jax.block_until_ready(compiled(scene.mjx_model, d0, cfg, ks))  # warm-up
        reps = 1 if (args.quick or b >= 128) else 2
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            out = jax.block_until_ready(compiled(scene.mjx_model, d0, cfg, ks))
            ts.append(time.perf_counter() - t0)
        wall = float(np.median(ts))
        sps = b * duration / wall
        st = np.asarray(out.status)
        results["mjx"].append(dict(batch=b, lower_s=lower_s, compile_s=comp_s, wall_s=wall,
                                   sim_s_per_s=sps, runs_per_min=60 * b / wall,
                                   env_steps_per_s=b * n_steps / wall, speedup_vs_c=sps / c_sps,
                                   n_ok=int((st == 0).sum())))
        rows.append(dict(backend="MJX vmap", batch=b, compile_s=lower_s + comp_s, wall_s=wall,
                         sim_s_per_s=sps, runs_per_min=60 * b / wall, vs_C=f"{sps / c_sps:.2f}x"))
        bench.progress(f"MJX batch {b}: {wall:.2f} s, {sps:.1f} sim-s/s, {sps / c_sps:.2f}x C")
        bench.check_load(f"batch {b}")
    print_table(rows, ["backend", "batch", "compile_s", "wall_s", "sim_s_per_s", "runs_per_min",
                       "vs_C"], title=f"rollout throughput ({duration:g} s runs, probe on box)")
    out = Path(__file__).parent / "results" / "rollout_throughput.json"
    bench.finish(results, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
