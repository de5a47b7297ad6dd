"""Tests for jaxgpis.shapes.primitives against closed-form float64 numpy references written here."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.spatial import cKDTree

from jaxgpis.shapes import Box, Cylinder, Ellipsoid, Sphere, Torus
from tests.test_shapes_base import (
    ALL,
    BOX0,
    ELL0,
    POS,
    ROT,
    SPH0,
    N,
    assert_fractions,
    body,
    padded,
    query_points,
)


# ---- closed-form references (body frame, float64 numpy) -----------------------------------------
def ref_box(q, size):
    h = np.asarray(size) / 2
    outside = np.linalg.norm(q - np.clip(q, -h, h), axis=1)
    return np.where(outside > 0, outside, -np.min(h - np.abs(q), axis=1))


def ref_sphere(q, r):
    return np.linalg.norm(q, axis=1) - r


def ref_cylinder(q, r, height):
    rho, z, h = np.hypot(q[:, 0], q[:, 1]), q[:, 2], height / 2
    outside = np.hypot(rho - np.minimum(rho, r), z - np.clip(z, -h, h))
    return np.where(outside > 0, outside, -np.minimum(r - rho, h - np.abs(z)))


def ref_torus(q, R, r):
    return np.hypot(np.hypot(q[:, 0], q[:, 1]) - R, q[:, 2]) - r


def ref_ellipsoid(q, radii):
    """Eberly's Lagrange root by Brent's method (points with all coordinates nonzero)."""
    e = np.asarray(radii)
    out = []
    for y in np.abs(q):
        F = lambda t, y=y: np.sum((e * y / (t + e**2)) ** 2) - 1
        t = brentq(F, -(e.min() ** 2) + 1e-13, np.linalg.norm(e * y), xtol=1e-17, maxiter=500)
        d = np.linalg.norm(y - e**2 * y / (t + e**2))
        out.append(d if np.sum((y / e) ** 2) > 1 else -d)
    return np.array(out)


REFS = {
    "box": lambda q: ref_box(q, (0.5, 0.4, 0.25)),
    "sphere": lambda q: ref_sphere(q, 0.15),
    "cylinder": lambda q: ref_cylinder(q, 0.1, 0.3),
    "ellipsoid": lambda q: ref_ellipsoid(q, (0.2, 0.15, 0.1)),
    "torus": lambda q: ref_torus(q, 0.15, 0.05),
}


@pytest.mark.parametrize("name", REFS)
def test_sdf_matches_closed_form_posed(name):
    shape, ref = ALL[name], REFS[name]
    X = np.concatenate([query_points(shape, 88, seed=1), shape.sample_surface(40, 2)])
    got = np.asarray(shape.sdf_batch(X))
    np.testing.assert_allclose(got, ref(body(X, shape)), atol=1e-12)
    assert np.sum(got < 0) > 5 and np.sum(got > 0) > 5


def test_rotated_box_is_axis_aligned_box_at_back_transformed_point():
    posed, plain = ALL["box"], Box(size=(0.5, 0.4, 0.25))
    X = query_points(posed, N, seed=3)
    np.testing.assert_allclose(posed.sdf_batch(X), plain.sdf_batch(body(X, posed)), atol=1e-14)
    assert float(posed.sdf(POS)) == pytest.approx(-0.125)


def test_ellipsoid_medial_plane_and_centre():
    """Inside points on the plane of the two long axes: the closest point leaves the plane."""
    rng = np.random.default_rng(5)
    Q = np.c_[rng.uniform(-0.05, 0.05, (N, 2)), np.zeros(N)]
    S = ELL0.sample_surface(200_000, 1)
    ref = -cKDTree(S).query(Q)[0]
    np.testing.assert_allclose(ELL0.sdf_batch(Q), ref, atol=1e-5)  # exactly on the plane
    posed = ALL["ellipsoid"]
    np.testing.assert_allclose(posed.sdf_batch(Q @ ROT.T + POS), ref, atol=1e-5)  # off by rounding
    assert padded(ELL0.sdf_batch, np.zeros((1, 3)))[0] == pytest.approx(-0.1, abs=1e-14)
    spheroid = Ellipsoid(radii=(0.1, 0.1, 0.1))
    X = query_points(spheroid, N)
    np.testing.assert_allclose(spheroid.sdf_batch(X), ref_sphere(X, 0.1), atol=1e-14)


def test_box_edge_normal_bisects_faces():
    n = padded(BOX0.normal_batch, np.array([[0.25, 0.25, 0.0], [0.3, 0.0, 0.0]]))
    np.testing.assert_allclose(n, [[np.sqrt(0.5), np.sqrt(0.5), 0], [1, 0, 0]], atol=1e-12)
    assert float(SPH0.sdf(jnp.zeros(3))) == -0.15
    np.testing.assert_array_equal(SPH0.normal(jnp.zeros(3)), 0)  # vanishing gradient: zero normal


# ---- sampling ------------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["box", "mesh"])
def test_box_faces_sampled_in_proportion_to_area(which):
    size = np.array([0.5, 0.4, 0.25]) if which == "box" else np.array([0.3, 0.2, 0.1])
    shape = ALL[which]
    n = 20000
    q = body(shape.sample_surface(n, 11), shape) / (size / 2)
    axis = np.argmax(np.abs(q), axis=1)
    face = axis + 3 * (q[np.arange(n), axis] < 0)
    areas = [size[1] * size[2], size[0] * size[2], size[0] * size[1]] * 2
    assert_fractions(face, areas, n)


def test_curved_shapes_sampled_in_proportion_to_area():
    n = 20000
    S = Sphere(radius=0.2).sample_surface(n, 1)
    np.testing.assert_allclose(S.mean(0), 0, atol=4.5 * 0.2 / np.sqrt(3 * n))
    np.testing.assert_allclose((S**2).mean(0), 0.04 / 3, rtol=0.05)
    z = Cylinder(radius=0.1, height=0.3).sample_surface(n, 2)[:, 2]
    labels = np.where(np.abs(z) < 0.15 - 1e-12, 0, 1)
    assert_fractions(labels, [2 * np.pi * 0.1 * 0.3, 2 * np.pi * 0.01], n)
    R, r = 0.15, 0.05
    xy = Torus(major_radius=R, minor_radius=r).sample_surface(n, 3)[:, :2]
    outer = np.hypot(xy[:, 0], xy[:, 1]) > R  # cos(phi) > 0
    assert_fractions(outer.astype(int), [np.pi * R - 2 * r, np.pi * R + 2 * r], n)


def test_ellipsoid_sampled_in_proportion_to_area():
    a, b, c = 0.2, 0.15, 0.1
    th, ph = np.meshgrid(np.linspace(0, np.pi, 601), np.linspace(0, 2 * np.pi, 1201))
    dth = np.stack([a * np.cos(th) * np.cos(ph), b * np.cos(th) * np.sin(ph), -c * np.sin(th)])
    dph = np.stack([-a * np.sin(th) * np.sin(ph), b * np.sin(th) * np.cos(ph), 0 * th])
    dA = np.linalg.norm(np.cross(dth, dph, axis=0), axis=0)
    cap = np.abs(a * np.sin(th) * np.cos(ph)) > 0.12  # the two ends along the long axis
    n = 20000
    x = Ellipsoid(radii=(a, b, c)).sample_surface(n, 4)[:, 0]
    assert_fractions((np.abs(x) > 0.12).astype(int), [dA[~cap].sum(), dA[cap].sum()], n)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Box(size=(0.5, -0.1, 0.2)), "positive"),
        (lambda: Box(size=(0.5, 0.1)), "shape"),
        (lambda: Sphere(radius=0.0), "positive"),
        (lambda: Sphere(radius=np.nan), "positive"),
        (lambda: Cylinder(height=-1.0), "positive"),
        (lambda: Ellipsoid(radii=(1.0, 0.0, 1.0)), "positive"),
        (lambda: Torus(major_radius=0.1, minor_radius=0.2), "smaller"),
    ],
)
def test_invalid_parameters_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()
