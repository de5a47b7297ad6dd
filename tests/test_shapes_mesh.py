"""Tests for jaxgpis.shapes.mesh: analytic solids as meshes, winding-number sign, file loading."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from jaxgpis.shapes import Box, Mesh, Sphere
from tests.test_shapes_base import ALL, ICO, ICO_TM, POS, POSE, ROT, N, query_points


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
