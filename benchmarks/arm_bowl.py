"""The paper's robot experiment right way up (sec. VII-B): the 7-joint arm on the upright salad
bowl (30 cm x 9 cm, 6 mm wall), restricted above ``z_limit`` = rim - 3 cm by the potential of
eq. 32 (c = 100), in the C MuJoCo loop.

1. Exploration: greedy on the variance (eq. 9 + 32) for ``--explore`` seconds after the approach;
   contact fraction after the first touch, travel, lowest tip height.
2. Normal finding in two steps (sec. VII-B.2): n_d1 = (0, -1, 0.1), after a(x) has converged
   (a(x) > 0.95, or a local maximum above 0.9: no gain over 4 s) n_d2 = (0, 1, 0.1)
   (``normal_steps.find_normals``; each step records which criterion ended it); for each step
   the travel against the shortest path on the true surface between the same points
   (``surface_geodesic``; the paper: "the required travel length was approximately the
   shortest path (obtained with a tape measure)"), also restricted to the heights the
   potential allows. Twice: from the first contact (the steps learn the GPIS as they slide), and
   in the paper's order, after the same ``--explore`` seconds of exploration in the same run
   (``find_normals(..., explore=...)``: the steps then work on the GPIS exploration learned).

What differs from the paper's setup (documented in ``arm_config``): the controller's tasks use the
sensed contact normal (the GPIS normal with l = 0.2 m cannot resolve the 6 mm lip: 47 % contact
with it); the greedy step is projected onto the sensed tangent plane; the approach slows down to
1 cm/s near the predicted surface (the bowl's bounding box) and is a guarded move. The arm starts
beside the bowl (home 20 cm from its axis on +x, ball 1.5 cm below the rim) and approaches
horizontally (``start_direction`` -x): from above, the ball lands on the lip top, where the GPIS
normal is far off and greedy normal finding oscillated over the lip (measured: no convergence in
20 s).

Writes ``benchmarks/results/arm_bowl.json``.

    python benchmarks/arm_bowl.py [--explore 20] [--budget 60] [--length-scale L --out FILE]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
from _common import Bench  # noqa: E402

Z_BELOW_RIM = 0.03
HOME = dict(arm_home_height=-0.015, arm_home_offset=(0.2, 0.0))
START_DIRECTION = (-1.0, 0.0, 0.0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--explore", type=float, default=20.0)
    ap.add_argument("--budget", type=float, default=60.0)
    ap.add_argument(
        "--length-scale",
        type=float,
        default=None,
        help="GPIS length scale (m) of every phase (default: the config's, the paper's 0.2)",
    )
    ap.add_argument("--out", default=None, help="output JSON (default results/arm_bowl.json)")
    args = ap.parse_args()
    ls = {} if args.length_scale is None else {"length_scale": args.length_scale}
    import jax.numpy as jnp

    from jaxgpis import gpis
    from jaxgpis.shapes import Bowl
    from jaxgpis.sim.physics.c_loop import rollout_c
    from jaxgpis.sim.physics.config import arm_config
    from jaxgpis.sim.physics.normal_steps import find_normals, surface_geodesic
    from jaxgpis.sim.physics.scene import make_scene

    bowl = Bowl()
    scene = make_scene(bowl, "arm", **HOME)
    top = float(bowl.bounds()[1][2])
    z_limit = top - Z_BELOW_RIM
    bench = Bench(
        "arm_bowl",
        bowl="Bowl() upright: 0.3 m x 0.09 m, 6 mm wall, ellipse profile",
        z_limit=z_limit,
        home=HOME,
        start_direction=START_DIRECTION,
        explore_s=args.explore,
        normal_budget_s=args.budget,
        loop="C MuJoCo (host PD)",
        **ls,
    )
    out = {}
    cfg = arm_config(
        scene, z_limit=z_limit, explore_time=args.explore, start_direction=START_DIRECTION, **ls
    )
    t0 = time.perf_counter()
    r = rollout_c(scene, cfg, jax.random.key(0))
    k0 = int(np.ceil(r.first_contact_time / 0.01))
    out["exploration"] = dict(
        status=r.status_name(),
        first_contact_time=float(r.first_contact_time),
        contact_fraction_after_first_touch=float(r.contact_fraction),
        contact_fraction_100hz=float(np.mean(r.in_contact[k0:])),
        travel=float(r.travel[-1]),
        impact_force=float(r.impact_force),
        peak_force=float(r.peak_force),
        tip_z_min=float(r.tip[k0:, 2].min()),
        contacts=int((np.asarray(r.gp.y[: int(r.gp.n)]) == 0).sum()),
        wall_s=time.perf_counter() - t0,
    )
    bench.progress(f"exploration: {out['exploration']}")

    # true-surface samples at the heights the potential allows, and their normals
    S = np.asarray(bowl.sample_surface(20000, 0), np.float64)
    S = S[S[:, 2] >= z_limit]
    n_true = np.asarray(bowl.normal_batch(jnp.asarray(S)), np.float64)

    def normal_finding(explore: float) -> dict:
        ncfg = arm_config(
            scene,
            z_limit=z_limit,
            explore_time=explore + args.budget,
            start_direction=START_DIRECTION,
            acquisition="normal",
            **ls,
        )
        t0 = time.perf_counter()
        res = find_normals(scene, ncfg, jax.random.key(0), loop="c", explore=explore)
        steps = []
        for s in res.steps:
            g = surface_geodesic(bowl, s.start, s.point) if s.found else float("nan")
            gz = surface_geodesic(bowl, s.start, s.point, z_min=z_limit - 0.01) if s.found else g
            steps.append(
                dict(
                    n_desired=s.n_desired.tolist(),
                    found=bool(s.found),
                    criterion=s.criterion,
                    t=s.t,
                    a=s.a,
                    true_cos=s.true_cos,
                    start=np.asarray(s.start).tolist(),
                    point=np.asarray(s.point).tolist(),
                    travel=s.travel,
                    geodesic=g,
                    geodesic_above_z_limit=gz,
                    travel_over_geodesic=s.travel / g if s.found else float("nan"),
                )
            )
            bench.progress(f"normal step (explore {explore:g} s first) {steps[-1]}")
        rr = res.result
        # the best a(x) the final GPIS offers anywhere the ball can touch: where it is below the
        # threshold, no strategy could end a step there on the threshold
        Sx = jnp.asarray(S, rr.gp.X.dtype)
        nF = np.asarray(jax.vmap(lambda x: gpis.normal_or_zero(rr.gp, x))(Sx), np.float64)
        best = []
        for s_ in steps:
            a_all = nF @ np.asarray(s_["n_desired"])
            i = int(np.argmax(a_all))
            best.append(
                dict(
                    n_desired=s_["n_desired"],
                    max_a_on_surface=float(a_all[i]),
                    at=S[i].tolist(),
                    true_cos_there=float(n_true[i] @ np.asarray(s_["n_desired"])),
                )
            )
        bench.progress(f"best a on the reachable surface (explore {explore:g} s first): {best}")
        return dict(
            explore_s=explore,
            best_a_on_reachable_surface=best,
            status=rr.status_name(),
            contact_fraction_after_first_touch=float(rr.contact_fraction),
            impact_force=float(rr.impact_force),
            steps=steps,
            both_found=all(s["found"] for s in steps),
            all_a_above_0_95=all(s["found"] and s["a"] > 0.95 for s in steps),
            max_travel_over_geodesic=max(s["travel_over_geodesic"] for s in steps),
            wall_s=time.perf_counter() - t0,
            history={k: np.round(np.asarray(v), 4).tolist() for k, v in res.history.items()},
        )

    # from the first contact (the steps learn the GPIS as they slide), and the paper's order:
    # the same exploration first, then the steps on the GPIS it learned (one run)
    out["normal_finding"] = normal_finding(0.0)
    out["normal_finding_after_exploration"] = normal_finding(args.explore)
    default = Path(__file__).parent / "results" / "arm_bowl.json"
    bench.finish(out, Path(args.out) if args.out else default)


if __name__ == "__main__":
    main()
