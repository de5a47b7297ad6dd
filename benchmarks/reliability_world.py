"""Reproduces the non-core cases of the reliability issue (shapes, surface files, io, CLI,
exploration settings, limits, sharding, kill-and-resume) and says which hold.

Each case runs in its own process with a timeout (a hang is "not held"), the way the issue's
measurement was taken. A case *holds* when it gives a clear error naming the argument (or a
flagged status / NaN where that is the documented answer) and leaves nothing changed.

Run::

    python benchmarks/reliability_world.py            # every case, one process each
    python benchmarks/reliability_world.py --case sdf_nan_box   # one case, in this process
    python benchmarks/reliability_world.py --list

Writes ``benchmarks/results/reliability_world.json`` (held / not held per case, with the detail).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))  # this checkout's jaxgpis, also in the processes started below
os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
NAN, INF = math.nan, math.inf
CASES: dict[str, tuple[str, object]] = {}


def case(group: str):
    def deco(fn):
        CASES[fn.__name__] = (group, fn)
        return fn

    return deco


def raises(fn, *words, exc=Exception, seconds: float | None = None) -> tuple[bool, str]:
    """Held when ``fn()`` raises ``exc`` whose message contains every word (case-insensitive),
    within ``seconds`` if given."""
    t = time.perf_counter()
    try:
        fn()
    except exc as e:
        dt = time.perf_counter() - t
        msg = f"{type(e).__name__}: {e}"
        ok = all(w.lower() in msg.lower() for w in words)
        if seconds is not None and dt > seconds:
            return False, f"raised after {dt:.1f} s (> {seconds} s): {msg}"
        return ok, msg[:300]
    except BaseException as e:  # noqa: BLE001 - any other error is "unclear"
        return False, f"wrong error {type(e).__name__}: {e}"[:300]
    return False, "no error"


def _x64(on: bool = True):
    import jax

    jax.config.update("jax_enable_x64", on)


# ---------------------------------------------------------------------------------------------
# shapes


def _all_shapes():
    import numpy as np

    from jaxgpis import shapes

    box = shapes.Box()
    tm_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) * 0.3
    tm_f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return {
        "box": box,
        "sphere": shapes.Sphere(),
        "cylinder": shapes.Cylinder(),
        "ellipsoid": shapes.Ellipsoid(),
        "torus": shapes.Torus(),
        "bowl": shapes.Bowl(),
        "mesh_exact": shapes.Mesh(tm_v, tm_f),
        "mesh_grid": shapes.Mesh(tm_v, tm_f, exact=False),
    }


def _sdf_nan(name: str):
    _x64()
    import jax.numpy as jnp
    import numpy as np

    s = _all_shapes()[name]
    out = []
    for dt in (jnp.float32, jnp.float64):
        p = jnp.array([NAN, 0.1, 0.0], dt)
        d = float(s.sdf(p))
        n = np.asarray(s.normal(p))
        db = np.asarray(s.sdf_batch(jnp.stack([p, jnp.array([0.0, 0.0, 0.5], dt)])))
        nb = np.asarray(s.normal_batch(jnp.stack([p, jnp.array([0.0, 0.0, 0.5], dt)])))
        ok = (
            math.isnan(d)
            and np.all(np.isnan(n))
            and math.isnan(db[0])
            and np.isfinite(db[1])
            and np.all(np.isnan(nb[0]))
            and np.all(np.isfinite(nb[1]))
        )
        out.append((ok, f"{jnp.dtype(dt).name}: sdf={d}, normal={n.tolist()}, batch={db.tolist()}"))
    return all(o for o, _ in out), "; ".join(m for _, m in out)


for _n in ("box", "sphere", "cylinder", "ellipsoid", "torus", "bowl", "mesh_exact", "mesh_grid"):

    def _f(name=_n):
        return _sdf_nan(name)

    _f.__name__ = f"sdf_nan_{_n}"
    case("shapes: SDF and normal at a NaN point are NaN")(_f)


def _ctor(make, *words):
    def fn():
        return raises(make, *words, exc=ValueError)

    return fn


def _shapes():
    from jaxgpis import shapes

    return shapes


_CTOR_CASES = {
    "box_size_nan": (lambda: _shapes().Box(size=(NAN, 0.5, 0.5)), "size"),
    "box_size_negative": (lambda: _shapes().Box(size=(-0.5, 0.5, 0.5)), "size"),
    "box_size_zero": (lambda: _shapes().Box(size=(0.0, 0.5, 0.5)), "size"),
    "sphere_radius_inf": (lambda: _shapes().Sphere(radius=INF), "radius"),
    "sphere_radius_device_negative": (
        lambda: _shapes().Sphere(radius=__import__("jax.numpy").numpy.float32(-0.2)),
        "radius",
    ),
    "cylinder_height_zero": (lambda: _shapes().Cylinder(height=0.0), "height"),
    "ellipsoid_radii_zero": (lambda: _shapes().Ellipsoid(radii=(0.1, 0.0, 0.1)), "radii"),
    "torus_minor_nan": (lambda: _shapes().Torus(minor_radius=NAN), "minor_radius"),
    "torus_minor_ge_major": (lambda: _shapes().Torus(0.1, 0.2), "minor_radius"),
    "bowl_thickness_negative": (lambda: _shapes().Bowl(thickness=-0.01), "thickness"),
    "bowl_diameter_nan": (lambda: _shapes().Bowl(diameter=NAN), "diameter"),
    "position_nan": (lambda: _shapes().Sphere(position=(NAN, 0, 0)), "position"),
    "rotation_not_orthonormal": (
        lambda: _shapes().Sphere(rotation=[[2, 0, 0], [0, 1, 0], [0, 0, 1]]),
        "rotation",
    ),
    "mesh_band_negative": (
        lambda: _shapes().Mesh(*_tetra(), band=-1.0),
        "band",
    ),
    "ycb_scale_nan": (lambda: _shapes().ycb("003_cracker_box", scale=NAN), "scale"),
}

for _n, (_make, _w) in _CTOR_CASES.items():
    _fn = _ctor(_make, _w)
    _fn.__name__ = f"ctor_{_n}"
    case("shapes: constructors refuse bad dimensions, naming the argument")(_fn)


def _tetra():
    import numpy as np

    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) * 0.3
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return V, F


def _cube():
    import numpy as np

    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) * 0.2
    F = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    )  # fmt: skip
    return V, F


@case("shapes: Mesh validity")
def mesh_open():
    V, F = _cube()
    return raises(lambda: _shapes().Mesh(V, F[:-1]), "open", exc=ValueError)


@case("shapes: Mesh validity")
def mesh_nonmanifold():
    import numpy as np

    V, F = _tetra()
    V = np.vstack([V, [[0.3, 0.3, 0.3]]])
    F = np.vstack([F, [[1, 2, 4], [1, 4, 3], [2, 3, 4], [1, 3, 2]]])  # fin on edge (1, 2)
    return raises(lambda: _shapes().Mesh(V, F), "manifold", exc=ValueError)


@case("shapes: Mesh validity")
def mesh_degenerate_face():
    import numpy as np

    V, F = _tetra()
    V = np.vstack([V, [[0.15, 0.0, 0.0]]])  # on the edge (0, 1)
    F = np.vstack([[[0, 4, 2], [4, 1, 2], [0, 1, 4]], F[1:]])  # face 012 split + a sliver
    return raises(lambda: _shapes().Mesh(V, F), "degenerate", exc=ValueError)


@case("shapes: Mesh validity")
def mesh_zero_volume_closed():
    import numpy as np

    # a closed, manifold, consistently oriented "tetrahedron" whose 4 vertices are coplanar:
    # every face has area, the volume is 0
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float) * 0.3
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return raises(lambda: _shapes().Mesh(V, F), "volume", exc=ValueError)


@case("shapes: Mesh validity")
def mesh_inconsistent_winding():
    V, F = _cube()
    F = F.copy()
    F[0] = F[0, ::-1]
    return raises(lambda: _shapes().Mesh(V, F), "orient", exc=ValueError)


@case("shapes: Mesh validity")
def mesh_nan_vertex():
    V, F = _cube()
    V = V.copy()
    V[3, 1] = NAN
    return raises(lambda: _shapes().Mesh(V, F), "vertices", "finite", exc=ValueError)


@case("shapes: Mesh validity")
def mesh_repair_documented():
    """An open mesh with flipped faces and duplicate vertices: the documented repair builds it."""
    import numpy as np

    V, F = _cube()
    F = F.copy()
    F[0] = F[0, ::-1]  # one face flipped
    V2 = np.vstack([V, V[:1]])  # a duplicate of vertex 0, used by one face
    F[5] = [len(V), 5, 1]
    M = _shapes().Mesh
    if not hasattr(M, "repaired"):
        return False, "no Mesh.repaired"
    m = M.repaired(V2, F)
    return abs(m.volume - 0.2**3) < 1e-12, f"repaired volume {m.volume}"


def _garbage(suffix: str, data: bytes):
    def fn():
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / f"junk{suffix}"
            p.write_bytes(data)
            return raises(lambda: _shapes().Mesh.from_file(p), str(p.name), exc=ValueError)

    return fn


_TEXT = b"this is not a mesh\nat all, just words 1 2 3\n"
for _suf in (".obj", ".stl", ".ply", ".off", ".glb"):
    for _kind, _data in (("text", _TEXT), ("binary", bytes(range(256)) * 8), ("empty", b"")):
        _g = _garbage(_suf, _data)
        _g.__name__ = f"from_file_{_kind}{_suf.replace('.', '_')}"
        case("shapes: Mesh.from_file on garbage is a clear ValueError")(_g)


# ---------------------------------------------------------------------------------------------
# exploration settings


def _preload() -> None:
    """Import the explorer before a timed call (imports under load take many seconds)."""
    import jaxgpis.sim.kinematic  # noqa: F401


def _explore(**kw):
    from jaxgpis import shapes
    from jaxgpis.sim import kinematic

    shape = kw.pop("shape", None) or shapes.Box()
    return kinematic.explore(shape, kw.pop("strategy", "greedy"), **{"budget": 0.1, **kw})


@case("exploration: bad settings refused")
def explore_start_inside():
    return raises(
        lambda: _explore(start_direction=(-1.0, 0, 0), start_offset=(-0.8, 0, 0)),
        "inside",
        exc=ValueError,
    )


@case("exploration: bad settings refused")
def explore_start_inside_via_margin_offset():
    # offset the start ray so that its origin lies in the box (a far offset along the ray)
    return raises(
        lambda: _explore(start_direction=(0, 0, -1.0), start_offset=(0, 0, -0.55), margin=0.0),
        "inside",
        exc=ValueError,
    )


for _n, _kw, _w in [
    ("start_direction_zero", dict(start_direction=(0.0, 0.0, 0.0)), "start_direction"),
    ("start_direction_nan", dict(start_direction=(NAN, 0.0, 0.0)), "start_direction"),
    ("alpha_nan", dict(alpha=NAN), "alpha"),
    ("alpha_zero", dict(alpha=0.0), "alpha"),
    ("alpha_negative", dict(alpha=-0.04), "alpha"),
    ("checkpoint_zero", dict(checkpoint=0.0), "checkpoint"),
    ("spacing_negative", dict(spacing=-0.01), "spacing"),
    ("margin_negative", dict(margin=-0.25), "margin"),
]:

    def _e(kw=_kw, w=_w):
        _preload()
        return raises(lambda: _explore(**kw), w, exc=ValueError, seconds=10)

    _e.__name__ = f"explore_{_n}"
    case("exploration: bad settings refused")(_e)


@case("exploration: float32 far from the origin")
def explore_float32_far_away():
    _x64(False)
    import warnings

    from jaxgpis import shapes

    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        held, msg = raises(
            lambda: _explore(shape=shapes.Box(position=(1e6, 0.0, 0.0))),
            "float32",
            exc=ValueError,
            seconds=20,
        )
    if not held and any("float32" in str(x.message) for x in w):
        return True, f"warned: {[str(x.message) for x in w]}"
    return held, msg


@case("exploration: float32 far from the origin")
def explore_float32_near_origin_runs():
    """The rule does not refuse ordinary runs: a box at 10 m in float32 explores."""
    _x64(False)
    from jaxgpis import shapes

    r = _explore(shape=shapes.Box(position=(10.0, 0.0, 0.0)), budget=0.05)
    return r.status == "ok", f"status {r.status}"


# ---------------------------------------------------------------------------------------------
# limits


def _state(dtype="float64"):
    _x64()
    import numpy as np

    import jaxgpis as gp

    rng = np.random.default_rng(0)
    P = rng.normal(size=(40, 3))
    P = 0.15 * P / np.linalg.norm(P, axis=1, keepdims=True)
    X = np.vstack([P, 2 * P[:10]])
    y = np.r_[np.zeros(40), np.ones(10)]
    return gp.fit(gp.GPISParams(), X.astype(dtype), y.astype(dtype), capacity=64)


_BOUNDS = [[-0.3] * 3, [0.3] * 3]


@case("limits: refused up front with the memory it needs")
def limit_extract_mesh_resolution_100000():
    import jaxgpis as gp

    s = _state()
    return raises(
        lambda: gp.extract_mesh(s, _BOUNDS, resolution=100000),
        "resolution",
        "GiB",
        exc=ValueError,
        seconds=2,
    )


@case("limits: refused up front with the memory it needs")
def limit_extract_mesh_resolution_2048():
    import jaxgpis as gp

    s = _state()
    return raises(
        lambda: gp.extract_mesh(s, _BOUNDS, resolution=2048),
        "resolution",
        "GiB",
        exc=ValueError,
        seconds=2,
    )


@case("limits: refused up front with the memory it needs")
def limit_evaluate_grid_resolution():
    from jaxgpis import surface

    s = _state()
    return raises(
        lambda: surface.evaluate_grid(s, _BOUNDS, 100000), "resolution", exc=ValueError, seconds=2
    )


@case("limits: refused up front with the memory it needs")
def limit_explore_mesh_resolution():
    _preload()
    return raises(
        lambda: _explore(mesh_resolution=100000), "mesh_resolution", exc=ValueError, seconds=5
    )


@case("limits: refused up front with the memory it needs")
def limit_ensure_capacity_1e7():
    import jaxgpis as gp

    s = _state()
    return raises(
        lambda: gp.ensure_capacity(s, 10**7), "capacity", "GiB", exc=ValueError, seconds=2
    )


@case("limits: refused up front with the memory it needs")
def limit_init_capacity_1e7():
    import jaxgpis as gp

    _x64()
    return raises(
        lambda: gp.init(gp.GPISParams(), 10**7), "capacity", "GiB", exc=ValueError, seconds=2
    )


@case("limits: refused up front with the memory it needs")
def limit_fit_capacity_1e7():
    import numpy as np

    import jaxgpis as gp

    _x64()
    return raises(
        lambda: gp.fit(gp.GPISParams(), np.zeros((3, 3)) + np.eye(3), np.zeros(3), 10**7),
        "capacity",
        "GiB",
        exc=ValueError,
        seconds=2,
    )


@case("limits: refused up front with the memory it needs")
def limit_explore_spacing_1e6():
    _preload()
    return raises(lambda: _explore(spacing=1e-6), "spacing", exc=ValueError, seconds=5)


@case("limits: refused up front with the memory it needs")
def limit_explore_budget_rows():
    _preload()
    return raises(
        lambda: _explore(budget=1000.0), "GiB", "budget", "spacing", exc=ValueError, seconds=5
    )


# ---------------------------------------------------------------------------------------------
# files


def _nan_mesh():
    import numpy as np

    import jaxgpis as gp

    s = _state()
    m = gp.extract_mesh(s, _BOUNDS, 16)
    V = np.array(m.vertices)
    V[3] = NAN
    return s, m._replace(vertices=V)


def _write_refused(writer_name: str):
    def fn():
        import jaxgpis as gp

        s, m = _nan_mesh()
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / f"m.{writer_name[-3:]}"
            p.write_text("old contents\n")
            held, msg = raises(lambda: getattr(gp, writer_name)(p, m), "finite", exc=ValueError)
            left = sorted(x.name for x in Path(d).iterdir())
            unchanged = p.read_text() == "old contents\n" and left == [p.name]
        return held and unchanged, f"{msg}; files after: {left}, unchanged={unchanged}"

    return fn


for _w in ("write_ply", "write_obj"):
    _fw = _write_refused(_w)
    _fw.__name__ = f"files_{_w}_nan_vertices"
    case("files: NaN meshes refused, nothing written")(_fw)


@case("files: NaN meshes refused, nothing written")
def files_uncertainty_measure_nan_mesh():
    import jaxgpis as gp

    s, m = _nan_mesh()
    t = time.perf_counter()
    try:
        u = gp.uncertainty_measure(s, m)
    except ValueError as e:
        return "finite" in str(e) or "NaN" in str(e), f"{type(e).__name__}: {e}"
    return False, f"returned {u} in {time.perf_counter() - t:.1f} s"


@case("files: NaN meshes refused, nothing written")
def files_write_ply_fails_halfway_leaves_no_partial_file():
    import numpy as np

    import jaxgpis as gp

    s = _state()
    m = gp.extract_mesh(s, _BOUNDS, 16)
    bad = m._replace(normals=np.asarray(m.normals)[:-5])  # the vertex loop fails at the end
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "m.ply"
        try:
            gp.write_ply(p, bad)
        except Exception as e:  # noqa: BLE001
            err = f"{type(e).__name__}: {e}"
        else:
            err = "no error"
        left = sorted(x.name for x in Path(d).iterdir())
    return left == [], f"{err}; files left: {left}"


@case("files: atomic writes")
def files_audit_plain_writes():
    """Every write in the library, CLI and benchmarks goes through jaxgpis.io.atomic_write."""
    import re

    pat = re.compile(
        r"open\([^)]*['\"][wx]b?['\"]|\.open\(['\"][wx]|write_text\(|write_bytes\(|"
        r"savefig\(|np\.save[z]?\(|json\.dump\(|\.export\("
    )
    bad = []
    for folder in ("jaxgpis", "benchmarks", "examples"):
        for f in sorted((ROOT / folder).rglob("*.py")):
            if f.name in ("io.py", "reliability_world.py"):
                continue
            for i, line in enumerate(f.read_text().splitlines(), 1):
                code = line.split("#")[0]
                # atomic_write's callbacks write the temporary file (``lambda tmp``, ``tmp.open``)
                if pat.search(code) and "atomic_write" not in code and "tmp" not in code:
                    bad.append(f"{f.relative_to(ROOT)}:{i}: {line.strip()}")
    return not bad, "; ".join(bad) or "none"


def _history_reader(kind: str, text: bytes):
    def fn():
        from jaxgpis import metrics

        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / f"h.{kind}"
            p.write_bytes(text)
            reader = getattr(metrics.History, f"from_{kind}")
            return raises(lambda: reader(p), "h." + kind, exc=_ffe())

    return fn


def _ffe():
    from jaxgpis.io import FileFormatError

    return FileFormatError


for _i, (_k, _t) in enumerate(
    [
        ("csv", b"garbage,,\n\x00\xff1,2\n"),
        ("csv", b"travel,n_points,uncertainty,hausdorff\n1,abc,0.1,0.2\n"),
        ("json", b"{not json"),
        ("json", b"[1, 2, 3]"),
        ("json", b'{"travel": [1], "n_points": [1], "uncertainty": [1]}'),
    ]
):
    _h = _history_reader(_k, _t)
    _h.__name__ = f"files_history_{_k}_garbage_{_i}"
    case("files: readers raise FileFormatError on garbage")(_h)


@case("files: readers raise FileFormatError on garbage")
def files_history_missing_file():
    from jaxgpis import metrics

    return raises(lambda: metrics.History.from_csv("/nonexistent/h.csv"), "h.csv", exc=_ffe())


@case("files: readers raise FileFormatError on garbage")
def files_read_jsonl_garbage():
    from jaxgpis.io import read_jsonl

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "runs.jsonl"
        p.write_text('{"a": 1}\nnot json\n')
        return raises(lambda: read_jsonl(p), "line 2", exc=_ffe())


@case("files: readers raise FileFormatError on garbage")
def files_load_run_garbage():
    from jaxgpis import experiments

    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "x.npz").write_bytes(b"garbage")
        rec = {"strategy": "greedy", "seed": 0, "status": "ok", "seconds": 1.0, "file": "x.npz"}
        return raises(lambda: experiments.load_run(rec, Path(d)), "x.npz", exc=_ffe())


@case("files: readers raise FileFormatError on garbage")
def files_benchmark_shapes_jsonl_garbage():
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "t_runs.jsonl").write_text('{"object": 1}\n[garbage\n')
        p = subprocess.run(
            [sys.executable, str(HERE / "shapes.py"), "--results", d, "--tag", "t", "--resume"],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=ROOT,
        )
    ok = p.returncode == 2 and "t_runs.jsonl" in p.stderr and "Traceback" not in p.stderr
    return ok, f"exit {p.returncode}: {p.stderr.strip()[-300:]}"


@case("files: CLI checks --out before computing")
def cli_unwritable_out():
    with tempfile.TemporaryDirectory() as d:
        blocker = Path(d) / "f"
        blocker.write_text("x")
        t = time.perf_counter()
        p = subprocess.run(
            [sys.executable, "-m", "jaxgpis.cli", "explore", "sphere", "--out", str(blocker / "o")],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=ROOT,
        )
        dt = time.perf_counter() - t
    ok = p.returncode == 2 and "argument --out" in p.stderr and dt < 120  # imports under load
    return ok, f"exit {p.returncode} after {dt:.1f} s: {p.stderr.strip()[-200:]}"


# ---------------------------------------------------------------------------------------------
# long runs killed


def _kill_after(cmd: list[str], jsonl: Path, want: str, timeout: float = 300) -> tuple[int, list]:
    """Start ``cmd``; SIGKILL it as soon as ``jsonl`` holds a line containing ``want``."""
    from jaxgpis.io import read_jsonl

    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT, env=env
    )
    t0 = time.time()
    try:
        while time.time() - t0 < timeout and proc.poll() is None:
            if jsonl.exists() and want in jsonl.read_text():
                proc.send_signal(signal.SIGKILL)
                break
            time.sleep(0.05)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    return proc.returncode, read_jsonl(jsonl) if jsonl.exists() else []


@case("long runs: checkpoints survive SIGKILL, --resume gives the same numbers")
def kill_cli_explore_midrun():
    base = ["explore", "sphere:0.15", "--strategies", "greedy", "--budget", "0.3"]
    base += ["--resolution", "16", "--checkpoint", "0.1", "--quiet"]
    with tempfile.TemporaryDirectory() as d:
        out, ref = Path(d) / "killed", Path(d) / "ref"
        cmd = [sys.executable, "-m", "jaxgpis.cli", *base, "--out", str(out)]
        rc, recs = _kill_after(cmd, out / "runs.jsonl", '"checkpoint"')
        kept = [r for r in recs if r.get("kind") == "checkpoint"]
        if rc != -signal.SIGKILL or not kept:
            return False, f"exit {rc}; records on disk after the kill: {len(recs)}"
        subprocess.run([*cmd, "--resume"], check=True, cwd=ROOT, timeout=600)
        subprocess.run(
            [sys.executable, "-m", "jaxgpis.cli", *base, "--out", str(ref)],
            check=True,
            cwd=ROOT,
            timeout=600,
        )
        a = json.loads((out / "sphere_summary.json").read_text())
        b = json.loads((ref / "sphere_summary.json").read_text())
    same = a["table"] == b["table"] and a["runs"] == b["runs"]
    return same, f"{len(kept)} checkpoint(s) kept after SIGKILL; resumed == uninterrupted: {same}"


@case("long runs: checkpoints survive SIGKILL, --resume gives the same numbers")
def kill_benchmark_shapes_midrun():
    base = [sys.executable, str(HERE / "shapes.py"), "--objects", "box", "--strategies"]
    base += ["greedy", "--models", "paper", "--seeds", "1", "--budget", "0.3"]
    base += ["--checkpoints", "0.1", "0.2", "0.3", "--mesh-resolution", "16"]
    base += ["--hausdorff-samples", "500"]
    with tempfile.TemporaryDirectory() as d:
        jsonl = Path(d) / "k_runs.jsonl"
        cmd = [*base, "--results", d, "--tag", "k"]
        rc, recs = _kill_after(cmd, jsonl, '"checkpoint"')
        kept = [r for r in recs if r.get("kind") == "checkpoint"]
        if rc != -signal.SIGKILL or not kept:
            return False, f"exit {rc}; records on disk after the kill: {len(recs)}"
        subprocess.run([*cmd, "--resume"], check=True, cwd=ROOT, timeout=600, capture_output=True)
        subprocess.run(
            [*base, "--results", d, "--tag", "r"], check=True, cwd=ROOT, timeout=600,
            capture_output=True,
        )  # fmt: skip
        a = json.loads((Path(d) / "k.json").read_text())["rows"]
        b = json.loads((Path(d) / "r.json").read_text())["rows"]
    same = a == b
    return same, f"{len(kept)} checkpoint(s) kept after SIGKILL; resumed == uninterrupted: {same}"


# ---------------------------------------------------------------------------------------------
# sharding


@case("sharding: the safe path is the default where XLA:CPU can deadlock")
def sharding_default_chunk():
    code = (
        "import os, jax, jax.numpy as jnp\n"
        "from jaxgpis.sharding import sharded_vmap\n"
        "f = sharded_vmap(lambda a: jnp.linalg.cholesky(a @ a.T + 3 * jnp.eye(4)))\n"
        "print(len(jax.devices()), len(os.sched_getaffinity(0)), f.chunk)\n"
        "print(float(f(jnp.ones((4, 4, 4))).sum()))\n"
    )
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    env["JAX_PLATFORMS"] = "cpu"
    p = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    if p.returncode:
        return False, p.stderr[-300:]
    devs, cores, chunk = p.stdout.split("\n")[0].split()
    want = "1" if int(devs) >= int(cores) else "None"
    return chunk == want, f"{devs} devices on {cores} cores: default chunk {chunk}"


# ---------------------------------------------------------------------------------------------


MEMORY_LIMIT = 8 << 30  # bytes of data per case process: a case that tries to allocate more fails


def _limit_memory() -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_DATA, (MEMORY_LIMIT, MEMORY_LIMIT))


def run_case(name: str) -> tuple[bool, str]:
    return CASES[name][1]()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--case", help="run one case in this process")
    ap.add_argument("--only", nargs="+", help="run these cases (each in its own process)")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--timeout", type=float, default=180.0, help="seconds per case")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "reliability_world.json")
    args = ap.parse_args(argv)
    if args.list:
        for n, (g, _) in CASES.items():
            print(f"{g:70s} {n}")
        return 0
    if args.case:
        held, msg = run_case(args.case)
        print(json.dumps({"held": bool(held), "detail": msg}))
        return 0
    names = args.only or list(CASES)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    results = []
    for n in names:
        t = time.perf_counter()
        try:
            p = subprocess.run(
                [sys.executable, __file__, "--case", n],
                capture_output=True,
                text=True,
                timeout=args.timeout,
                env=env,
                cwd=ROOT,
                preexec_fn=_limit_memory,
            )
            last = p.stdout.strip().splitlines()[-1] if p.stdout.strip() else ""
            try:
                r = json.loads(last)
            except json.JSONDecodeError:
                r = {"held": False, "detail": f"crashed (exit {p.returncode}): {p.stderr[-300:]}"}
        except subprocess.TimeoutExpired:
            r = {"held": False, "detail": f"hung (> {args.timeout:.0f} s)"}
        r |= {"case": n, "group": CASES[n][0], "seconds": round(time.perf_counter() - t, 1)}
        results.append(r)
        print(f"{'held    ' if r['held'] else 'NOT HELD'} {n:55s} {r['detail'][:150]}", flush=True)
    if args.only and args.out.exists():  # merge the rerun cases into the full results
        from jaxgpis.io import read_json

        rerun = {r["case"]: r for r in results}
        old = read_json(args.out)["results"]
        results = [rerun.pop(r["case"], r) for r in old] + list(rerun.values())
    held = sum(r["held"] for r in results)
    print(f"{held} of {len(results)} cases held")
    if not args.only or args.out.exists():
        import platform

        payload = {
            "what": "non-core cases of the reliability issue (issue 14), each in its own process",
            "held": held,
            "cases": len(results),
            "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
            "load_average": os.getloadavg(),
            "results": results,
        }
        from jaxgpis.io import atomic_write

        args.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(args.out, json.dumps(payload, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
