"""First-contact impacts of the physics loops over 8 approach directions (issue: impacts within the
force limit).

The approach slows down from ``v_approach`` to ``v_contact`` within ``slow_distance`` of the
predicted surface (the approach box, by default the object's bounds) and is a guarded move (it
presses at the controller's ``v_n`` once the filtered force reads ``touch_force``);
``impact_force`` is the peak filtered force during the first 0.5 s after the first touch.

* probe on the default sphere (radius 0.15 m) from 8 directions around it (4 azimuths level with
  the centre, 4 from 30 degrees above), start 0.3 m from the surface (``start_offset``), one MJX
  batch; the same without the slow-down (``v_contact = v_approach``) for comparison;
* the 7-joint arm above the upright bowl (its default scene, home 15 cm above the rim), towards
  8 points on the rim (azimuths 0, 45, ..., 315 degrees), one MJX batch, with the arm's settings
  of ``arm_config`` (also without the slow-down).

Writes ``benchmarks/results/physics_impacts.json``.

    python benchmarks/physics_impacts.py [--robot probe|arm|both]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
from _common import Bench, print_table  # noqa: E402


def sphere_directions() -> np.ndarray:
    az = np.radians(np.arange(8) * 45.0)
    el = np.radians(np.where(np.arange(8) % 2 == 0, 0.0, 30.0))
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)


def probe_configs(slow: bool):
    from jaxgpis.shapes import Sphere
    from jaxgpis.sim.physics.config import RolloutConfig
    from jaxgpis.sim.physics.scene import make_scene

    sph = Sphere()
    scene = make_scene(sph)
    home = scene.home_qpos[:3]
    cfgs = []
    for w in sphere_directions():
        start = (sph.radius + scene.tip_radius + 0.3) * w
        c = RolloutConfig(
            start_offset=tuple(start - home), start_direction=tuple(-w), explore_time=0.8
        )
        cfgs.append(c if slow else dataclasses.replace(c, v_contact=c.v_approach))
    labels = [f"az {45 * i:3d} el {30 * (i % 2):2d}" for i in range(8)]
    return scene, cfgs, labels


def arm_configs(slow: bool):
    from jaxgpis.shapes import Bowl
    from jaxgpis.sim.physics.config import arm_config
    from jaxgpis.sim.physics.scene import make_scene

    bowl = Bowl()
    scene = make_scene(bowl, "arm")
    top = float(bowl.bounds()[1][2])
    rho = bowl.diameter / 2 - bowl.thickness / 2
    cfgs = []
    for i in range(8):
        a = np.radians(45.0 * i)
        c = arm_config(scene, target=(rho * np.cos(a), rho * np.sin(a), top), explore_time=0.8)
        cfgs.append(c if slow else dataclasses.replace(c, v_contact=c.v_approach))
    labels = [f"rim az {45 * i:3d}" for i in range(8)]
    return scene, cfgs, labels


def run(robot: str, slow: bool, bench: Bench) -> dict:
    from jaxgpis.sim.physics.config import stack_configs
    from jaxgpis.sim.physics.mjx_loop import batch_rollout

    scene, cfgs, labels = (probe_configs if robot == "probe" else arm_configs)(slow)
    # both variants run as long as the slowed-down one (one compiled program per robot)
    slow_cfgs = (probe_configs if robot == "probe" else arm_configs)(True)[1]
    duration = stack_configs(slow_cfgs).resolved(scene).duration
    cfgs = [dataclasses.replace(c, duration=duration) for c in cfgs]
    keys = jax.random.split(jax.random.key(0), len(cfgs))
    load = bench.check_load(f"{robot} slow={slow}")[0]
    t0 = time.perf_counter()
    res = jax.tree.map(np.asarray, batch_rollout(scene, stack_configs(cfgs), keys))
    wall = time.perf_counter() - t0
    f_max = float(cfgs[0].controller.f_max)
    ratio = res.impact_force / f_max
    out = dict(
        robot=robot,
        slow_down=slow,
        v_approach=float(cfgs[0].v_approach),
        v_contact=float(cfgs[0].v_contact),
        slow_distance=float(cfgs[0].slow_distance),
        f_max=f_max,
        directions=labels,
        status=res.status_name(),
        first_contact_time=res.first_contact_time.tolist(),
        impact_force=res.impact_force.tolist(),
        impact_over_f_max=ratio.tolist(),
        max_impact_over_f_max=float(ratio.max()),
        peak_force_whole_run=res.peak_force.tolist(),
        all_within_2_f_max=bool(np.all(ratio <= 2.0)),
        wall_s_incl_compile=wall,
        load1=load,
    )
    bench.progress(
        f"{robot} slow-down={slow}: impact/f_max {np.round(ratio, 2)} (max {ratio.max():.2f}), "
        f"first touch {np.round(res.first_contact_time, 2)} s"
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robot", choices=("probe", "arm", "both"), default="both")
    ap.add_argument("--x64", action="store_true")
    args = ap.parse_args()
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    robots = ("probe", "arm") if args.robot == "both" else (args.robot,)
    bench = Bench("physics_impacts", robots=robots, x64=args.x64, directions=8)
    results = []
    for robot in robots:
        for slow in (True, False):
            results.append(run(robot, slow, bench))
    rows = [
        dict(
            robot=r["robot"],
            slow_down=r["slow_down"],
            v_contact=r["v_contact"],
            max_impact=f"{r['max_impact_over_f_max']:.2f} f_max",
            within_2f=r["all_within_2_f_max"],
            statuses=",".join(sorted(set(r["status"]))),
        )
        for r in results
    ]
    print_table(rows, list(rows[0]), title="first-contact impacts over 8 directions")
    bench.finish({"runs": results}, Path(__file__).parent / "results" / "physics_impacts.json")


if __name__ == "__main__":
    main()
