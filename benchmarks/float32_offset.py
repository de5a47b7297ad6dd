"""How far from the origin can an object be explored in float32?

The paper's box is explored (greedy, the paper's model) at increasing distances from the origin,
in float32 (JAX's default) and float64. In float32 a coordinate of magnitude ``|x|`` is resolved
to about ``eps |x|`` (``eps = 1.19e-7``): at 10^4 m that is 1.2 mm, at 10^6 m 12 cm. The GP sees
differences of points ``spacing`` apart, so the error grows once ``eps |x|`` approaches the
spacing. The measurement backs the rule ``explore`` applies
(:data:`jaxgpis.sim.kinematic.FLOAT32_RESOLUTION_RATIO`).

Run::

    python benchmarks/float32_offset.py            # writes benchmarks/results/float32_offset.json
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OFFSETS = (0.0, 1e2, 1e3, 1e4, 1e5, 1e6)
TIMEOUT = 900  # seconds per run (wall; the runs at 1 m budget take ~1 min on a loaded machine)


def one(offset: float, x64: bool, budget: float) -> dict:
    import jax

    jax.config.update("jax_enable_x64", x64)
    from jaxgpis import shapes
    from jaxgpis.sim import kinematic

    kinematic.FLOAT32_RESOLUTION_RATIO = float("inf")  # measure what the rule would refuse
    t = time.perf_counter()
    box = shapes.Box(position=(offset, 0.0, 0.0))
    r = kinematic.explore(
        box, "greedy", budget=budget, key=0, mesh_resolution=32, hausdorff_samples=2000,
        checkpoint=budget,
    )  # fmt: skip
    out = {"status": r.status, "hausdorff_m": float(r.hausdorff[-1]), "n": int(r.n_points[-1])}
    return {"offset_m": offset, "x64": x64, **out, "seconds": time.perf_counter() - t}


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--one":
        print(json.dumps(one(float(sys.argv[2]), sys.argv[3] == "1", float(sys.argv[4]))))
        return 0
    budget = 1.0
    rows = []
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    for x64 in (False, True):
        for off in OFFSETS:
            t = time.perf_counter()
            try:
                p = subprocess.run(
                    [sys.executable, __file__, "--one", str(off), "1" if x64 else "0", str(budget)],
                    capture_output=True, text=True, env=env, cwd=ROOT, timeout=TIMEOUT,
                )  # fmt: skip
                row = json.loads(p.stdout.strip().splitlines()[-1]) if p.returncode == 0 else {
                    "offset_m": off, "x64": x64, "status": "crashed", "error": p.stderr[-300:]
                }  # fmt: skip
            except subprocess.TimeoutExpired:
                row = {"offset_m": off, "x64": x64, "status": f"not finished in {TIMEOUT} s"}
                row["seconds"] = time.perf_counter() - t
            rows.append(row)
            print(row, flush=True)
    payload = {
        "what": "greedy exploration of the paper's box placed offset_m from the origin along x",
        "settings": {
            "budget_m": budget,
            "spacing_m": 0.01,
            "mesh_resolution": 32,
            "seed": 0,
            "strategy": "greedy",
            "model": "paper",
            "timeout_s": TIMEOUT,
        },  # fmt: skip
        "eps_float32": 1.1920929e-07,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "load_average": os.getloadavg(),
        "rows": rows,
    }
    sys.path.insert(0, str(ROOT))
    from jaxgpis.io import atomic_write

    atomic_write(HERE / "results" / "float32_offset.json", json.dumps(payload, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
