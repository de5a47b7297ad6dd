"""Throughput of physics exploration runs: batched MJX (jaxgpis.sim.physics.mjx_loop) vs the same
runs one after another on C MuJoCo with the same controller (jaxgpis.sim.physics.c_loop).

Two scenes: the probe on a 0.2 m box (paper sec. VII-A) and the 7-joint arm on the upright salad
bowl (restricted above 3 cm below its rim by eq. 32, ``arm_config``; sec. VII-B). For each it
reports simulated seconds per wall second and exploration runs per minute for MJX batch sizes 1,
8, 32, 64, 128 (``--quick``: 1, 8, 32 and shorter runs) beside the C loop, compile time
separately, and where the time goes.

The C loop is the one a careful user writes: the 1 kHz PD law in host NumPy between ``mj_step1``
and ``mj_step2`` (``rollout_c(pd="numpy")``, the default), the 100 Hz IK and the 5 Hz GP tick as
jitted calls. The naive version that calls the jitted PD at every physics step
(``pd="jax"``) is timed too. Its breakdown: ``mj_step`` alone, the host PD alone, the jitted IK
and 5 Hz calls alone (same call counts), the rest is Python glue (contact sensing, statistics).
Writes ``benchmarks/results/rollout_throughput.json`` with the machine's load averages (other
jobs share the 2 cores: compare ratios within one run).

    python benchmarks/rollout_throughput.py [--quick] [--x64] [--robot probe|arm|both]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
from _common import Bench, compile_seconds, print_table  # noqa: E402


def _scene_and_config(robot: str, duration: float):

    from jaxgpis.shapes import Bowl, Box
    from jaxgpis.sim.physics.config import RolloutConfig, arm_config
    from jaxgpis.sim.physics.scene import make_scene

    if robot == "probe":
        scene = make_scene(Box(size=(0.2, 0.2, 0.2)), probe_start=(0.16, 0.0, 0.0))
        return scene, RolloutConfig(duration=duration), "probe on a 0.2 m box"
    bowl = Bowl()
    # the setup of tests/test_arm.py: home beside the bowl, horizontal approach (touch ~2.2 s)
    scene = make_scene(bowl, "arm", arm_home_height=-0.015, arm_home_offset=(0.2, 0.0))
    top = float(bowl.bounds()[1][2])
    cfg = arm_config(scene, z_limit=top - 0.03, start_direction=(-1.0, 0.0, 0.0), duration=duration)
    return scene, cfg, "arm on the upright bowl from the side, z_limit = rim - 3 cm"


def _configs(base, b: int):
    return [
        dataclasses.replace(base, alpha=0.03 + 0.02 * (i % 3) / 2, start_jitter=0.003)
        for i in range(b)
    ]


def _c_breakdown(scene, cfg, n_steps: int) -> dict[str, float]:
    """Wall time of the C loop's parts for one run: ``mj_step`` alone (constant control), the
    host PD alone (with ``mj_step1``/``mj_step2`` and, for the arm, ``mj_jacSite``: what the loop
    does per step besides sensing) and the jitted 100 Hz / 5 Hz calls alone, as often as in a
    run."""
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    from jaxgpis.sim.physics.c_loop import jitted_controller
    from jaxgpis.sim.physics.config import IK_EVERY, SLOW_EVERY
    from jaxgpis.sim.physics.core import robot_of
    from jaxgpis.sim.physics.host_pd import HostPD

    cfg = cfg.resolved(scene)
    m, d = scene.mj_model, scene.make_mj_data()
    t0 = time.perf_counter()
    for _ in range(n_steps):
        mujoco.mj_step(m, d)
    step_s = time.perf_counter() - t0
    dtype = jnp.result_type(float)
    h = float(m.opt.timestep)
    c = dataclasses.replace(cfg.as_arrays(dtype), duration=1.0, capacity=None)
    robot = robot_of(scene)
    ctl = jitted_controller(robot, cfg.gp_capacity(h))
    slow, _ = ctl.init(c, jax.random.key(0))
    d = scene.make_mj_data()
    qa, da, act = scene.qpos_adr, scene.dof_adr, scene.actuator_ids
    q = d.qpos[qa].copy()
    f3 = np.zeros(3)
    qs, qds, n = (np.asarray(a) for a in ctl.ik(slow, c, q, f3, f3))
    hpd = HostPD(cfg, robot.n_joints, robot.kin is not None, h)
    hpd.set_normal(n)
    jp = np.zeros((3, m.nv))
    z = 0.0
    t0 = time.perf_counter()
    for _ in range(n_steps):
        mujoco.mj_step1(m, d)
        J = None
        if robot.kin is not None:
            mujoco.mj_jacSite(m, d, jp, None, scene.tip_site)
            J = jp[:, da]
        u, z = hpd(d.qpos[qa], d.qvel[da], qs, qds, z, f3, J)
        d.ctrl[act] = u
        mujoco.mj_step2(m, d)
    pd_s = time.perf_counter() - t0 - step_s
    t0 = time.perf_counter()
    for _ in range(n_steps // IK_EVERY):
        r = ctl.ik(slow, c, q, f3, f3)
        jax.device_get(r)
    ik_s = time.perf_counter() - t0
    x = np.asarray(robot.pos(jnp.asarray(q)))
    ctl.slow(slow, c, x, f3, np.zeros(3), scene.tip_radius)
    t0 = time.perf_counter()
    for _ in range(n_steps // (IK_EVERY * SLOW_EVERY)):
        s2, sensed = ctl.slow(slow, c, x, f3, np.zeros(3), scene.tip_radius)
        bool(sensed)
    slow_s = time.perf_counter() - t0
    return dict(
        mj_step_s=step_s,
        pd_host_s=max(pd_s, 0.0),
        ik_calls_s=ik_s,
        slow_calls_s=slow_s,
        pd_host_us_per_step=1e6 * max(pd_s, 0.0) / n_steps,
        ik_call_us=1e6 * ik_s / (n_steps // IK_EVERY),
    )


def _mjx_step_only(scene, batch: int, n_steps: int) -> dict[str, float]:
    """``mjx.step`` alone in a ``lax.scan`` (constant control), same compiler options."""
    import jax.numpy as jnp
    from mujoco import mjx

    from jaxgpis.sim.physics.mjx_loop import compiler_options

    m, d0 = scene.mjx_model, scene.make_mjx_data()
    d0 = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch,) + a.shape), d0)

    def run(d):
        d = jax.lax.scan(lambda d, _: (mjx.step(m, d), None), d, None, length=n_steps)[0]
        return jnp.sum(d.qpos) + jnp.sum(d.qvel)  # depends on every step (no dead code)

    f = jax.jit(jax.vmap(run), compiler_options=compiler_options(scene, True))
    lower_s, comp_s, compiled = compile_seconds(f, d0)
    jax.block_until_ready(compiled(d0))
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(d0))
    wall = time.perf_counter() - t0
    return dict(batch=batch, compile_s=lower_s + comp_s, env_steps_per_s=batch * n_steps / wall)


def bench_robot(robot: str, args, bench: Bench) -> tuple[list[dict], dict]:
    import numpy as np

    from jaxgpis.sim.physics.c_loop import rollout_c
    from jaxgpis.sim.physics.config import stack_configs
    from jaxgpis.sim.physics.mjx_loop import rollout_fn

    duration = 2.0 if args.quick else 4.0
    batches = (1, 8, 32) if args.quick else (1, 8, 32, 64, 128)
    n_c = 3 if args.quick else 6
    scene, base, title = _scene_and_config(robot, duration)
    n_steps = int(round(duration / scene.mj_model.opt.timestep))
    rows, res = [], {"scene": title, "duration": duration, "mjx": [], "c": None}
    # --- C MuJoCo, sequential (timed before and after the MJX runs: the load varies) ----------
    bench.progress(f"{robot}: C MuJoCo warm-up (jit of the controller pieces)")
    keys = jax.random.split(jax.random.key(1), n_c)
    t0 = time.perf_counter()
    rollout_c(scene, _configs(base, 1)[0], jax.random.key(0))
    c_warm = time.perf_counter() - t0
    rollout_c(scene, _configs(base, 1)[0], jax.random.key(0), pd="jax")  # warm-up

    cpu_per_run: dict[str, list[float]] = {"numpy": [], "jax": []}

    def time_c(pd: str = "numpy", n: int = n_c) -> tuple[float, int, float]:
        load = bench.check_load(f"{robot} C ({pd} PD)")[0]
        t0, c0 = time.perf_counter(), time.process_time()
        runs = [rollout_c(scene, c, keys[i], pd=pd) for i, c in enumerate(_configs(base, n))]
        cpu_per_run[pd].append((time.process_time() - c0) / n)
        return (time.perf_counter() - t0) / n, sum(int(r.status) == 0 for r in runs), load

    c_before, c_ok, load_before = time_c()
    c_naive, _, load_naive = time_c("jax", max(2, n_c // 2))
    c_wall = c_before
    br = _c_breakdown(scene, base, n_steps)
    parts = br["mj_step_s"] + br["pd_host_s"] + br["ik_calls_s"] + br["slow_calls_s"]
    c_sps = duration / c_wall
    res["c"] = dict(
        pd="numpy (HostPD between mj_step1 and mj_step2)",
        wall_per_run_before=c_before,
        load1_before=load_before,
        warmup_s=c_warm,
        n_ok=c_ok,
        naive_jitted_pd_wall_per_run=c_naive,
        naive_jitted_pd_sim_s_per_s=duration / c_naive,
        naive_load1=load_naive,
        share_mj_step=br["mj_step_s"] / c_wall,
        share_pd_host=br["pd_host_s"] / c_wall,
        share_ik_calls=br["ik_calls_s"] / c_wall,
        share_slow_calls=br["slow_calls_s"] / c_wall,
        share_python_glue=max(0.0, 1 - parts / c_wall),
        pd_host_us_per_step=br["pd_host_us_per_step"],
        ik_call_us=br["ik_call_us"],
        mj_step_only_sim_s_per_s=duration / br["mj_step_s"],
    )
    bench.progress(
        f"{robot} C: {c_wall:.3f} s/run (naive jitted PD: {c_naive:.3f}); mj_step "
        f"{br['mj_step_s'] / c_wall:.1%}, host pd {br['pd_host_s'] / c_wall:.1%} "
        f"({br['pd_host_us_per_step']:.0f} us/step), ik {br['ik_calls_s'] / c_wall:.1%} "
        f"({br['ik_call_us']:.0f} us/call), 5 Hz {br['slow_calls_s'] / c_wall:.1%}"
    )
    # --- MJX batched ---------------------------------------------------------------------------
    f, d0 = rollout_fn(scene, base, batched=True)
    dtype = d0.qpos.dtype
    for b in batches:
        cfg = stack_configs(_configs(base, b))
        cfg = jax.tree.map(
            lambda a, dt=dtype: jax.numpy.asarray(a, "int32" if a.dtype.kind == "i" else dt), cfg
        )
        ks = jax.random.split(jax.random.key(2), b)
        bench.progress(f"{robot} MJX batch {b}: compiling")
        load = bench.check_load(f"{robot} batch {b}")[0]
        lower_s, comp_s, compiled = compile_seconds(f, scene.mjx_model, d0, cfg, ks)
        jax.block_until_ready(compiled(scene.mjx_model, d0, cfg, ks))  # warm-up
        reps = 1 if (args.quick or b >= 128) else 2
        ts, cs = [], []
        for _ in range(reps):
            t0, c0 = time.perf_counter(), time.process_time()
            out = jax.block_until_ready(compiled(scene.mjx_model, d0, cfg, ks))
            ts.append(time.perf_counter() - t0)
            cs.append(time.process_time() - c0)
        wall = float(np.median(ts))
        cpu_run = float(np.median(cs)) / b
        sps = b * duration / wall
        st = np.asarray(out.status)
        res["mjx"].append(
            dict(
                batch=b,
                lower_s=lower_s,
                compile_s=comp_s,
                wall_s=wall,
                sim_s_per_s=sps,
                runs_per_min=60 * b / wall,
                env_steps_per_s=b * n_steps / wall,
                us_per_env_step=1e6 * wall / (b * n_steps),
                n_ok=int((st == 0).sum()),
                load1=load,
                cpu_s_per_run=cpu_run,
            )
        )
        bench.progress(
            f"{robot} MJX batch {b}: {wall:.2f} s, {sps:.1f} sim-s/s (C before: "
            f"{c_sps:.2f}), {int((st == 0).sum())}/{b} ok"
        )
    c_after, c_ok2, load_after = time_c()
    c_wall = 0.5 * (c_before + c_after)
    c_sps = duration / c_wall
    res["c"].update(
        wall_per_run_after=c_after,
        load1_after=load_after,
        wall_per_run=c_wall,
        cpu_s_per_run=float(np.median(cpu_per_run["numpy"])),
        naive_jitted_pd_cpu_s_per_run=float(np.median(cpu_per_run["jax"])),
        sim_s_per_s=c_sps,
        runs_per_min=60 / c_wall,
        env_steps_per_s=n_steps / c_wall,
        n_ok=min(c_ok, c_ok2),
    )
    bench.progress(
        f"{robot} C again: {c_after:.3f} s/run (before {c_before:.3f}); ratios use the mean"
    )
    rows.append(
        dict(
            robot=robot,
            backend="C MuJoCo seq",
            batch=1,
            compile_s=c_warm,
            wall_s=c_wall,
            sim_s_per_s=c_sps,
            runs_per_min=60 / c_wall,
            vs_C="1.00x",
            cpu_vs_C="1.00x",
            load1=f"{load_before:.1f}/{load_after:.1f}",
        )
    )
    cc = res["c"]
    rows.append(
        dict(
            robot=robot,
            backend="C MuJoCo seq, jitted PD",
            batch=1,
            compile_s=float("nan"),
            wall_s=c_naive,
            sim_s_per_s=duration / c_naive,
            runs_per_min=60 / c_naive,
            vs_C=f"{c_wall / c_naive:.2f}x",
            cpu_vs_C=f"{cc['cpu_s_per_run'] / cc['naive_jitted_pd_cpu_s_per_run']:.2f}x",
            load1=f"{load_naive:.1f}",
        )
    )
    for r in res["mjx"]:
        r["speedup_vs_c"] = r["sim_s_per_s"] / c_sps
        # the same ratio in process CPU time (all threads), less sensitive to other jobs
        r["cpu_speedup_vs_c"] = res["c"]["cpu_s_per_run"] / r["cpu_s_per_run"]
        rows.append(
            dict(
                robot=robot,
                backend="MJX vmap",
                batch=r["batch"],
                compile_s=r["lower_s"] + r["compile_s"],
                wall_s=r["wall_s"],
                sim_s_per_s=r["sim_s_per_s"],
                runs_per_min=r["runs_per_min"],
                vs_C=f"{r['speedup_vs_c']:.2f}x",
                cpu_vs_C=f"{r['cpu_speedup_vs_c']:.2f}x",
                load1=f"{r['load1']:.1f}",
            )
        )
    # --- MJX physics alone (where the batched time goes) ---------------------------------------
    res["mjx_step_only"] = []
    for b in (1, 32):
        r = _mjx_step_only(scene, b, 500)
        res["mjx_step_only"].append(r)
        bench.progress(f"{robot} mjx.step alone, batch {b}: {r['env_steps_per_s']:.0f} env-steps/s")
    return rows, res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--x64", action="store_true")
    ap.add_argument("--robot", choices=("probe", "arm", "both"), default="both")
    args = ap.parse_args()
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    robots = ("probe", "arm") if args.robot == "both" else (args.robot,)
    bench = Bench(
        "rollout_throughput",
        quick=args.quick,
        x64=args.x64,
        robots=robots,
        batches=(1, 8, 32) if args.quick else (1, 8, 32, 64, 128),
        c_runs=3 if args.quick else 6,
        duration=2.0 if args.quick else 4.0,
    )
    rows, results = [], {}
    for robot in robots:
        r, res = bench_robot(robot, args, bench)
        rows += r
        results[robot] = res
    print_table(
        rows,
        [
            "robot",
            "backend",
            "batch",
            "compile_s",
            "wall_s",
            "sim_s_per_s",
            "runs_per_min",
            "vs_C",
            "cpu_vs_C",
            "load1",
        ],
        title=f"rollout throughput ({bench.config['duration']:g} s runs)",
    )
    out = Path(__file__).parent / "results" / "rollout_throughput.json"

    def one_robot(config: dict) -> dict:  # a run's settings without its robot list
        return {k: v for k, v in config.items() if k != "robots"}

    for res in results.values():  # each robot's section carries its own run's settings and load
        res["started_utc"] = bench.started
        res["load_average_start"] = bench.load_start
        res["config"] = one_robot(bench.config)
    if args.robot != "both" and out.exists():  # keep the other robot's section of an earlier run
        import json

        old_data = json.loads(out.read_text())
        old = old_data.get("results", {})
        for v in old.values():  # a section of before per-robot settings: the file's
            v.setdefault("config", one_robot(old_data["config"]))
        results = {**{k: v for k, v in old.items() if k not in results}, **results}
        # the file's robot list is every section it holds, in the usual order
        bench.config["robots"] = [r for r in ("probe", "arm") if r in results]
    bench.finish(results, out)


if __name__ == "__main__":
    main()
