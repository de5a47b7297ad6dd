"""Tests for jaxgpis.shapes.mesh: analytic solids as meshes, winding-number sign, file loading."""

import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from jaxgpis.shapes import Box, Mesh, Sphere
from tests.test_shapes_base import (
    ALL,
    ICO,
    ICO_TM,
    POS,
    POSE,
    ROT,
    N,
    grad_batch,
    padded,
    query_points,
)


def test_box_mesh_equals_analytic_box():
    mesh, box = ALL["mesh"], Box(size=(0.3, 0.2, 0.1), **POSE)
    X = query_points(box, N, seed=12)
    np.testing.assert_allclose(mesh.sdf_batch(X), box.sdf_batch(X), atol=1e-12)
    assert mesh.is_convex
    np.testing.assert_allclose(mesh.bounds(), box.bounds(), atol=1e-14)


def test_icosphere_mesh_close_to_sphere():
    sph = Sphere(radius=0.1, position=POS)
    sagitta = 0.1 - np.min(np.linalg.norm(ICO_TM.triangles_center, axis=1))
    X = query_points(sph, N, seed=13)
    d_mesh, d_sph = np.asarray(ICO.sdf_batch(X)), np.asarray(sph.sdf_batch(X))
    assert np.all(d_mesh >= d_sph - 1e-12) and np.all(d_mesh <= d_sph + sagitta + 1e-12)
    assert ICO.is_convex and ICO.area == pytest.approx(ICO_TM.area)


def test_torus_mesh_sign_from_winding_number():
    tm = trimesh.creation.torus(major_radius=0.15, minor_radius=0.05, minor_sections=16)
    mesh, tor = Mesh.from_trimesh(tm, **POSE), ALL["torus"]
    X = np.concatenate([query_points(tor, N - 1, seed=14), POS[None]])
    np.testing.assert_allclose(mesh.sdf_batch(X), tor.sdf_batch(X), atol=3e-3)
    assert float(mesh.sdf_batch(X)[-1]) > 0.09  # the hole is free space
    assert not mesh.is_convex


@pytest.mark.parametrize("ext", ["obj", "stl", "ply"])
def test_from_file_round_trip(tmp_path, ext):
    path = tmp_path / f"ball.{ext}"
    ICO_TM.export(path)
    loaded = Mesh.from_file(path, **POSE)
    assert loaded.faces.shape == ICO.faces.shape
    np.testing.assert_allclose(loaded.rotation, ROT)
    gap, index = cKDTree(ICO.vertices).query(loaded.vertices)  # same vertices (STL is float32)
    assert np.max(gap) < 1e-6 and len(np.unique(index)) == len(ICO.vertices)

    def cycles(F):  # each face as its rotation starting at the smallest index (keeps orientation)
        k = np.argmin(F, axis=1)[:, None]
        return {tuple(r) for r in np.take_along_axis(F, (k + np.arange(3)) % 3, axis=1)}

    assert cycles(index[loaded.faces]) == cycles(ICO.faces)  # same, equally oriented triangles
    assert loaded.area == pytest.approx(ICO.area, rel=1e-6)
    with pytest.raises(ValueError, match="no such"):
        Mesh.from_file(tmp_path / "missing.obj")


def test_mesh_validation_and_orientation():
    tm = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    V, F = np.asarray(tm.vertices), np.asarray(tm.faces)
    with pytest.raises(ValueError, match="open"):
        Mesh(V, F[1:])
    bad = F.copy()
    bad[0] = bad[0, ::-1]
    with pytest.raises(ValueError, match="oriented"):
        Mesh(V, bad)
    with pytest.raises(ValueError, match="indices"):
        Mesh(V, F + 100)
    with pytest.raises(ValueError, match="integer"):
        Mesh(V, F + 0.5)
    with pytest.raises(ValueError, match="shape"):
        Mesh(V[:, :2], F)
    with pytest.raises(ValueError, match="degenerate"):
        Mesh(np.r_[V, V[:1]], np.r_[F[:-1], [[F[-1, 0], F[-1, 1], F[-1, 1]]]])
    inverted = Mesh(V, F[:, ::-1])  # inward-facing faces are flipped back outwards
    np.testing.assert_array_equal(inverted.faces, F)
    assert "n_faces=12" in repr(inverted)


def test_mesh_batch_chunking():
    X = query_points(ICO, 300, seed=16)  # 320 faces: 512 padded rows in chunks of 128
    np.testing.assert_allclose(ICO.sdf_batch(X)[:N], ICO.sdf_batch(X[:N]), atol=1e-15)
    assert ICO.sdf_batch(np.zeros((0, 3))).shape == (0,)


# ---- the grid path (distance grid + exact refinement within the band) ---------------------------
# A finely subdivided box (sharp edges and corners test the pseudo-normal sign) and a torus (a
# non-convex, smooth surface), both above EXACT_MAX_FACES, so that exact=None picks the grid.
# The box lists at most 48 faces per leaf, so that its cells are split into octrees (3 levels,
# with coarse leaves beyond the band); the torus keeps the default (no split).
_BOX_TM = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
for _ in range(4):  # flat 1:4 splits keep the edges sharp: 3072 faces
    _BOX_TM = _BOX_TM.subdivide()
GBOX = Mesh.from_trimesh(_BOX_TM, max_candidates=48, **POSE)
_TOR_TM = trimesh.creation.torus(
    major_radius=0.15, minor_radius=0.05, major_sections=96, minor_sections=24
)
GTOR = Mesh.from_trimesh(_TOR_TM, **POSE)
GRID = {"box": GBOX, "torus": GTOR}


def near_points(mesh, n, seed, band=0.02):
    """Points within `band` of the surface (both sides): surface samples moved along a random
    direction by up to band."""
    rng = np.random.default_rng(seed)
    S = mesh.sample_surface(n, seed)
    u = rng.normal(size=(n, 3))
    return S + u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(0, band, (n, 1))


def test_grid_path_is_chosen_for_large_meshes():
    assert not GBOX.exact and not GTOR.exact and ALL["mesh"].exact and ICO.exact
    assert len(GBOX.faces) > 2048 and GBOX.n_candidates < len(GBOX.faces)
    assert GBOX.band == 0.02 and GBOX.cell == pytest.approx(0.01)
    assert "exact=False" in repr(GBOX)
    box, tor = GBOX.grid_stats, GTOR.grid_stats
    assert box["depth"] >= 2 and box["n_coarse_leaves"] > 0 and GBOX.n_candidates <= 48
    assert tor["depth"] == 0 and GTOR.n_candidates <= GTOR.max_candidates == 256
    assert box["cache"] == "off" and ALL["mesh"].grid_stats is None


@pytest.mark.parametrize("name", GRID)
def test_grid_sdf_exact_near_surface(name, dtype):
    mesh = GRID[name]
    X = near_points(mesh, 120, seed=30)
    ref = np.asarray(mesh.sdf_exact_batch(X))  # float64 brute force (winding-number sign)
    assert np.sum(ref < 0) > 20 and np.sum(ref > 0) > 20  # both signs
    got = padded(mesh.sdf_batch, X.astype(dtype))
    assert got.dtype == dtype
    atol = 1e-5 if dtype == np.float32 else 1e-12
    np.testing.assert_allclose(got, ref, atol=atol)


@pytest.mark.parametrize("name", GRID)
def test_grid_sdf_far_within_cell_and_right_sign(name, dtype):
    """Off the band the grid interpolates node distances: within about a cell, right sign; far
    outside the grid it is the distance to the grid box plus the value there (an upper bound)."""
    mesh = GRID[name]
    X = np.concatenate(
        [query_points(mesh, 60, seed=31, margin=0.3), near_points(mesh, 60, 31, 0.05)]
    )
    ref = np.asarray(mesh.sdf_exact_batch(X))
    got = padded(mesh.sdf_batch, X.astype(dtype)).astype(np.float64)
    assert np.all(np.sign(got) == np.sign(ref))
    assert np.sum(ref < -mesh.band) >= 3 and np.sum(ref > mesh.band) > 40  # off the band
    lo, hi = mesh.grid_box
    body = np.asarray(mesh.to_body(X))
    inside = np.all((body >= lo) & (body <= hi), axis=1)
    assert 10 < np.sum(inside) < len(X)
    assert np.all(np.abs(got - ref)[inside] <= 1.5 * mesh.cell)
    assert np.all(got[~inside] >= ref[~inside] - 1e-6)  # outside the grid: an upper bound
    assert np.all(got[~inside] <= ref[~inside] + 0.5 * np.linalg.norm(hi - lo))


@pytest.mark.parametrize("name", GRID)
def test_grid_gradient_is_exact_normal_near_surface(name, dtype):
    """The gradient is the unit vector from the closest point: in float32 its rounding error
    grows like eps |x| / d as the distance d from the surface shrinks (the direction of a short
    vector), so the float32 tolerance has that term; float64 is exact to 1e-9."""
    mesh = GRID[name]
    X = near_points(mesh, 100, seed=32).astype(dtype)
    g = grad_batch(mesh, X)
    ref = padded(jax.jit(jax.vmap(jax.grad(mesh.sdf_exact))), X.astype(np.float64))
    d = np.abs(padded(mesh.sdf_batch, X.astype(np.float64)))[:, None]  # exact in the band
    eps = np.finfo(dtype).eps * np.abs(X).max()
    atol = 1e-4 + 10 * eps / d if dtype == np.float32 else 1e-9
    assert np.all(np.abs(g - ref) <= atol)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1, atol=1e-5)
    n = np.asarray(mesh.normal_batch(X))
    assert np.all(np.abs(n - ref) <= atol)


def test_grid_newton_projection_in_jitted_loop():
    """p <- p - sdf(p) grad sdf(p) inside a jitted while_loop lands on the surface."""
    mesh = GBOX

    @jax.jit
    def project(p):
        def body(c):
            p, k = c
            return p - mesh.sdf(p) * jax.grad(mesh.sdf)(p), k + 1

        return jax.lax.while_loop(
            lambda c: (jnp.abs(mesh.sdf(c[0])) > 1e-12) & (c[1] < 20), body, (p, 0)
        )

    X = near_points(mesh, 20, seed=33)
    for x in X:
        p, k = project(jnp.asarray(x))
        assert abs(float(mesh.sdf_exact(p))) < 1e-12 and int(k) <= 3


def test_grid_mesh_pickles_and_poses_without_rebuild():
    moved = GTOR.posed(position=(1.0, 2.0, 3.0), rotation=ROT)
    assert not moved.exact and np.array_equal(moved.grid_box, GTOR.grid_box)
    X = near_points(GTOR, 10, seed=34)
    np.testing.assert_allclose(moved.sdf_batch(X - POS + (1.0, 2.0, 3.0)), GTOR.sdf_batch(X))
    with pytest.raises(ValueError, match="orthonormal"):
        GTOR.posed(rotation=2 * ROT)
    back = pickle.loads(pickle.dumps(GTOR))
    np.testing.assert_array_equal(back.sdf_batch(X), GTOR.sdf_batch(X))


def test_exact_flag_and_band_validation():
    tm = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    small_grid = Mesh.from_trimesh(tm, exact=False, cell=0.02, **POSE)
    X = query_points(small_grid, N, seed=35)
    near = np.abs(np.asarray(ALL["mesh"].sdf_batch(X))) < 0.02
    np.testing.assert_allclose(
        small_grid.sdf_batch(X)[near], ALL["mesh"].sdf_batch(X)[near], atol=1e-12
    )
    with pytest.raises(ValueError, match="band"):
        Mesh.from_trimesh(tm, band=0.0)
    with pytest.raises(ValueError, match="cell"):
        Mesh.from_trimesh(tm, exact=False, cell=-1.0)


def test_from_file_unreadable_raises_value_error(tmp_path):
    path = tmp_path / "garbage.obj"
    path.write_bytes(b"\xff\xfe\xfa not a mesh \x00\x01")
    with pytest.raises(ValueError, match="garbage.obj"):
        Mesh.from_file(path)
