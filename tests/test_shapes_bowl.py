"""Tests for jaxgpis.shapes.bowl against a densely sampled float64 numpy meridian written here."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from jaxgpis.shapes import Bowl
from tests.test_shapes_base import ALL, assert_fractions, body, query_points


def bowl_mid_arc(diameter, height, thickness, profile, n=400001):
    """(n, 2) dense (rho, z) samples of a bowl's mid-surface meridian, bottom pole to rim."""
    a, h, tau = diameter / 2, height, thickness / 2
    if profile == "sphere":  # concentric with the outer sphere through (0, 0) and (a, h)
        R = (a * a + h * h) / (2 * h)
        alpha = np.linspace(0, np.arctan2(a, R - h), n)  # polar angle from the bottom
        return np.stack([(R - tau) * np.sin(alpha), R - (R - tau) * np.cos(alpha)], axis=1)
    t = np.linspace(-np.pi / 2, 0, n)  # lower half of the ellipse centred at (0, h)
    return np.stack([(a - tau) * np.cos(t), h + (h - tau) * np.sin(t)], axis=1)


def ref_bowl(q, profile, diameter=0.30, height=0.09, thickness=0.006):
    """Distance to a densely sampled mid-surface meridian arc, minus half the thickness."""
    arc = bowl_mid_arc(diameter, height, thickness, profile)
    meridian = np.stack([np.hypot(q[:, 0], q[:, 1]), q[:, 2]], axis=1)
    return cKDTree(arc).query(meridian)[0] - thickness / 2


REFS = {
    "bowl": lambda q: ref_bowl(q, "ellipse"),
    "bowl_sphere": lambda q: ref_bowl(q, "sphere"),
}


@pytest.mark.parametrize("name", REFS)
def test_sdf_matches_closed_form_posed(name):
    shape, ref = ALL[name], REFS[name]
    X = np.concatenate([query_points(shape, 88, seed=1), shape.sample_surface(40, 2)])
    got = np.asarray(shape.sdf_batch(X))
    np.testing.assert_allclose(got, ref(body(X, shape)), atol=1e-6)
    assert np.sum(got < 0) > 5 and np.sum(got > 0) > 5


@pytest.mark.parametrize("profile", ["ellipse", "sphere"])
def test_bowl_geometry(profile):
    bowl = Bowl(0.30, 0.09, 0.006, profile=profile, position=(1.0, 2.0, 0.5))
    X = np.array(
        [
            [1.0, 2.0, 0.5],  # lowest outer point
            [1.15, 2.0, 0.59],  # outer rim point
            [1.0, 2.0, 0.503],  # middle of the bottom wall
            [1.0, 2.0, 0.55],  # in the cavity (free space)
            [1.0, 2.0, 0.45],  # below
        ]
    )
    d = np.asarray(bowl.sdf_batch(X))
    np.testing.assert_allclose(d[:3], [0, 0, -0.003], atol=1e-12)
    assert d[3] > 0.04 and d[4] == pytest.approx(0.05)
    lo, hi = bowl.bounds()
    np.testing.assert_allclose(lo[2], 0.5, atol=1e-12)
    assert 0.59 <= hi[2] <= 0.59 + 0.006  # the rounded lip rises less than thickness
    np.testing.assert_allclose(hi[:2] - [1.0, 2.0], 0.15, atol=1e-3)
    rim_normal = np.asarray(bowl.normal(X[1]))
    if profile == "sphere":
        assert bowl.sphere_radius == pytest.approx((0.15**2 + 0.09**2) / 0.18)
        np.testing.assert_allclose(bowl.sphere_center, [0, 0, bowl.sphere_radius])
        # the cap's outer wall leans at the rim: normal along the ray from the sphere centre
        R = bowl.sphere_radius
        np.testing.assert_allclose(rim_normal, np.array([0.15, 0, 0.09 - R]) / R, atol=1e-12)
        with pytest.raises(AttributeError, match="ellipse"):
            _ = bowl.mid_semi_axes
    else:
        np.testing.assert_allclose(bowl.mid_semi_axes, (0.147, 0.087), atol=1e-15)
        # half-ellipsoid: exact bounds, lip top at height + thickness / 2, vertical rim walls
        np.testing.assert_allclose(
            bowl.bounds(), [[0.85, 1.85, 0.5], [1.15, 2.15, 0.593]], atol=1e-12
        )
        np.testing.assert_allclose(rim_normal, [1, 0, 0], atol=1e-12)
        inner_rim = np.asarray(bowl.normal(X[1] - [0.006, 0, 0]))
        np.testing.assert_allclose(inner_rim, [-1, 0, 0], atol=1e-12)
        lip_top = jnp.array([1.147, 2.0, 0.593])
        assert abs(float(bowl.sdf(lip_top))) < 1e-12
        np.testing.assert_allclose(bowl.normal(lip_top), [0, 0, 1], atol=1e-12)
        with pytest.raises(AttributeError, match="sphere"):
            _ = bowl.sphere_radius


@pytest.mark.parametrize("profile", ["ellipse", "sphere"])
def test_bowl_meridian_is_the_mid_surface(profile):
    """bowl.meridian: the mid-surface (sdf = -t/2), its outward normals and curvature."""
    bowl = Bowl(profile=profile)
    u = np.linspace(0, 1, 33)
    pts, nrm, kappa = bowl.meridian(u)
    tau = bowl.thickness / 2
    q = np.c_[pts[:, 0], np.zeros(33), pts[:, 1]]  # in the meridian plane y = 0
    n3 = np.c_[nrm[:, 0], np.zeros(33), nrm[:, 1]]
    np.testing.assert_allclose(bowl.sdf_batch(q), -tau, atol=1e-12)
    np.testing.assert_allclose(bowl.sdf_batch(q + tau * n3), 0, atol=1e-12)
    np.testing.assert_allclose(bowl.normal_batch(q + tau * n3), n3, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1, atol=1e-12)
    arc = bowl_mid_arc(0.30, 0.09, 0.006, profile, 20001)  # same parameter: uniform in u
    np.testing.assert_allclose(pts, arc[::625], atol=1e-12)
    # curvature against the dense arc's turning angle per arc length
    seg = np.diff(arc, axis=0)
    length = np.linalg.norm(seg, axis=1)
    turn = np.diff(np.unwrap(np.arctan2(seg[:, 1], seg[:, 0])))
    k_ref = turn / (0.5 * (length[1:] + length[:-1]))
    np.testing.assert_allclose(kappa[1:-1], k_ref[624::625][:31], rtol=1e-6)


# ---- sampling ------------------------------------------------------------------------------------
def test_bowl_sampled_in_proportion_to_area():
    bowl = Bowl(profile="sphere")
    n = 20000
    dist = np.linalg.norm(bowl.sample_surface(n, 5) - bowl.sphere_center, axis=1)
    R, t = bowl.sphere_radius, bowl.thickness
    label = np.where(dist > R - 1e-9, 0, np.where(dist < R - t + 1e-9, 1, 2))
    cap = 1 - (R - bowl.height) / R  # zone area = 2 pi R^2 (1 + cos(rim polar angle))
    r_mid, tau = R - t / 2, t / 2
    w, hc = 0.15 * r_mid / R, (bowl.height - R) * r_mid / R
    rim = 2 * np.pi * tau * (np.pi * w - 2 * tau * hc / r_mid)
    assert_fractions(label, [2 * np.pi * R**2 * cap, 2 * np.pi * (R - t) ** 2 * cap, rim], n)


def test_ellipse_bowl_sampled_in_proportion_to_area():
    """Outer wall, inner wall, lip and height bands against frustum sums of dense curves."""
    bowl = Bowl()
    tau, h = bowl.thickness / 2, bowl.height
    arc = bowl_mid_arc(0.30, 0.09, 0.006, "ellipse", 40001)  # nodes 4.8e-6 m apart
    A, C = 0.15 - tau, h - tau
    g = np.stack([arc[:, 0] / A**2, (arc[:, 1] - h) / C**2], axis=1)  # implicit-form gradient
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    psi = np.linspace(0, np.pi, 4001)
    curves = [
        arc + tau * g,  # outer wall
        arc - tau * g,  # inner wall
        np.stack([A + tau * np.cos(psi), h + tau * np.sin(psi)], axis=1),  # lip
    ]

    def frusta(c):  # areas (k - 1,) of the surface of revolution of a (rho, z) polyline, mid z
        seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
        return np.pi * (c[1:, 0] + c[:-1, 0]) * seg, 0.5 * (c[1:, 1] + c[:-1, 1])

    n = 20000
    S = bowl.sample_surface(n, 5)
    rz = np.stack([np.hypot(S[:, 0], S[:, 1]), S[:, 2]], axis=1)
    gaps = np.array([cKDTree(c).query(rz)[0] for c in curves])
    assert np.all(gaps.min(axis=0) < 3e-6)  # on one of the three curves
    label = np.argmin(gaps, axis=0)
    assert_fractions(label, [frusta(c)[0].sum() for c in curves], n)
    # height bands of the two walls together: the density along the meridian
    edges = np.array([0.02, 0.04, 0.06, 0.08])
    band_area = np.zeros(len(edges) + 1)
    for c in curves[:2]:
        da, zm = frusta(c)
        band_area += np.bincount(np.digitize(zm, edges), da, minlength=len(band_area))
    walls = label < 2
    assert_fractions(np.digitize(rz[walls, 1], edges), band_area, int(walls.sum()))


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Bowl(thickness=0.09), "thickness"),
        (lambda: Bowl(diameter=0.01, height=0.2, thickness=0.15), "thickness"),
        (lambda: Bowl(diameter=0.01, height=0.2, thickness=0.15, profile="sphere"), "thickness"),
        (lambda: Bowl(diameter=0.30, height=0.01, thickness=0.008), "curvature"),
        (lambda: Bowl(profile="cone"), "profile"),
    ],
)
def test_invalid_parameters_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()
