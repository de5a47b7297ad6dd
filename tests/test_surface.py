"""Surface extraction: analytic sphere, eq. 8 against a dense reference, files, empty meshes."""

import numpy as np
import pytest

import jaxgpis as gp
from tests.test_gpis import np_posterior

R = 0.3
BOUNDS = np.array([[-0.5] * 3, [0.5] * 3])


def sphere_points(n, seed=0):
    P = np.random.default_rng(seed).normal(size=(n, 3))
    return R * P / np.linalg.norm(P, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def sphere_state():
    return gp.fit(gp.GPISParams(), sphere_points(300), np.zeros(300))


def test_sphere_mesh_lies_on_the_sphere(sphere_state):
    mesh = gp.extract_mesh(sphere_state, BOUNDS, 48)
    r = np.linalg.norm(mesh.vertices, axis=1)
    # tolerance: a few mm for a 30 cm sphere fitted from 300 touches at resolution 48 (2 cm cells)
    assert np.abs(r - R).max() < 5e-3
    # normals point outwards and are unit
    np.testing.assert_allclose(np.linalg.norm(mesh.normals, axis=1), 1.0, rtol=1e-6)
    assert np.min(np.sum(mesh.normals * mesh.vertices / r[:, None], 1)) > 0.99
    # faces are oriented counter-clockwise seen from outside
    v = mesh.vertices[mesh.faces]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert np.mean(np.sum(fn * v.mean(1), 1) > 0) > 0.99
    # the area is the sphere's
    assert mesh.area == pytest.approx(4 * np.pi * R**2, rel=0.02)


def test_coarse_to_fine_equals_dense_grid_near_surface(sphere_state):
    dense, _ = gp.evaluate_grid(sphere_state, BOUNDS, 32, coarse=1)
    fast, _ = gp.evaluate_grid(sphere_state, BOUNDS, 32, coarse=4)
    assert np.array_equal(np.sign(dense), np.sign(fast))
    near = np.abs(dense) < 0.05
    assert near.sum() > 100
    np.testing.assert_allclose(fast[near], dense[near], rtol=1e-10)


def test_vertex_variance_and_uncertainty_measure_against_dense_reference():
    P = sphere_points(60, seed=1)
    state = gp.fit(gp.GPISParams(), P, np.zeros(60))
    mesh = gp.extract_mesh(state, BOUNDS, 24)
    _, var_ref = np_posterior(P, np.zeros(60), mesh.vertices)
    np.testing.assert_allclose(mesh.variance, var_ref, rtol=1e-8)
    # eq. 8 by an independent quadrature: variance at triangle centroids times areas
    v = mesh.vertices[mesh.faces]
    areas = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    _, var_c = np_posterior(P, np.zeros(60), v.mean(1))
    U_ref = (areas * var_c).sum() / areas.sum()
    assert gp.uncertainty_measure(state, mesh) == pytest.approx(U_ref, rel=0.02)


def test_uncertainty_measure_falls_as_points_are_added():
    P = sphere_points(400, seed=2)
    Us = []
    for n in (25, 100, 400):
        state = gp.fit(gp.GPISParams(), P[:n], np.zeros(n))
        mesh = gp.extract_mesh(state, BOUNDS, 24, with_variance=False)
        Us.append(gp.uncertainty_measure(state, mesh))
    assert Us[0] > Us[1] > Us[2] > 0


def test_float32_mesh(sphere_state):
    P = sphere_points(200, seed=3).astype(np.float32)
    state = gp.fit(gp.GPISParams(), P, np.zeros(200, np.float32))
    mesh = gp.extract_mesh(state, BOUNDS, 32)
    assert mesh.vertices.dtype == np.float32 and mesh.variance.dtype == np.float32
    assert np.abs(np.linalg.norm(mesh.vertices, axis=1) - R).max() < 1e-2


def test_empty_mesh_before_first_contact():
    state = gp.init(gp.GPISParams(), capacity=8)
    mesh = gp.extract_mesh(state, BOUNDS, 16)
    assert mesh.is_empty
    with pytest.raises(gp.GPISError, match="empty"):
        gp.uncertainty_measure(state, mesh)
    with pytest.raises(gp.GPISError, match="empty"):
        gp.write_ply("/tmp/never.ply", mesh)
    free = gp.fit(gp.GPISParams(), np.random.default_rng(0).uniform(-1, 1, (5, 3)), np.ones(5))
    assert gp.extract_mesh(free, BOUNDS, 16).is_empty


def test_bad_bounds(sphere_state):
    with pytest.raises(gp.GPISError, match="bounds"):
        gp.extract_mesh(sphere_state, [[0, 0, 0], [0, 1, 1]], 16)
    with pytest.raises(gp.GPISError, match="bounds"):
        gp.extract_mesh(sphere_state, np.zeros(3), 16)


def test_write_ply_and_obj_round_trip(tmp_path, sphere_state):
    mesh = gp.extract_mesh(sphere_state, BOUNDS, 16)
    ply = gp.write_ply(tmp_path / "s.ply", mesh)
    obj = gp.write_obj(tmp_path / "s.obj", mesh)
    text = ply.read_text().splitlines()
    assert f"element vertex {len(mesh.vertices)}" in text
    assert f"element face {len(mesh.faces)}" in text
    body = text[text.index("end_header") + 1 :]
    vals = np.array([list(map(float, ln.split())) for ln in body[: len(mesh.vertices)]])
    np.testing.assert_allclose(vals[:, :3], mesh.vertices, atol=1e-5)
    np.testing.assert_allclose(vals[:, 6], mesh.variance, rtol=1e-5)
    # colour is monotone in the variance: the most uncertain vertex is the reddest
    assert vals[np.argmax(mesh.variance), 7] == 255
    lines = obj.read_text().splitlines()
    assert sum(ln.startswith("v ") for ln in lines) == len(mesh.vertices)
    faces = np.array(
        [[int(t.split("//")[0]) for t in ln.split()[1:]] for ln in lines if ln.startswith("f ")]
    )
    np.testing.assert_array_equal(faces - 1, mesh.faces)
