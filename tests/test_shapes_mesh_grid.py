"""Tests of the grid index of large meshes (jaxgpis.shapes.mesh_grid) and of shapes as pytrees.

References are independent: a numpy point-triangle distance written here (plane projection or
the nearest of the three edges), and the exact all-faces SDF (``sdf_exact_batch``, winding-number
sign). The meshes are the ones of tests/test_shapes_mesh.py (built once per session); the cache
tests build a 12-face box on a coarse grid.
"""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from jaxgpis.shapes import Box, Mesh, Sphere, mesh_grid
from jaxgpis.shapes.triangles import frame_dist2, frame_table
from jaxgpis.sim import ideal
from tests.test_shapes_base import POS, padded
from tests.test_shapes_mesh import GBOX, GTOR, near_points


def ref_dist(p, a, b, c):
    """Distance from p (3,) to the triangle (a, b, c): numpy, by cases."""
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n)
    q = p - np.dot(p - a, n) * n  # projection onto the plane
    inside = all(np.dot(np.cross(v - u, q - u), n) >= 0 for u, v in ((a, b), (b, c), (c, a)))
    if inside:
        return abs(np.dot(p - a, n))

    def seg(u, v):
        t = np.clip(np.dot(p - u, v - u) / np.dot(v - u, v - u), 0, 1)
        return np.linalg.norm(p - (u + t * (v - u)))

    return min(seg(a, b), seg(b, c), seg(c, a))


def test_frame_distance_against_reference(dtype):
    rng = np.random.default_rng(0)
    T = rng.normal(size=(60, 3, 3)) * 0.1
    T[:10, 2] = T[:10, 0] + 0.01 * (T[:10, 1] - T[:10, 0]) + 1e-3 * rng.normal(size=(10, 3))
    P = np.concatenate([rng.normal(size=(20, 3)) * 0.1, T[:5, 0] + 1e-4, T[5:10].mean(1)])
    fr = jnp.asarray(frame_table(T).T.astype(dtype))
    got = np.asarray(jax.jit(jax.vmap(frame_dist2, (0, None)))(jnp.asarray(P.astype(dtype)), fr))
    ref = np.array([[ref_dist(p, *t) for t in T] for p in P])
    assert got.dtype == dtype
    np.testing.assert_allclose(np.sqrt(got), ref, atol=2e-6 if dtype == np.float32 else 1e-13)


def test_grid_exact_on_leaf_boundaries(dtype):
    """Points on the planes between octree leaves (multiples of cell / 2^depth from the grid's
    origin), near the surface: the leaf a boundary point lands in still lists its nearest face."""
    mesh = GBOX
    h = mesh.cell / 2 ** mesh.grid_stats["depth"]
    lo = mesh.grid_box[0]
    X = near_points(mesh, 120, seed=40)
    body = np.array(mesh.to_body(X))
    axis = np.arange(len(X)) % 3
    k = np.arange(len(X))
    body[k, axis] = lo[axis] + h * np.round((body[k, axis] - lo[axis]) / h)
    X = body @ mesh.rotation.T + mesh.position
    ref = np.asarray(mesh.sdf_exact_batch(X))
    assert np.sum(np.abs(ref) < mesh.band) > 100
    got = padded(mesh.sdf_batch, X.astype(dtype))
    near = np.abs(ref) < mesh.band
    atol = 1e-5 if dtype == np.float32 else 1e-12
    np.testing.assert_allclose(got[near], ref[near], atol=atol)


def test_shapes_are_pytrees_with_tables_as_arguments():
    """A mesh's tables are pytree leaves: a jitted function taking the mesh gets them as
    arguments (not constants in its program), compiles once per mesh instance, and a posed copy
    shares the device arrays."""
    leaves = jax.tree.leaves(GBOX)
    nbytes = sum(x.nbytes for x in leaves)
    assert nbytes > 2e6 and all(isinstance(x, jax.Array) for x in leaves)
    assert jax.tree.leaves(Box()) == []
    x = jnp.asarray(POS + np.array([0.3, 0.0, 0.0]))
    lowered = jax.jit(ideal.project_to_surface).lower(GBOX, x)
    assert len(lowered.as_text()) < nbytes / 10  # the tables' values are not in the program
    traces = []

    @jax.jit
    def f(shape, p):
        traces.append(type(shape).__name__)
        return shape.sdf(p)

    ref = padded(GBOX.sdf_batch, np.stack([x, x + 0.01]))
    a, b = f(GBOX, x), f(GBOX, x + 0.01)
    assert len(traces) == 1 and float(a) == pytest.approx(ref[0], abs=1e-15)
    assert float(b) == pytest.approx(ref[1], abs=1e-15)
    again = jax.tree.map(lambda v: v, GBOX)  # unflattened: the same mesh, the same program
    assert float(f(again, x)) == float(a) and len(traces) == 1
    moved = GBOX.posed(position=GBOX.position + 1.0, rotation=GBOX.rotation)
    assert all(u is v for u, v in zip(jax.tree.leaves(moved), leaves, strict=True))
    box = Box(size=(0.3, 0.2, 0.1), position=POS)
    assert float(f(box, x)) == pytest.approx(0.15, abs=1e-12) and len(traces) == 2


def test_equal_closed_form_shapes_share_a_program_and_different_ones_do_not():
    """Two ``Box()`` built apart compare equal as pytree metadata, so a sweep that builds its
    shape per run traces each program once; any field that differs (size, position, rotation,
    another class) is a new program with its own answer; meshes stay per instance."""
    traces = []

    @jax.jit
    def f(shape, p):
        traces.append(type(shape).__name__)
        return shape.sdf(p)

    x = jnp.asarray([0.4, 0.05, 0.02])
    assert float(f(Box(), x)) == pytest.approx(0.4 - 0.25, abs=1e-12)
    assert float(f(Box(), x)) == pytest.approx(0.15, abs=1e-12) and len(traces) == 1
    cases = [
        (Box(size=(0.6, 0.5, 0.25)), 0.4 - 0.3),
        (Box(position=(0.1, 0.0, 0.0)), 0.4 - 0.1 - 0.25),
        (Box(rotation=np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])), 0.4 - 0.25),
        (Sphere(radius=0.25), float(np.linalg.norm(np.asarray(x))) - 0.25),
    ]
    for k, (shape, want) in enumerate(cases):
        assert float(f(shape, x)) == pytest.approx(want, abs=1e-9), shape
        assert len(traces) == 2 + k
    # the rotated box sees x's y along its x: ask a point where the two differ
    y = jnp.asarray([0.05, 0.4, 0.02])
    rotated = cases[2][0]
    assert float(f(rotated, y)) == pytest.approx(0.4 - 0.25, abs=1e-9)
    assert float(f(Box(), y)) == pytest.approx(0.4 - 0.25, abs=1e-9)  # square footprint: same
    tall = Box(size=(0.5, 0.3, 0.25))
    assert float(f(tall, y)) == pytest.approx(0.4 - 0.15, abs=1e-9)
    n = len(traces)
    copy = jax.tree.map(lambda v: v, GBOX)
    f(GBOX, x), f(copy, x)
    assert len(traces) == n + 1  # a mesh and its unflattened copy: one program
    f(GBOX.posed(position=GBOX.position, rotation=GBOX.rotation), x)
    assert len(traces) == n + 2  # an equal mesh made apart: its own program (by identity)


def test_simulator_programs_capture_no_tables():
    """JAX warns when a program captures more constants than ``jax_captured_constants_warn_bytes``:
    the simulator's jitted ray cast and contact sensing on a mesh capture none of its tables (they
    are arguments), while a function closing over the mesh does (the control)."""
    limit = sum(x.nbytes for x in jax.tree.leaves(GBOX)) // 4
    old = jax.config.jax_captured_constants_warn_bytes
    jax.config.update("jax_captured_constants_warn_bytes", limit)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            hit, t = ideal.ray_cast(GBOX, POS + np.array([1.0, 0.0, 0.0]), (-1.0, 0.0, 0.0))
        assert hit and not [w for w in caught if "constants were captured" in str(w.message)]
        x = jnp.asarray(POS)
        with pytest.warns(UserWarning, match="constants were captured"):
            jax.jit(lambda p: GBOX.sdf(p)).lower(x)
    finally:
        jax.config.update("jax_captured_constants_warn_bytes", old)
    assert t == pytest.approx(ref_box_hit(), abs=1e-6)


def ref_box_hit() -> float:
    """Ray from POS + (1, 0, 0) along -x to the posed 0.3 x 0.2 x 0.1 box (slab test)."""
    from tests.test_shapes_base import ROT

    o, d = np.array([1.0, 0.0, 0.0]) @ ROT, np.array([-1.0, 0.0, 0.0]) @ ROT  # body frame
    h = np.array([0.15, 0.1, 0.05])
    t1, t2 = (-h - o) / d, (h - o) / d
    return float(np.max(np.minimum(t1, t2)))


def test_grid_sdf_with_x64_disabled():
    """Without x64 the tables go to the device as float32; results match the exact SDF."""
    X = near_points(GTOR, 120, seed=41)  # 120 rows: the exact batch compiled for the torus
    ref = np.asarray(GTOR.sdf_exact_batch(X))
    with jax.enable_x64(False):
        got = np.asarray(GTOR.sdf_batch(jnp.asarray(X, jnp.float32)))
        floats = [x.dtype for x in jax.tree.leaves(GTOR) if jnp.issubdtype(x.dtype, jnp.floating)]
    assert got.dtype == np.float32 and set(floats) == {np.dtype(np.float32)}
    near = np.abs(ref) < GTOR.band
    np.testing.assert_allclose(got[near], ref[near], atol=2e-5)


def test_grid_cache_round_trip(tmp_path, monkeypatch):
    """Built indexes are written once (atomically), read back bit-identical, rebuilt when
    damaged, and the cache can be switched off or be unwritable without failing the build."""
    tm = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    kw = dict(exact=False, cell=0.02)
    monkeypatch.setenv("JAXGPIS_CACHE_DIR", str(tmp_path))
    assert mesh_grid.cache_dir() == tmp_path
    a = Mesh.from_trimesh(tm, **kw)
    files = sorted((tmp_path / "mesh_grid").iterdir())
    assert a.grid_stats["cache"] == "miss" and len(files) == 1 and files[0].suffix == ".npz"
    b = Mesh.from_trimesh(tm, **kw)
    assert b.grid_stats["cache"] == "hit"
    for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(u, v)  # the same tables: the same SDF
    assert Mesh.from_trimesh(tm, exact=False, cell=0.025).grid_stats["cache"] == "miss"
    assert len(list((tmp_path / "mesh_grid").iterdir())) == 2  # another key; no temporaries
    files[0].write_bytes(files[0].read_bytes()[:300])  # damaged: rebuilt and rewritten
    assert Mesh.from_trimesh(tm, **kw).grid_stats["cache"] == "miss"
    assert Mesh.from_trimesh(tm, **kw).grid_stats["cache"] == "hit"
    monkeypatch.setenv("JAXGPIS_CACHE_DIR", "off")
    assert mesh_grid.cache_dir() is None
    assert Mesh.from_trimesh(tm, **kw).grid_stats["cache"] == "off"
    (tmp_path / "a_file").write_text("not a folder")
    monkeypatch.setenv("JAXGPIS_CACHE_DIR", str(tmp_path / "a_file"))
    assert Mesh.from_trimesh(tm, **kw).grid_stats["cache"] == "unwritable"


def test_max_candidates_validation():
    tm = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    with pytest.raises(ValueError, match="max_candidates"):
        Mesh.from_trimesh(tm, exact=False, cell=0.02, max_candidates=0)
    with pytest.raises(ValueError, match="max_candidates"):
        Mesh.from_trimesh(tm, exact=False, cell=0.02, max_candidates=2.5)
