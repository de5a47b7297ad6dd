"""Tests for jaxgpis.metrics against brute-force numpy references and analytic cases."""

import json
from types import SimpleNamespace

import jax
import numpy as np
import pytest
import trimesh

from jaxgpis.metrics import History, as_points, chamfer, hausdorff, travel_length
from jaxgpis.shapes import Box, Sphere


def brute(A, B):
    """(hausdorff, chamfer) from the full pairwise distance matrix."""
    D = np.linalg.norm(A[:, None, :] - B[None, :, :], axis=-1)
    ab, ba = D.min(axis=1), D.min(axis=0)
    return max(ab.max(), ba.max()), 0.5 * (ab.mean() + ba.mean())


def unit_directions(n, seed=0):
    u = np.random.default_rng(seed).normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_against_brute_force_pairwise_reference(seed):
    rng = np.random.default_rng(seed)
    A, B = rng.normal(size=(50, 3)), rng.normal(size=(70, 3)) + 0.3
    h_ref, c_ref = brute(A, B)
    assert hausdorff(A, B) == pytest.approx(h_ref, rel=1e-12)
    assert chamfer(A, B) == pytest.approx(c_ref, rel=1e-12)
    assert hausdorff(B, A) == hausdorff(A, B)  # symmetric
    assert chamfer(B, A) == pytest.approx(chamfer(A, B), rel=1e-14)
    assert isinstance(hausdorff(A, B), float) and isinstance(chamfer(A, B), float)


def test_identical_sets_are_at_distance_zero():
    A = np.random.default_rng(3).uniform(size=(200, 3))
    assert hausdorff(A, A.copy()) == 0.0
    assert chamfer(A, A[::-1]) == 0.0
    assert hausdorff(A.tolist(), A) == 0.0  # plain sequences are accepted


def test_one_extra_point_sets_hausdorff_not_chamfer():
    A = np.zeros((99, 3))
    B = np.r_[A, [[3.0, 4.0, 0.0]]]
    assert hausdorff(A, B) == pytest.approx(5.0)
    assert chamfer(A, B) == pytest.approx(0.5 * 5.0 / 100)


def test_concentric_sphere_point_sets_are_at_distance_d():
    u = unit_directions(2000)
    r, d = 0.15, 0.02
    assert hausdorff(r * u, (r + d) * u) == pytest.approx(d, rel=1e-12)
    assert chamfer(r * u, (r + d) * u) == pytest.approx(d, rel=1e-12)


def test_concentric_sphere_shapes_are_at_distance_d():
    """Sampled independently, so the error is of the order of the sample spacing."""
    r, d = 0.15, 0.02
    a, b = Sphere(radius=r), Sphere(radius=r + d)
    key = jax.random.PRNGKey(0)
    h, c = hausdorff(a, b, n_samples=20000, key=key), chamfer(a, b, n_samples=20000, key=key)
    assert d <= h <= 1.1 * d
    assert d <= c <= 1.02 * d
    assert hausdorff(a, b, n_samples=20000, key=key) == h  # deterministic given the key
    assert hausdorff(b, a) == pytest.approx(hausdorff(a, b), rel=0.05)


def test_mesh_like_inputs_are_sampled_by_area():
    box = Box(size=(0.5, 0.5, 0.25))
    tm = trimesh.creation.box(extents=(0.5, 0.5, 0.25))
    # both sides are sampled (20000 points on 1 m^2: spacing ~7 mm), so the error is a few mm
    assert hausdorff(tm, box) < 0.03  # large flat triangles are sampled, not just their corners
    corners_only = SimpleNamespace(vertices=np.asarray(tm.vertices))
    assert hausdorff(corners_only, box) > 0.3  # a face centre is 0.35 m from the nearest corner
    pts = as_points(SimpleNamespace(vertices=tm.vertices, faces=tm.faces), n_samples=1000)
    assert pts.shape == (8 + 1000, 3)
    assert np.max(np.abs(np.asarray(box.sdf_batch(pts)))) < 1e-12


def test_shape_inputs_are_sampled_in_world_coordinates():
    sph = Sphere(radius=0.1, position=(1.0, 2.0, 3.0))
    pts = as_points(sph, n_samples=500, key=jax.random.PRNGKey(1))
    np.testing.assert_allclose(np.linalg.norm(pts - [1, 2, 3], axis=1), 0.1, atol=1e-14)
    assert hausdorff(sph, [[1.0, 2.0, 3.0]], n_samples=500) == pytest.approx(0.1)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((0, 3)), "empty"),
        ([], "empty"),
        (SimpleNamespace(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), int)), "empty"),
        (np.zeros((5, 2)), r"\(N, 3\)"),
        (np.array([[0.0, np.nan, 0.0]]), "non-finite"),
    ],
)
def test_bad_inputs_raise(bad, match):
    good = np.zeros((3, 3))
    for fn in (hausdorff, chamfer):
        with pytest.raises(ValueError, match=match):
            fn(bad, good)
        with pytest.raises(ValueError, match=match):
            fn(good, bad)


def test_travel_length():
    square = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 0]]
    assert travel_length(square) == pytest.approx(4.0)
    t = np.linspace(0, 2 * np.pi, 20001)
    circle = np.c_[np.cos(t), np.sin(t), np.zeros_like(t)]
    assert travel_length(circle) == pytest.approx(2 * np.pi, rel=1e-7)
    assert travel_length(np.zeros((1, 3))) == 0.0
    assert travel_length([]) == 0.0
    assert isinstance(travel_length(square), float)
    with pytest.raises(ValueError, match="shape"):
        travel_length(np.zeros(3))


def make_history():
    return History(
        travel=[0.0, 0.5, 1.25],
        n_points=[1, 13, 40],
        uncertainty=[10.0, 4.5, 1.0],
        hausdorff=[np.nan, 0.08, 0.02],
    )


def test_history_validates_and_converts():
    h = make_history()
    assert len(h) == 3 and h.n_points.dtype == np.int64 and h.travel.dtype == np.float64
    with pytest.raises(ValueError, match="equal lengths"):
        History(travel=[0.0, 1.0], n_points=[1], uncertainty=[1.0], hausdorff=[0.1])
    with pytest.raises(ValueError, match="1-D"):
        History(travel=[[0.0]], n_points=[1], uncertainty=[1.0], hausdorff=[0.1])
    with pytest.raises(ValueError, match="integers"):
        History(travel=[0.0], n_points=[1.5], uncertainty=[1.0], hausdorff=[0.1])
    grown = History().append(0.0, 1, 10.0).append(0.5, 13, 4.5, 0.08)
    assert len(grown) == 2 and np.isnan(grown.hausdorff[0]) and grown.n_points.tolist() == [1, 13]


def test_history_round_trips(tmp_path):
    h = make_history()
    d = h.to_dict()
    assert d["n_points"] == [1, 13, 40] and d["travel"] == [0.0, 0.5, 1.25]
    h.to_json(tmp_path / "h.json")
    raw = json.loads((tmp_path / "h.json").read_text())  # strict JSON: NaN written as null
    assert raw["hausdorff"][0] is None
    h.to_csv(tmp_path / "h.csv")
    header = (tmp_path / "h.csv").read_text().splitlines()[0]
    assert header == "travel,n_points,uncertainty,hausdorff"
    for back in (History.from_json(tmp_path / "h.json"), History.from_csv(tmp_path / "h.csv")):
        for name in ("travel", "n_points", "uncertainty", "hausdorff"):
            np.testing.assert_array_equal(getattr(back, name), getattr(h, name))
