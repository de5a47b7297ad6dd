"""Table-driven bad input over the world side of the public API (issue 14): shapes, meshes and
their files, surface files and measures, exploration settings, memory limits, the library's own
file readers and the atomic writes. Each case asserts a clear error naming the argument (or the
documented NaN / flag) and that nothing changed: no file written, old files intact, states as
they were. The GP core's cases are in ``tests/test_fuzz.py`` and ``tests/test_bad_input.py``;
the CLI's kill-and-resume is ``tests/test_cli.py::test_kill_and_resume_gives_the_same_summary``.
"""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgpis as gp
from jaxgpis import experiments, limits, metrics, shapes, surface
from jaxgpis.io import FileFormatError, read_jsonl
from jaxgpis.sim import kinematic as K
from tests import benchmark_scripts

ROOT = Path(__file__).resolve().parents[1]
NAN, INF = math.nan, math.inf
BOUNDS = np.array([[-0.3] * 3, [0.3] * 3])


def _tetra():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) * 0.3
    return V, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def _cube():
    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) * 0.2
    F = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    )  # fmt: skip
    return V, F


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


# ---------------------------------------------------------------------------------------------
# shapes: a NaN query gives NaN (distance and normal), in float32 and float64

SHAPES = {
    "box": lambda: shapes.Box(),
    "sphere": lambda: shapes.Sphere(),
    "cylinder": lambda: shapes.Cylinder(),
    "ellipsoid": lambda: shapes.Ellipsoid(),
    "torus": lambda: shapes.Torus(),
    "bowl": lambda: shapes.Bowl(),
    "mesh_exact": lambda: shapes.Mesh(*_tetra()),
    "mesh_grid": lambda: shapes.Mesh(*_tetra(), exact=False, band=0.05),
}


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n == "mesh_grid" else n for n in SHAPES]
)  # the grid mesh shares the guard of Shape._sdf_world; its grid build takes seconds
def test_sdf_and_normal_of_a_nan_point_are_nan(name):
    s = SHAPES[name]()
    # the guard (Shape._sdf_world) does not depend on the dtype: float32 on the cheap shapes
    dtypes = (np.float32, np.float64) if name in ("box", "sphere", "cylinder", "torus") else ()
    dtypes = dtypes or (np.float64,)

    @jax.jit
    def both(*Xs):  # one compilation per shape covers the dtypes
        return [(jax.vmap(s.sdf)(X), jax.vmap(s.normal)(X)) for X in Xs]

    X = np.array([[NAN, 0.1, 0.0], [0.0, NAN, NAN], [0.02, 0.01, 0.5]])
    for dt, (d, n) in zip(dtypes, both(*(X.astype(dt) for dt in dtypes)), strict=True):
        d, n = np.asarray(d), np.asarray(n)
        assert d.dtype == dt and np.all(np.isnan(d[:2])) and np.all(np.isnan(n[:2])), (d, n)
        assert np.isfinite(d[2]) and d[2] > 0 and abs(np.linalg.norm(n[2]) - 1) < 1e-3


def test_eager_sdf_of_a_nan_point_is_nan_and_gradients_stay_finite():
    box = shapes.Box()
    assert math.isnan(float(box.sdf(jnp.array([NAN, 0.0, 0.0]))))
    assert np.all(np.isnan(np.asarray(box.normal(jnp.array([0.0, 0.0, NAN])))))
    g = jax.grad(box.sdf)(jnp.array([0.5, 0.1, 0.0]))  # the NaN guard leaves gradients alone
    np.testing.assert_allclose(np.asarray(g), [1.0, 0.0, 0.0], atol=1e-12)


# (constructor, the argument the message must name)
CTOR_CASES = [
    (lambda: shapes.Box(size=(NAN, 0.5, 0.5)), "size"),
    (lambda: shapes.Box(size=(-0.5, 0.5, 0.5)), "size"),
    (lambda: shapes.Box(size=(0.5, 0.5)), "size"),
    (lambda: shapes.Sphere(radius=INF), "radius"),
    (lambda: shapes.Sphere(radius=jnp.float32(-0.2)), "radius"),  # a device scalar
    (lambda: shapes.Sphere(radius="big"), "radius"),
    (lambda: shapes.Cylinder(height=0.0), "height"),
    (lambda: shapes.Cylinder(radius=-0.1), "radius"),
    (lambda: shapes.Ellipsoid(radii=(0.1, 0.0, 0.1)), "radii"),
    (lambda: shapes.Torus(minor_radius=NAN), "minor_radius"),
    (lambda: shapes.Torus(0.1, 0.2), "minor_radius"),
    (lambda: shapes.Bowl(thickness=-0.01), "thickness"),
    (lambda: shapes.Bowl(diameter=NAN), "diameter"),
    (lambda: shapes.Bowl(profile="cone"), "profile"),
    (lambda: shapes.Sphere(position=(NAN, 0, 0)), "position"),
    (lambda: shapes.Sphere(rotation=np.diag([2.0, 1, 1])), "rotation"),
    (lambda: shapes.Sphere(rotation=np.diag([-1.0, 1, 1])), "rotation"),
    (lambda: shapes.Mesh(*_tetra(), band=-1.0), "band"),
    (lambda: shapes.Mesh(*_tetra(), cell=NAN), "cell"),
    (lambda: shapes.ycb("003_cracker_box", scale=NAN), "scale"),
]


@pytest.mark.parametrize(("make", "word"), CTOR_CASES, ids=[w for _, w in CTOR_CASES])
def test_shape_constructors_refuse_bad_dimensions(make, word):
    with pytest.raises(ValueError, match=word):
        make()


# ---------------------------------------------------------------------------------------------
# meshes: closed, manifold, consistently oriented, non-degenerate, with a volume


def _open():
    V, F = _cube()
    return V, F[:-1]


def _nonmanifold():
    V, F = _tetra()
    V = np.vstack([V, [[0.3, 0.3, 0.3]]])
    return V, np.vstack([F, [[1, 2, 4], [1, 4, 3], [2, 3, 4], [1, 3, 2]]])


def _degenerate():
    V, F = _tetra()
    V = np.vstack([V, [[0.15, 0.0, 0.0]]])  # on the edge (0, 1): face (0, 1, 4) has no area
    return V, np.vstack([[[0, 4, 2], [4, 1, 2], [0, 1, 4]], F[1:]])


def _flat():  # closed, manifold, oriented, every face with area, and no volume
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float) * 0.3
    return V, _tetra()[1]


def _flipped():
    V, F = _cube()
    F = F.copy()
    F[0] = F[0, ::-1]
    return V, F


def _nan_vertex():
    V, F = _cube()
    V = V.copy()
    V[3, 1] = NAN
    return V, F


MESH_CASES = {
    "open": (_open, "open"),
    "non_manifold": (_nonmanifold, "non-manifold"),
    "degenerate_face": (_degenerate, "degenerate"),
    "zero_volume": (_flat, "no volume"),
    "inconsistent_winding": (_flipped, "oriented"),
    "nan_vertex": (_nan_vertex, "vertices must be finite"),
    "face_index": (lambda: (_cube()[0], _cube()[1] + 1), "face indices"),
    "float_faces": (lambda: (_cube()[0], _cube()[1] + 0.5), "integer"),
}


@pytest.mark.parametrize("name", list(MESH_CASES))
def test_invalid_meshes_are_refused(name):
    make, words = MESH_CASES[name]
    with pytest.raises(ValueError, match=words):
        shapes.Mesh(*make())


def test_mesh_repair_fixes_what_it_documents_and_refuses_the_rest():
    pytest.importorskip("trimesh")
    V, F = _flipped()
    V = np.vstack([V, V[:1]])  # a duplicate vertex ...
    F[5] = [len(V) - 1, 5, 1]  # ... that leaves the mesh open until merged
    with pytest.raises(ValueError):
        shapes.Mesh(V, F)
    m = shapes.Mesh.repaired(V, F)
    assert m.volume == pytest.approx(0.2**3, rel=1e-12) and len(m.vertices) == 8
    assert m.is_convex  # every face outward again
    with pytest.raises(ValueError, match="even after repair"):
        shapes.Mesh.repaired(*_flat())


GARBAGE = {"text": b"this is not a mesh\nat all 1 2 3\n", "binary": bytes(range(256)) * 8}
GARBAGE["empty"] = b""


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".off", ".glb"])
def test_mesh_from_file_on_garbage_is_a_clear_error(suffix, tmp_path):
    pytest.importorskip("trimesh")
    for kind, data in GARBAGE.items():
        p = tmp_path / f"{kind}{suffix}"
        p.write_bytes(data)
        with pytest.raises(ValueError, match=re.escape(p.name)):
            shapes.Mesh.from_file(p)
    # and a valid file of that format loads (the loaders' dependencies are installed)
    if suffix in (".obj", ".stl", ".ply", ".off"):
        p = tmp_path / f"cube{suffix}"
        shapes.Mesh(*_cube()).to_trimesh().export(p)
        assert shapes.Mesh.from_file(p).volume == pytest.approx(0.2**3, rel=1e-6)  # f32 files


def test_mesh_from_file_names_the_file_when_the_mesh_is_invalid(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    p = tmp_path / "open.obj"
    trimesh.Trimesh(*_open(), process=False).export(p)
    with pytest.raises(ValueError, match=r"open\.obj.*open.*repair=True"):
        shapes.Mesh.from_file(p)


# ---------------------------------------------------------------------------------------------
# exploration: refused before it starts


EXPLORE_CASES = [
    (dict(start_direction=(-1.0, 0.0, 0.0), start_offset=(-0.8, 0, 0)), "inside the object"),
    (dict(start_direction=(0.0, 0.0, 0.0)), "start_direction"),
    (dict(start_direction=(NAN, 0.0, 0.0)), "start_direction"),
    (dict(alpha=NAN), "alpha"),
    (dict(alpha=0.0), "alpha"),
    (dict(alpha=-0.04), "alpha"),
    (dict(mesh_resolution=100000), "mesh_resolution"),
    (dict(spacing=1e-6), "spacing"),
    (dict(budget=1000.0), r"GiB.*lower budget or raise spacing"),
]


@pytest.mark.parametrize(("kw", "words"), EXPLORE_CASES, ids=[m[:16] for _, m in EXPLORE_CASES])
def test_explore_refuses_before_it_starts(kw, words):
    kw = {"budget": 0.1, **kw}
    with pytest.raises(ValueError, match=words):
        K.explore(shapes.Box(), "greedy", **kw)


def test_float32_far_from_the_origin_is_refused_with_the_rule():
    far = shapes.Box(position=(1e6, 0.0, 0.0))
    with jax.enable_x64(False):
        with pytest.raises(ValueError, match=r"float32.*spacing.*float64"):
            K.explore(far, "greedy", budget=0.1)
    # the rule: eps32 * max|x| > FLOAT32_RESOLUTION_RATIO * spacing, over the workspace bounds
    rule = K.check_float32_resolution
    rule(shapes.Box(position=(1e4, 0, 0)).bounds(0.2), 0.01, jnp.float32)  # 1.2 mm: fine
    with pytest.raises(ValueError, match="float32"):
        rule(shapes.Box(position=(1e5, 0, 0)).bounds(0.2), 0.01, jnp.float32)  # 12 mm
    with pytest.raises(ValueError, match="float32"):  # finer sampling, stricter
        rule(shapes.Box(position=(1e4, 0, 0)).bounds(0.2), 0.004, jnp.float32)
    rule(far.bounds(0.2), 0.01, jnp.float64)  # float64 is never refused


# ---------------------------------------------------------------------------------------------
# memory limits: refused before allocating, saying how much and what to change


@pytest.fixture(scope="module")
def state():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(40, 3))
    P = 0.15 * P / np.linalg.norm(P, axis=1, keepdims=True)
    X = np.vstack([P, 2 * P[:12]])
    y = np.r_[np.zeros(40), np.ones(12)]
    return gp.fit(gp.GPISParams(), X, y, capacity=64)


@pytest.fixture(scope="module")
def mesh(state):
    m = gp.extract_mesh(state, BOUNDS, 12)
    assert not m.is_empty
    return m


LIMIT_CASES = {
    "extract_mesh_100000": (lambda s: gp.extract_mesh(s, BOUNDS, 100000), "resolution"),
    "extract_mesh_2048": (lambda s: gp.extract_mesh(s, BOUNDS, 2048), "resolution"),
    "evaluate_grid": (lambda s: surface.evaluate_grid(s, BOUNDS, 10**5), "resolution"),
    "ensure_capacity": (lambda s: gp.ensure_capacity(s, 10**7), "needed=10000000"),
    "resize": (lambda s: gp.resize(s, 10**7), "capacity"),
    "init": (lambda s: gp.init(gp.GPISParams(), 10**7), "capacity"),
    "fit": (lambda s: gp.fit(gp.GPISParams(), np.eye(3), np.zeros(3), 10**7), "capacity"),
}


@pytest.mark.parametrize("name", list(LIMIT_CASES))
def test_allocations_beyond_the_budget_are_refused_up_front(name, state, monkeypatch):
    monkeypatch.setenv(limits.ENV_VAR, "64G")
    before = jax.tree_util.tree_map(np.asarray, state)
    call, word = LIMIT_CASES[name]
    # refused before allocating: an allocation of that size would fail differently (or not at all)
    with pytest.raises(limits.MemoryBudgetError, match=rf"{word}.*needs about .*iB.*64 GiB"):
        call(state)
    with pytest.raises(gp.GPISError):  # also the module's own error type
        call(state)
    for a, b in zip(jax.tree.leaves(before), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(a, np.asarray(b))


def test_the_budget_is_the_environment_variable(state, monkeypatch):
    monkeypatch.setenv(limits.ENV_VAR, "1M")
    assert limits.memory_budget() == 1 << 20
    with pytest.raises(limits.MemoryBudgetError, match=r"resolution 64 .*1 MiB.*lower resolution"):
        gp.extract_mesh(state, BOUNDS, 64)
    gp.extract_mesh(state, BOUNDS, 8, with_variance=False)  # 729 samples: within 1 MiB
    for bad in ("lots", "-1G", "nan"):
        monkeypatch.setenv(limits.ENV_VAR, bad)
        with pytest.raises(ValueError, match=limits.ENV_VAR):
            limits.memory_budget()
    monkeypatch.delenv(limits.ENV_VAR)
    assert limits.memory_budget() > 1 << 28  # half the machine's memory


@pytest.mark.parametrize("res", [NAN, 1, 40.5, "64"])
def test_bad_resolutions_name_the_argument(state, res):
    with pytest.raises(gp.GPISError, match="resolution"):
        gp.extract_mesh(state, BOUNDS, res)


# ---------------------------------------------------------------------------------------------
# mesh files and measures: a NaN mesh is refused, nothing is written, old files stay


def _bad_meshes(m):
    V = np.array(m.vertices)
    V[3] = NAN
    var = np.array(m.variance)
    var[0] = INF
    F = np.array(m.faces)
    F[0, 0] = len(V)
    return {
        "nan_vertex": (m._replace(vertices=V), "vertices must be finite"),
        "inf_variance": (m._replace(variance=var), "variance must be finite"),
        "face_outside": (m._replace(faces=F), "faces index outside"),
        "short_normals": (m._replace(normals=np.asarray(m.normals)[:-5]), "normals has shape"),
    }


@pytest.mark.parametrize("writer", ["write_ply", "write_obj"])
def test_mesh_writers_refuse_bad_meshes_and_write_nothing(writer, mesh, tmp_path):
    path = tmp_path / f"surface.{writer[-3:]}"
    path.write_text("the previous file\n")
    for name, (bad, words) in _bad_meshes(mesh).items():
        with pytest.raises(gp.GPISError, match=words):
            getattr(gp, writer)(path, bad)
        assert _files(tmp_path) == {path.name: b"the previous file\n"}, name
    # a good mesh replaces the file; an undefined (NaN) normal is written as 0 0 0
    N = np.array(mesh.normals)
    N[0] = NAN
    getattr(gp, writer)(path, mesh._replace(normals=N))
    text = path.read_text()
    assert "nan" not in text.lower() and list(_files(tmp_path)) == [path.name]
    assert ("vn 0 0 0" if writer == "write_obj" else " 0 0 0 ") in text


def test_measures_of_a_nan_mesh_raise_instead_of_returning_nan(state, mesh):
    for _, (bad, words) in list(_bad_meshes(mesh).items())[:1] + [
        ("", (mesh._replace(faces=mesh.faces + len(mesh.vertices)), "faces index"))
    ]:
        with pytest.raises(gp.GPISError, match=words):
            gp.uncertainty_measure(state, bad)
    V = np.array(mesh.vertices)
    V[0] = NAN
    with pytest.raises(gp.GPISError, match="vertices must be finite"):
        gp.surface_average(V, mesh.faces, mesh.variance)
    var = np.array(mesh.variance)
    var[2] = NAN
    with pytest.raises(gp.GPISError, match="finite numbers"):
        gp.surface_average(mesh.vertices, mesh.faces, var)
    u = gp.uncertainty_measure(state, mesh)
    assert math.isfinite(u) and u > 0


# ---------------------------------------------------------------------------------------------
# the library's own files: garbage is a FileFormatError naming the file

HISTORY_GARBAGE = [
    ("csv", b"garbage,,\n\xff\xfe1,2\n"),
    ("csv", b"travel,n_points,uncertainty,hausdorff\n1,abc,0.1,0.2\n"),
    ("csv", b"travel,n_points\n1,2\n"),
    ("csv", b"travel,n_points,uncertainty,hausdorff\n1,2.5,0.1,0.2\n"),
    ("json", b"{not json"),
    ("json", b"[1, 2, 3]"),
    ("json", b'{"travel": [1], "n_points": [1], "uncertainty": [1]}'),
    ("json", b'{"travel": [1, 2], "n_points": [1], "uncertainty": [1], "hausdorff": [1]}'),
]


@pytest.mark.parametrize(("kind", "data"), HISTORY_GARBAGE)
def test_history_readers_raise_file_format_error(kind, data, tmp_path):
    p = tmp_path / f"history.{kind}"
    p.write_bytes(data)
    reader = getattr(metrics.History, f"from_{kind}")
    with pytest.raises(FileFormatError, match="(?i)history"):
        reader(p)
    with pytest.raises(FileFormatError, match="no such file"):
        reader(tmp_path / f"missing.{kind}")


def test_history_round_trip_is_atomic(tmp_path):
    h = metrics.History([0.0, 0.5], [10, 20], [0.3, 0.2], [NAN, 0.1])
    for kind in ("csv", "json"):
        p = tmp_path / f"h.{kind}"
        getattr(h, f"to_{kind}")(p)
        back = getattr(metrics.History, f"from_{kind}")(p)
        np.testing.assert_array_equal(back.hausdorff, h.hausdorff)
    assert sorted(_files(tmp_path)) == ["h.csv", "h.json"]  # no temporaries left


def test_run_log_readers_raise_file_format_error(tmp_path):
    log = tmp_path / "runs.jsonl"
    log.write_text('{"kind": "run"}\nnot json\n')
    with pytest.raises(FileFormatError, match="line 2"):
        read_jsonl(log)
    (tmp_path / "x.npz").write_bytes(b"garbage")
    rec = {"kind": "run", "strategy": "greedy", "seed": 0, "status": "ok", "seconds": 1.0}
    with pytest.raises(FileFormatError, match="x.npz"):
        experiments.load_run({**rec, "file": "x.npz"}, tmp_path)
    with pytest.raises(FileFormatError, match="strategy and seed"):
        experiments.finished_runs([{"kind": "run", "file": "x.npz"}], tmp_path)
    # checkpoint records (of a run killed before it finished) are not finished runs
    cp = experiments.checkpoint_record("greedy", 0, {"travel": 0.0, "uncertainty": 0.1})
    assert cp["kind"] == "checkpoint" and experiments.finished_runs([cp], tmp_path) == {}


def test_benchmark_shapes_refuses_a_garbage_run_log(tmp_path, capsys):
    (tmp_path / "t_runs.jsonl").write_text('{"object": "box"}\n[garbage\n')
    with pytest.raises(SystemExit) as e:
        _bench_module().main(["--results", str(tmp_path), "--tag", "t", "--resume"])
    assert e.value.code == 2 and "t_runs.jsonl, line 2" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# every file the library, the CLI and the benchmarks write goes through atomic_write

_PLAIN_WRITE = re.compile(
    r"open\([^)]*['\"][wx]b?['\"]|\.open\(['\"][wx]|\.write_text\(|\.write_bytes\(|"
    r"savefig\(|np\.save[z]?\(|json\.dump\(|\.export\("
)


def test_every_write_is_atomic():
    """A static audit: a plain ``open(..., "w")``, ``write_text``, ``savefig``, ``np.save``,
    ``json.dump`` or trimesh ``export`` outside :func:`jaxgpis.io.atomic_write` (whose
    callbacks write the temporary file, ``lambda tmp`` / ``def write(tmp)``) is a failure."""
    bad = []
    for folder in ("jaxgpis", "benchmarks", "examples"):
        for f in sorted((ROOT / folder).rglob("*.py")):
            if f.name == "io.py" and f.parent.name == "jaxgpis":
                continue  # atomic_write itself
            lines = f.read_text().splitlines()
            for i, line in enumerate(lines):
                code = line.split("#")[0]
                if not _PLAIN_WRITE.search(code) or "atomic_write" in code or "tmp" in code:
                    continue
                if f.name == "reliability_world.py" or f.parent.name == "tests":
                    continue  # fixtures writing garbage on purpose
                bad.append(f"{f.relative_to(ROOT)}:{i + 1}: {line.strip()}")
    assert not bad, "\n".join(bad)


# ---------------------------------------------------------------------------------------------
# long runs: the shape benchmark keeps every checkpoint and resumes to the same numbers

BENCH = [sys.executable, str(ROOT / "benchmarks" / "shapes.py"), "--objects", "box"]
BENCH += ["--strategies", "random_probe", "--models", "paper", "--seeds", "2", "--budget", "0.4"]
BENCH += ["--checkpoints", "0.2", "0.4", "--mesh-resolution", "12", "--hausdorff-samples", "300"]


def _env():
    import os

    return {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1",
            "PYTHONPATH": str(ROOT)}  # fmt: skip


@pytest.mark.slow
def test_benchmark_shapes_survives_sigkill_and_resumes_to_the_same_numbers(tmp_path):
    """A real SIGKILL of ``benchmarks/shapes.py`` mid-run (after the second run's first
    checkpoint is on disk), then ``--resume``: the same rows as an uninterrupted run."""
    log = tmp_path / "k_runs.jsonl"
    cmd = [*BENCH, "--results", str(tmp_path), "--tag", "k"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env())
    try:
        t0 = time.time()
        while time.time() - t0 < 600 and proc.poll() is None:
            text = log.read_text() if log.exists() else ""
            if '"kind":"run"' in text and '"seed":1' in text.split('"kind":"run"', 1)[1]:
                proc.send_signal(signal.SIGKILL)
                break
            time.sleep(0.02)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    recs = read_jsonl(log)
    runs = [r for r in recs if r["kind"] == "run"]
    kept = [r for r in recs if r["kind"] == "checkpoint" and r["seed"] == 1]
    assert len(runs) == 1 and kept, recs  # the second run was cut off after a checkpoint
    assert not (tmp_path / "k.json").exists()
    subprocess.run([*cmd, "--resume"], check=True, capture_output=True, env=_env(), timeout=600)
    subprocess.run(
        [*BENCH, "--results", str(tmp_path), "--tag", "r"], check=True, capture_output=True,
        env=_env(), timeout=600,
    )  # fmt: skip
    a, b = (json.loads((tmp_path / f"{t}.json").read_text()) for t in "kr")
    assert a["rows"] == b["rows"] and a["rows"]
    # the checkpoints kept from the killed attempt are the numbers the rerun measured again
    again = [r for r in read_jsonl(log) if r["kind"] == "checkpoint" and r["seed"] == 1]
    assert json.dumps(again[: len(kept)]) == json.dumps(kept)


class _Killed(BaseException):
    """Stands in for a SIGKILL in the fast in-process variant."""


def _bench_module():
    return benchmark_scripts.load("shapes")


def test_benchmark_shapes_keeps_checkpoints_of_a_cut_off_run_and_resumes(tmp_path, monkeypatch):
    """The fast variant of the SIGKILL test: the benchmark dies (an exception no handler
    catches) right after the last checkpoint of its only run is logged, before the run's own
    record; the log keeps every checkpoint (the numbers of an uninterrupted run), ``--resume``
    reruns the run, and its rows are those numbers again."""
    bench = _bench_module()
    argv = ["--objects", "box", "--strategies", "random_probe", "--models", "paper"]
    argv += ["--seeds", "1", "--budget", "0.4", "--checkpoints", "0.2", "0.4"]
    argv += ["--mesh-resolution", "12", "--hausdorff-samples", "300", "--results", str(tmp_path)]
    real = bench.append_jsonl

    def dying(path, record):
        real(path, record)
        if record.get("kind") == "checkpoint" and record["travel"] >= 0.4 - 1e-9:
            raise _Killed

    monkeypatch.setattr(bench, "append_jsonl", dying)
    with pytest.raises(_Killed):
        bench.main([*argv, "--tag", "k"])
    kept = read_jsonl(tmp_path / "k_runs.jsonl")
    assert {r["kind"] for r in kept} == {"checkpoint"} and len(kept) >= 2
    assert not (tmp_path / "k.json").exists()
    monkeypatch.setattr(bench, "append_jsonl", real)
    bench.main([*argv, "--tag", "k", "--resume"])
    log = read_jsonl(tmp_path / "k_runs.jsonl")
    assert json.dumps(log[len(kept) : 2 * len(kept)]) == json.dumps(kept)  # measured again
    run = log[-1]
    assert run["kind"] == "run" and len(log) == 2 * len(kept) + 1
    # the run's numbers at 0.4 m: the kept checkpoints interpolated as ExploreResult.at does
    t = [r["travel"] for r in kept]
    last = {k: float(np.interp(0.4, t, [r[k] for r in kept])) for k in ("hausdorff", "chamfer")}
    assert {k: run["at"]["0.4"][k] for k in last} == last
    rows = json.loads((tmp_path / "k.json").read_text())["rows"]
    assert rows[1]["hausdorff_m"]["median"] == last["hausdorff"]
